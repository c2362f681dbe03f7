"""The body keeper's cost (engine.steer): Engine.step of the shipped model with the keeper against
the same step without it, interleaved frame by frame in the same run, on the same features.

The keeper measures six body distances of every drawn pose and, on the frames whose shape left the
training range, blends and re-locks them: it must not move the frame budget. Asserted: the median
step with the keeper is <= MAX_RATIO x the median step without it, interleaved in the same run
(small model, one dancer; measured +0.019-0.027 ms on a 0.35-0.40 ms step, 1.05-1.08x; the added
ms are printed).

Run: NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_steer.py -q -s
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from engine.build import build_engine
from engine.model_files import default_model_path, load_model

FRAMES = 2000
MAX_RATIO = 1.2


def test_bench_keeper_adds_little_to_a_step(benchmark):
    path = default_model_path()
    if path is None:
        pytest.skip("no shipped model")
    engines = {on: build_engine(load_model(str(path), threads=1), steer=on, seed=1) for on in (True, False)}
    if engines[True].steer is None:
        pytest.skip("the shipped model has no body_range: the keeper is off for it")
    feats = np.array([0.6, 0.02, 0.004] + [0.0] * (engines[True].model.n_features - 3))
    times = {True: [], False: []}
    for _ in range(50):
        for eng in engines.values():
            eng.step(feats)

    def run():
        for _ in range(FRAMES):
            for on, eng in engines.items():  # interleaved: both see the same load
                t0 = time.perf_counter()
                eng.step(feats)
                times[on].append(time.perf_counter() - t0)

    benchmark.pedantic(run, rounds=1, iterations=1)
    med = {on: 1e3 * float(np.median(v)) for on, v in times.items()}
    steered = engines[True].stats["steered"] / (FRAMES + 51)
    fig = {"step_ms_keeper": med[True], "step_ms_plain": med[False], "added_ms": med[True] - med[False],
           "ratio": med[True] / med[False], "steered_fraction": steered, "load_avg_1m": os.getloadavg()[0]}
    benchmark.extra_info.update(fig)
    print("\nkeeper: " + " ".join(f"{k}={v:.4f}" for k, v in fig.items()))
    assert fig["ratio"] <= MAX_RATIO
