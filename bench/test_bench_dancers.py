"""Many dancers: one batched onnxruntime step (a GEMM) against N batch-1 steps (N GEMVs) of the
same session, same run; and whole frames at 30 Hz for 64 paper-size and 256 small dancers.

Targets (issue 8): 64 paper-size dancers at 30 Hz on one core with frame p99 <= 20 ms; the small
model with 256 dancers at 30 Hz on two cores, OSC included (the part split says where it goes).
Asserted: batched beats the N single steps (ratio, same run); the paced frame p50 is at most
PACED_MAX_RATIO x the same frames back to back (same run: pacing adds cold caches, not work); and,
a budget rather than a measurement, the paced runs keep the 33 ms frame (the absolute p99 figures
are printed with the load average). Paced runs use SCHED_FIFO
where allowed (the `realtime` fixture).

Run: NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_dancers.py -q -s
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from engine.bench import run_passes
from engine.model import DancerModel
from timing import bench_median_s, median_s  # noqa: E402

ROUNDS = 5
PERIOD_MS = 1000 / 30  # the budget: one frame of the 30 Hz clock
PACED_MAX_RATIO = 2.5  # 1.1-1.7 measured (2-vCPU AMD EPYC): 256 dancers paced lose the caches between frames
SECONDS = float(os.environ.get("DANCER_BENCH_SECONDS", "2"))  # per pass; 2 passes per test


@pytest.mark.parametrize("dancers", [1, 8, 32, 64])
def test_bench_batched_paper_step_vs_single_steps(benchmark, bench_models, dancers):
    _, path = bench_models("paper")
    single = DancerModel(path, threads=1)
    one = np.full((1, 69), 0.5, np.float32)
    singles_s = median_s(lambda: [single.step(one) for _ in range(dancers)], ROUNDS, warmup=1)
    batched = DancerModel(path, threads=1, batch=dancers)
    frame = np.full((dancers, 69), 0.5, np.float32)
    batched_s = bench_median_s(benchmark, lambda: batched.step(frame), rounds=3 * ROUNDS, warmup=2)
    speedup = singles_s / batched_s
    benchmark.extra_info.update({"batched_ms": 1e3 * batched_s, "singles_ms": 1e3 * singles_s, "speedup": speedup,
                                 "load_avg_1m": os.getloadavg()[0]})
    print(f"\npaper x{dancers}: batched {1e3 * batched_s:.2f} ms, {dancers} single steps {1e3 * singles_s:.2f} ms "
          f"({speedup:.1f}x) load {os.getloadavg()[0]:.2f}")
    assert speedup >= (0.8 if dancers == 1 else 2.0)


# paper int8 x64 measured the same as fp32 (compute-bound at batch 64: 26.5 ms step both), so left out
@pytest.mark.parametrize("preset, int8, dancers", [("paper", False, 64), ("small", False, 256)])
def test_bench_many_dancers_at_30hz(benchmark, bench_models, bench_song, realtime, preset, int8, dancers):
    _, path = bench_models(preset, int8)
    model = DancerModel(path, threads=1)
    fig = {}
    benchmark.pedantic(lambda: fig.update(run_passes(model, bench_song, dancers, SECONDS, 0.0)), rounds=1, iterations=1)
    fig["load_avg_1m"] = os.getloadavg()[0]
    fig["scheduler"] = realtime
    benchmark.extra_info.update(fig)
    parts = " ".join(f"{p}={fig[f'{p}_p50_ms']:.2f}/{fig[f'{p}_p99_ms']:.2f}" for p in ("features", "step", "sample", "osc"))
    print(f"\n{preset}{' int8' if int8 else ''} x{dancers} at 30 Hz: frame p50 {fig['frame_p50_ms']:.2f} p99 "
          f"{fig['frame_p99_ms']:.2f} ms (b2b p50 {fig['b2b_frame_p50_ms']:.2f}); p50/p99 {parts}; "
          f"overruns {fig['overruns']}; load {fig['load_avg_1m']:.2f} {realtime}")
    assert fig["paced_over_b2b_frame_p50"] <= PACED_MAX_RATIO
    assert fig["frame_p50_ms"] < PERIOD_MS  # budget: it keeps the 30 Hz frame
