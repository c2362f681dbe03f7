"""Training throughput of the small preset (frames = batch x seq_len sequence steps per second).

Each case reports frames/s in extra_info and its ratio to a forward-only pass over the same batch
measured in the same run (the baseline: a training step costs forward + backward + Adam, ~3x).

    .venv/bin/python -m pytest bench/test_bench_train.py --benchmark-only -q
"""

from __future__ import annotations

import time

import pytest
import torch

from export.model import MDRNN, PRESETS, mdn_nll

BATCH, SEQ_LEN = 16, 300  # sequences x frames per step: the default seq_len, a half default batch
ROUNDS = 3


def _batch():
    g = torch.Generator().manual_seed(0)
    return torch.rand(BATCH, SEQ_LEN, 69, generator=g), torch.rand(BATCH, SEQ_LEN, 66, generator=g)


def _forward_seconds(model, x) -> float:
    with torch.no_grad():
        model(x)
        t = time.perf_counter()
        for _ in range(ROUNDS):
            model(x)
    return (time.perf_counter() - t) / ROUNDS


@pytest.mark.parametrize("threads", [1, 2])
def test_bench_small_preset_train_step(benchmark, threads):
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        model = MDRNN(PRESETS["small"])
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        x, y = _batch()

        def train_step():
            loss = mdn_nll(*model(x)[:3], y)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()

        train_step()  # warm-up: oneDNN primitive creation
        baseline_s = _forward_seconds(model, x)
        benchmark.pedantic(train_step, rounds=ROUNDS, iterations=1)
        step_s = benchmark.stats.stats.median
        benchmark.extra_info["train_frames_per_s"] = BATCH * SEQ_LEN / step_s
        benchmark.extra_info["forward_frames_per_s"] = BATCH * SEQ_LEN / baseline_s
        benchmark.extra_info["train_over_forward"] = step_s / baseline_s
        # A training step does strictly more work than the forward pass it contains.
        assert step_s > baseline_s
    finally:
        torch.set_num_threads(previous)
