"""A 60 s dance to BVH (engine.bvh.bvh_bytes: the rotation solve and the text of every frame),
against np.savetxt writing the same frames' channel values (the baseline, same run).

Asserted: the whole conversion takes <= MAX_RATIO x np.savetxt of its numbers alone (numpy's own
text writer: our text pass costs about what it does, the solve about as much again), and <= BUDGET_S
on one core (the issue's budget for a 60 s dance). Measured on a 2-vCPU AMD EPYC, pinned to one
core, load 2.4-4.2: 0.075-0.17 s for the conversion, savetxt 0.04-0.11 s, ratio 1.0-2.2 (bench/README.md).

Run: .venv/bin/python -m pytest bench/test_bench_bvh.py -q -s
"""

from __future__ import annotations

import io
import os

import numpy as np

from engine.bvh import ANGLE_DECIMALS, POSITION_DECIMALS, bvh_bytes, frame_values, make_layout
from engine.contract import FPS
from engine.skeleton import REST_POSE_WORLD_M, joint_bone_lengths, project_to_bones
from timing import bench_median_s, median_s

DANCE_S = 60
BUDGET_S = 1.0  # the budget: a 60 s dance to BVH in at most a second on one core
MAX_RATIO = 5.0  # solve + text against numpy's text writer alone (measured 1.0-3.2 on a shared 2-vCPU AMD EPYC)
ROUNDS = 5


def sixty_seconds_of_dance() -> np.ndarray:
    """(1800, 22, 3) metres: every joint swaying on its own, on the rest skeleton, root travelling."""
    t = np.arange(DANCE_S * FPS) / FPS
    rng = np.random.default_rng(0)
    wobble = 0.03 * np.sin(2 * np.pi * rng.uniform(0.2, 1.5, (22, 3)) * t[:, None, None] + rng.uniform(0, 6, (22, 3)))
    m = project_to_bones(REST_POSE_WORLD_M[None] + wobble, joint_bone_lengths(REST_POSE_WORLD_M))
    return m + np.stack([0.5 * np.sin(t / 5), 0.5 * np.cos(t / 5), 0 * t], -1)[:, None]


def test_bench_bvh_of_a_60_s_dance(benchmark):
    motion = sixty_seconds_of_dance()
    layout = make_layout(joint_bone_lengths(REST_POSE_WORLD_M))
    values = frame_values(motion, layout)
    fmt = [f"%.{POSITION_DECIMALS[layout.units]}f"] * 3 + [f"%.{ANGLE_DECIMALS}f"] * (values.shape[1] - 3)

    def savetxt():
        np.savetxt(io.BytesIO(), values, fmt=fmt)

    baseline = median_s(savetxt, ROUNDS, warmup=1)
    ours = bench_median_s(benchmark, lambda: bvh_bytes(motion, layout), ROUNDS, warmup=1)
    fig = {"bvh_s": ours, "savetxt_s": baseline, "ratio": ours / baseline, "frames": len(motion),
           "load_avg_1m": os.getloadavg()[0]}
    benchmark.extra_info.update(fig)
    print("\nbvh: " + " ".join(f"{k}={v:.4f}" for k, v in fig.items()))
    assert ours <= BUDGET_S
    assert fig["ratio"] <= MAX_RATIO
