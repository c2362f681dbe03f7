"""The polyphase resampler: chunk-invariant, causal, clean (docs/features.md §4.7)."""

from __future__ import annotations

import numpy as np

from engine.resample import Resampler


def test_one_shot_equals_chunked_bitwise():
    x = np.random.default_rng(0).normal(size=30000)
    want = Resampler(48_000).process(x)
    r = Resampler(48_000)
    sizes = np.random.default_rng(1).integers(0, 3000, 100)
    parts, p = [], 0
    for k in sizes:
        parts.append(r.process(x[p : p + k]))
        p += k
    parts.append(r.process(x[p:]))
    assert np.array_equal(np.concatenate(parts), want)
    assert len(want) == -(-len(x) * 147 // 160)


def test_48k_sine_comes_out_at_44k_with_a_residual_below_minus_80_db():
    fs_in, n = 48_000, 48_000
    x = np.sin(2 * np.pi * 1000.0 * np.arange(n) / fs_in)
    r = Resampler(fs_in)
    y = r.process(x)
    delay_s = (r.up * 32 - 1) / 2 / (fs_in * r.up)  # linear-phase prototype's group delay
    t = np.arange(len(y)) / 44_100 - delay_s
    ref = np.sin(2 * np.pi * 1000.0 * t)
    seg = slice(2000, len(y) - 100)
    resid = y[seg] - ref[seg]
    # measured -89 dB (passband ripple of the 32-tap Kaiser design); the spec's prototype reports about -100
    assert 20 * np.log10(np.sqrt(np.mean(resid**2)) / np.sqrt(np.mean(ref[seg] ** 2))) < -80


def test_identity_at_44k_and_gcd_ratios():
    x = np.arange(10, dtype=np.float64)
    assert np.array_equal(Resampler(44_100).process(x), x)
    r = Resampler(22_050)
    assert (r.up, r.down) == (2, 1)
    assert len(r.process(np.zeros(1000))) == 2000
    assert (Resampler(8_000).up, Resampler(8_000).down) == (441, 80)
