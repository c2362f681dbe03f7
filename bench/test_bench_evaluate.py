"""The evaluation rollout: all conditions x recordings x seeds in one batch, against running each
row on its own (batch 1), measured in the same run on the small preset (random weights, one thread).

The default `dancer evaluate` batch is 2 test recordings x 4 conditions (follow) + 5 seeds of each
(generate) = 48 rows; the target is >= 5x the throughput (row-frames per second) of batch 1.
Run: .venv/bin/python -m pytest bench/test_bench_evaluate.py --benchmark-only -s
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("torch")

from engine.model import DancerModel  # noqa: E402
from export.evaluate.rollout import rollout_conditions  # noqa: E402
from timing import bench_median_s  # noqa: E402

FRAMES = 120
FOLLOW_ROWS, SEEDS = 8, 5  # 2 recordings x 4 conditions; 5 sampled rollouts each
PRIME = 60
MIN_SPEEDUP = 5.0


@pytest.fixture(scope="module")
def small_model(bench_models):
    return DancerModel(bench_models("small")[1], threads=1)  # random weights, seed 0 (bench/conftest.py)


def inputs(model, rows):
    rng = np.random.default_rng(0)
    poses = model.pose_min + rng.uniform(0.3, 0.7, (rows, FRAMES, 66)) * (model.pose_max - model.pose_min)
    return model.encode(poses, rng.uniform(0.0, 0.02, (rows, FRAMES, 3)))


def run_batched(model, frames):
    gen_feats = np.repeat(frames[..., 66:], SEEDS, axis=0)
    prime = np.repeat(frames[:, :PRIME, :66], SEEDS, axis=0)
    return rollout_conditions(model, frames, gen_feats, prime, SEEDS, frames[..., :66], 0, 1.0, 1.0, progress=False)


def run_one_by_one(model, frames):
    for f in range(len(frames)):  # each follow row alone, then each of its seeds' generate rows alone
        one = frames[f:f + 1]
        rollout_conditions(model, one, one[..., 66:][:0], one[:, :PRIME, :66][:0], 1, one[..., :66], 0, 1.0, 1.0, progress=False)
        for s in range(SEEDS):
            rollout_conditions(model, one[:0], one[..., 66:], one[:, :PRIME, :66], 1, None, s, 1.0, 1.0, progress=False)


def test_bench_batched_rollout_vs_batch_1(benchmark, small_model):
    frames = inputs(small_model, FOLLOW_ROWS)
    run_one_by_one(small_model, frames[:1])  # warm numba and onnxruntime
    t0 = time.perf_counter()
    run_one_by_one(small_model, frames)
    single_s = time.perf_counter() - t0
    batched_s = bench_median_s(benchmark, lambda: run_batched(small_model, frames), rounds=3, warmup=1)
    rows = FOLLOW_ROWS * (1 + SEEDS)
    speedup = single_s / batched_s
    benchmark.extra_info.update({"rows": rows, "frames": FRAMES, "batched_ms_per_frame": 1e3 * batched_s / FRAMES,
                                 "batch1_ms_per_row_frame": 1e3 * single_s / (FRAMES * rows), "speedup": speedup})
    print(f"\nbatched {rows} rows: {1e3 * batched_s / FRAMES:.3f} ms/frame; batch 1: "
          f"{1e3 * single_s / (FRAMES * rows):.3f} ms/row-frame; speedup {speedup:.1f}x (target >= {MIN_SPEEDUP:g}x)")
    assert speedup >= MIN_SPEEDUP
