"""Sampler per frame (K = 3, D = 66, one dancer) against a numpy implementation in the same run.

Asserted: the numba draw is at least MIN_SPEEDUP x the numpy one, timed in the same run (the
20 us per frame target, docs/performance-notes.md: numpy 11-15 us, numba 2-5 us, is printed, not asserted:
an absolute time on a shared machine says more about the neighbours than about the sampler).
Run: .venv/bin/python -m pytest bench/test_bench_sampler.py --benchmark-only
"""

from __future__ import annotations

import time

import numpy as np

from engine.sampler import MixtureSampler, warm_up
from timing import bench_median_s  # noqa: E402

K, D = 3, 66
TARGET_US = 20.0  # reported
MIN_SPEEDUP = 2.0
ROUNDS = 300
ITERATIONS = 20


def numpy_sample(rng, pi_logits, mu, sigma, temperature=1.0, sigma_temperature=1.0):
    """The same draw written plainly in numpy: the baseline."""
    logits = pi_logits[0] / temperature
    p = np.exp(logits - logits.max())
    k = min(int(np.searchsorted(np.cumsum(p), rng.random() * p.sum(), side="right")), len(p) - 1)
    return mu[0, k] + sigma[0, k] * np.sqrt(sigma_temperature) * rng.standard_normal(mu.shape[2])


def median_us(fn, rounds=ROUNDS, iterations=ITERATIONS):
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(iterations):
            fn()
        times.append((time.perf_counter() - t0) / iterations)
    return 1e6 * float(np.median(times))


def inputs():
    rng = np.random.default_rng(0)
    return (rng.normal(size=(1, K)).astype(np.float32), rng.uniform(size=(1, K, D)).astype(np.float32),
            rng.uniform(0.01, 0.1, (1, K, D)).astype(np.float32))


def test_bench_sampler_per_frame_vs_numpy(benchmark):
    warm_up()
    pi, mu, sigma = inputs()
    sampler = MixtureSampler(seed=0)
    rng = np.random.default_rng(0)
    numpy_us = median_us(lambda: numpy_sample(rng, pi, mu, sigma))
    numba_us = 1e6 * bench_median_s(benchmark, lambda: sampler.sample(pi, mu, sigma), ROUNDS, warmup=10,
                                    iterations=ITERATIONS)
    benchmark.extra_info.update({"numba_us": numba_us, "numpy_us": numpy_us, "speedup_vs_numpy": numpy_us / numba_us,
                                 "target_us": TARGET_US})
    print(f"\nsampler K={K} D={D}: numba {numba_us:.1f} us, numpy {numpy_us:.1f} us ({numpy_us / numba_us:.1f}x)")
    assert numpy_us / numba_us >= MIN_SPEEDUP
