"""One streaming feature hop (1470 samples at 44.1 kHz) against recomputing the features from the
last 5 s of audio with numpy/scipy/librosa every hop. Run: pytest bench/test_bench_features.py."""

from __future__ import annotations

import time

import librosa
import numpy as np
import scipy.signal

from engine import features as F

FS = F.SAMPLE_RATE
WINDOW = int(F.WINDOW_S * FS)


def make_audio(seconds=40.0):
    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.05, int(seconds * FS))
    for t0 in np.arange(0, seconds, 0.5):
        i = int(t0 * FS)
        x[i : i + 220] += 0.5 * np.sin(2 * np.pi * 2000 * np.arange(220) / FS)
    return x


def baseline_hop(last5s, sos_low, sos_high, rho):
    """The naive approach: every hop, redo the three features from the last 5 s with numpy/librosa."""
    frames = librosa.util.frame(np.concatenate([np.zeros(4410 - 441), last5s]), frame_length=4410, hop_length=441)
    P = np.sum(np.abs(np.fft.rfft(np.hanning(4412)[1:-1, None] * frames, 8192, axis=0)) ** 2, axis=0)
    y = np.diff(P)[-500:]
    y = y - y.mean()
    ac = librosa.autocorrelate(y)
    pc = float(np.max(rho * ac[30:151] / ac[0]))
    fluxes = []
    for sos in (sos_low, sos_high):
        xb = scipy.signal.sosfilt(sos, last5s)
        M = np.abs(librosa.stft(xb, n_fft=4096, hop_length=1102, win_length=2205, window=np.hamming(2205), center=False))
        fluxes.append(float(np.mean(np.linalg.norm(np.diff(M, axis=1), axis=0))))
    return pc, fluxes


def time_per_call(fn, n):
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        ts[k] = time.perf_counter() - t0
    return ts


def test_bench_stream_hop_vs_naive_recompute(benchmark):
    F.warm_up()
    x = make_audio()
    s = F.FeatureStream(FS)
    s.push(x[:WINDOW])
    start = WINDOW // F.HOP_SAMPLES + 1
    n_hops = (len(x) // F.HOP_SAMPLES) - start - 1
    hops = [x[(start + k) * F.HOP_SAMPLES : (start + k + 1) * F.HOP_SAMPLES] for k in range(n_hops)]
    s.push(x[WINDOW : start * F.HOP_SAMPLES])
    it = iter(range(10**9))

    def one_hop():
        s.push(hops[next(it) % n_hops])

    benchmark.pedantic(one_hop, rounds=600, iterations=1, warmup_rounds=20)
    # under --benchmark-disable pedantic runs once and keeps no stats: time the same hops here
    stream_ts = (np.array(benchmark.stats.stats.data) if benchmark.stats is not None
                 else time_per_call(lambda k: one_hop(), 600))

    sos_low, sos_high = (F.band_sos(b) for b in F.FLUX_BANDS_HZ)
    rho = F.resonance_curve()
    ends = [(start + k + 1) * F.HOP_SAMPLES for k in range(20)]
    base_ts = time_per_call(lambda k: baseline_hop(x[ends[k] - WINDOW : ends[k]], sos_low, sos_high, rho), 20)

    med_s, p99_s, med_b = np.median(stream_ts), np.percentile(stream_ts, 99), np.median(base_ts)
    ratio = med_b / med_s
    benchmark.extra_info.update(stream_median_ms=med_s * 1e3, stream_p99_ms=p99_s * 1e3,
                                baseline_median_ms=med_b * 1e3, ratio=ratio)
    print(f"\nstream hop median {med_s*1e3:.3f} ms p99 {p99_s*1e3:.3f} ms; naive {med_b*1e3:.1f} ms; ratio {ratio:.0f}x")
    assert ratio >= 100
