"""The whole frame of the paper-size model at the real 30 Hz cadence, against PyTorch eager
`nn.LSTM` stepping the same weights in the same loop, same run (engine.bench.run_passes, export.bench_torch.TorchStep).

Targets (issue 8, one core): paper fp32 per-frame p99 <= 3 ms and >= 2x faster than torch at the
cadence; int8 p99 <= 1.5 ms and >= 4x. The ratios are asserted (same run, same load); the
absolute figures go to extra_info and the printout with the load average (a shared machine).
Paced runs use SCHED_FIFO where allowed (the `realtime` fixture). Each run also measures the cold-cache effect: paced with the pre-deadline warm-up step
(PREWARM_MS) against paced without it and against back to back.

Run: NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_frame.py -q -s
"""

from __future__ import annotations

import os

import pytest

from engine.bench import run_passes
from export.bench_torch import TorchStep, torch_net
from engine.model import DancerModel
from timing import bench_median_s  # noqa: E402

SECONDS = float(os.environ.get("DANCER_BENCH_SECONDS", "3"))  # per pass; 4 passes per test
PREWARM_MS = 4.0
TORCH_MIN_RATIO = {False: 2.0, True: 4.0}  # fp32, int8: torch frame p99 / onnxruntime frame p99


def _show(name, fig):
    keys = ("frame_p50_ms", "frame_p99_ms", "step_p99_ms", "noprewarm_frame_p99_ms", "noprewarm_step_p99_ms",
            "b2b_frame_p50_ms", "b2b_step_p99_ms", "torch_frame_p99_ms", "torch_over_onnx_frame_p99",
            "noprewarm_over_prewarm_step_p99", "overruns", "load_avg_1m", "scheduler")
    print(f"\n{name}: " + " ".join(f"{k}={fig[k]:.3f}" if isinstance(fig[k], float) else f"{k}={fig[k]}"
                                   for k in keys if k in fig))


@pytest.mark.parametrize("int8", [False, True], ids=["fp32", "int8"])
def test_bench_paper_frame_at_30hz_vs_torch_eager(benchmark, bench_models, bench_song, realtime, int8):
    checkpoint, path = bench_models("paper", int8)
    model = DancerModel(path, threads=1)
    baseline = TorchStep(model, torch_net(checkpoint, model), threads=1)
    fig = {}
    benchmark.pedantic(lambda: fig.update(run_passes(model, bench_song, 1, SECONDS, PREWARM_MS, baseline)),
                       rounds=1, iterations=1)
    fig["load_avg_1m"] = os.getloadavg()[0]
    fig["scheduler"] = realtime
    benchmark.extra_info.update(fig)
    _show(f"paper {'int8' if int8 else 'fp32'}", fig)
    assert fig["torch_over_onnx_frame_p99"] >= TORCH_MIN_RATIO[int8]


def test_bench_default_step_vs_torch_eager(benchmark, bench_models):
    """The small (default-size) model's ONNX step back to back, against torch eager in the same run."""
    import time

    import numpy as np
    checkpoint, path = bench_models("small")
    model = DancerModel(path, threads=1)
    baseline = TorchStep(model, torch_net(checkpoint, model), threads=1)
    frame = np.full((1, 69), 0.5, np.float32)
    for _ in range(20):
        baseline.step(frame)
    times = []
    for _ in range(200):
        t0 = time.perf_counter()
        baseline.step(frame)
        times.append(time.perf_counter() - t0)
    torch_s = float(np.median(times))
    onnx_s = bench_median_s(benchmark, lambda: model.step(frame), rounds=300, warmup=20)
    benchmark.extra_info.update({"onnx_ms": 1e3 * onnx_s, "torch_ms": 1e3 * torch_s, "speedup": torch_s / onnx_s,
                                 "load_avg_1m": os.getloadavg()[0]})
    print(f"\nsmall step: onnxruntime {1e3 * onnx_s:.3f} ms, torch eager {1e3 * torch_s:.3f} ms "
          f"({torch_s / onnx_s:.1f}x) load {os.getloadavg()[0]:.2f}")
    assert torch_s / onnx_s >= 2.0
