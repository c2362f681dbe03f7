"""The beat tracker's and the quick features' cost: one streaming feature hop with all seven features
against the paper's 3-feature hop (whose cost is the flux kernels'), the two interleaved hop by hop in
the same run (the shared machine's load hits both alike). The issue's budget is 0.1 ms a 1/30 s frame,
about the 3-feature hop's own cost on these machines, so the assertion is a ratio: the added time at
most MAX_ADDED_RATIO of the 3-feature hop.
Run: pytest bench/test_bench_beat.py -q -s."""

from __future__ import annotations

import os
import time

import numpy as np

from engine import features as F

FS = F.SAMPLE_RATE
HOPS = 1500  # 50 s of hops per stream
MAX_ADDED_RATIO = 1.0  # tracker + quick features: at most the 3-feature hop's median again


def test_bench_beat_and_quick_features_cost_at_most_the_paper_features(benchmark):
    F.warm_up()
    rng = np.random.default_rng(0)
    seconds = 10.0
    x = rng.normal(0, 0.05, int(seconds * FS))
    for t0 in np.arange(0, seconds, 0.5):  # 120 BPM clicks over noise: the tracker locks and stays busy
        i = int(t0 * FS)
        x[i : i + 220] += 0.5 * np.sin(2 * np.pi * 2000 * np.arange(220) / FS)
    n_hops = len(x) // F.HOP_SAMPLES
    hops = [x[k * F.HOP_SAMPLES : (k + 1) * F.HOP_SAMPLES] for k in range(n_hops)]
    plain, beat = F.FeatureStream(FS), F.FeatureStream(FS, names=F.ALL_FEATURE_NAMES)
    for s in (plain, beat):  # past the first 5 s: every window full
        for h in hops[:160]:
            s.push(h)
    t_plain, t_beat = np.empty(HOPS), np.empty(HOPS)
    for k in range(HOPS):
        h = hops[(160 + k) % n_hops]
        for s, ts in ((plain, t_plain), (beat, t_beat)) if k % 2 else ((beat, t_beat), (plain, t_plain)):
            t0 = time.perf_counter()
            s.push(h)
            ts[k] = time.perf_counter() - t0
    it = iter(range(10**9))
    benchmark.pedantic(lambda: beat.push(hops[160 + next(it) % (n_hops - 160)]), rounds=200, iterations=1, warmup_rounds=5)

    med_p, med_b = np.median(t_plain) * 1e3, np.median(t_beat) * 1e3
    added, ratio = med_b - med_p, med_b / med_p
    benchmark.extra_info.update(hop3_median_ms=med_p, hop7_median_ms=med_b, added_ms=added, ratio=ratio,
                                hop7_p99_ms=np.percentile(t_beat, 99) * 1e3)
    print(f"\nfeature hop median: 3 features {med_p:.3f} ms, all 7 {med_b:.3f} ms (+{added:.3f} ms, "
          f"ratio {ratio:.3f}); p99 {np.percentile(t_plain, 99)*1e3:.3f} / {np.percentile(t_beat, 99)*1e3:.3f} ms; "
          f"load {os.getloadavg()[0]:.2f}")
    assert added <= MAX_ADDED_RATIO * med_p
