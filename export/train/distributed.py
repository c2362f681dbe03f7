"""The torchrun world of `dancer train`: which process this is, on which device, and exact sums over ranks.

Under torchrun (WORLD_SIZE > 1) training runs DistributedDataParallel: gloo on CPU, nccl on CUDA.
Alone (no WORLD_SIZE) it is rank 0 of a world of one and nothing is initialised.
"""

from __future__ import annotations

import os

import torch

from engine.errors import UsageError


def setup(device_arg: str) -> tuple[int, int, torch.device]:
    """--device auto|cpu|cuda -> (rank, world size, this process's device); joins the process group."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device_arg not in ("auto", "cpu", "cuda"):
        raise UsageError(f"--device {device_arg!r}: choose auto, cpu or cuda")
    if device_arg == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: no CUDA device is available")
    use_cuda = device_arg == "cuda" or (device_arg == "auto" and torch.cuda.is_available())
    device = torch.device("cuda", local_rank) if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(device)
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
    return rank, world, device


def all_sum(values: list[float], world: int, device: torch.device) -> list[float]:
    """The element-wise sum of `values` over every rank (float64), the same list on each."""
    if world == 1:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=device)
    torch.distributed.all_reduce(t)
    return t.tolist()
