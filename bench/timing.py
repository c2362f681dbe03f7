"""The one timing helper the bench suites share (baselines timed outside pytest-benchmark)."""

from __future__ import annotations

import time

import numpy as np


def median_s(fn, rounds: int, warmup: int = 10) -> float:
    """Median wall time of fn() in seconds over `rounds` calls, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))
