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


def bench_median_s(benchmark, fn, rounds: int, warmup: int = 10, iterations: int = 1) -> float:
    """Median wall time of one fn() call in seconds, measured through pytest-benchmark (its table and
    JSON get the figures); under --benchmark-disable, where pedantic calls fn once and keeps no
    stats, the same rounds are timed here instead, so the test's ratio is asserted either way."""
    benchmark.pedantic(fn, rounds=rounds, iterations=iterations, warmup_rounds=warmup)
    if benchmark.stats is not None:
        return float(benchmark.stats.stats.median)

    def batch():
        for _ in range(iterations):
            fn()
    return median_s(batch, rounds, warmup) / iterations


def paired_ratio(fn, baseline, rounds: int) -> tuple[float, float]:
    """(median over `rounds` of time(fn()) / time(baseline()), the baseline's median seconds), the two
    timed back to back in each round after one untimed call each: a neighbour's load that comes and
    goes then slows both sides of a pair alike, where two separate medians can each catch a different
    moment."""
    fn(), baseline()
    ratios, base_s = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        t1 = time.perf_counter()
        baseline()
        base_s.append(time.perf_counter() - t1)
        ratios.append((t1 - t0) / base_s[-1])
    return float(np.median(ratios)), float(np.median(base_s))
