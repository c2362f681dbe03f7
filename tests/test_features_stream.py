"""Streaming equals batch bitwise (docs/audio-features.md §4.3, §6.2), robustness, alignment, golden values."""

from __future__ import annotations

import os

import numpy as np
import pytest

from engine import features as F
from features_signals import FS, bursts, clicks, noise

GOLDEN = os.path.join(os.path.dirname(__file__), "data", "features_golden.npz")


def stream(x, sizes, fs=FS):
    s = F.FeatureStream(fs)
    out, p, i = [], 0, 0
    while p < len(x):
        k = int(sizes[i % len(sizes)])
        out.append(s.push(x[p : p + k]))
        p += k
        i += 1
    return np.concatenate(out), s


@pytest.fixture(scope="module")
def signal():
    return clicks(120, 6.0) + noise(6.0, std=0.05, seed=2)


@pytest.mark.parametrize("sizes", [[1470], [4410], [7, 13, 101, 997, 1, 2], [44100]], ids=["1470", "4410", "primes", "1s"])
def test_stream_equals_batch_for_any_block_size(signal, sizes):
    got, s = stream(signal, sizes)
    want = F.extract(signal, FS)
    assert want.shape == (len(signal) // F.HOP_SAMPLES, 3)
    assert s.n_outputs == len(want)
    assert np.array_equal(got, want)


def test_stream_equals_batch_one_sample_at_a_time():
    x = clicks(120, 2.0) + noise(2.0, std=0.05, seed=4)
    assert np.array_equal(stream(x, [1])[0], F.extract(x, FS))


def test_stream_equals_batch_for_random_blocks_at_48k():
    x = noise(6.0, fs=48_000, std=0.1, seed=6) + clicks(100, 6.0, fs=48_000)
    sizes = np.random.default_rng(0).integers(0, 44100, 50)  # includes empty pushes
    got, _ = stream(x, sizes, fs=48_000)
    want = F.extract(x, 48_000)
    assert len(want) == (-(-len(x) * 147 // 160)) // F.HOP_SAMPLES
    assert np.array_equal(got, want)


def test_loud_to_silence_transition_in_short_pushes():
    x = np.concatenate([bursts(75.0, 3.0, amp=0.9) + noise(3.0, std=0.3, seed=7), np.zeros(6 * FS)])
    got, _ = stream(x, [333, 1, 2000])
    want = F.extract_all(x, FS)
    assert np.array_equal(got, F.extract(x, FS))
    # 5.5 s after the loud part ended (the last 0.5 s): only the filters' decaying tail is left, far below -80 dB of the peak,
    # and the pulse-clarity gate is shut
    assert np.all(want["sbf_low"][-15:] < 1e-4 * want["sbf_low"].max())
    assert np.all(want["pc"][-15:] == 0.0)


def test_stereo_int16_is_averaged_and_scaled():
    x = clicks(120, 3.0, amp=0.4)
    st = np.stack([x, 0.5 * x], axis=1)
    pcm = np.round(st * 32767).astype(np.int16)
    want = F.extract(pcm.astype(np.float64).mean(axis=1) / 32768, FS)
    assert np.array_equal(F.extract(pcm, FS), want)
    s = F.FeatureStream(FS, channels=2)
    assert np.array_equal(np.concatenate([s.push(pcm[:5000]), s.push(pcm[5000:])]), want)
    with pytest.raises(ValueError):
        s.push(np.zeros((10, 3)))


def test_non_finite_samples_become_zero_and_are_counted_in_both_paths():
    x = clicks(120, 3.0)
    dirty = x.copy()
    dirty[[100, 5000, 70000]] = [np.nan, np.inf, -np.inf]
    dirty[200] = 7.0  # clipped to 1
    clean = x.copy()
    clean[[100, 5000, 70000]] = 0.0
    clean[200] = 1.0
    got, s = stream(dirty, [1470])
    assert s.bad_samples == 3
    assert np.all(np.isfinite(got))
    assert np.array_equal(got, F.extract(clean, FS))
    assert np.array_equal(F.extract(dirty, FS), got)


def test_reset_starts_again_from_silence(signal):
    s = F.FeatureStream(FS)
    s.push(signal)
    s.reset()
    assert s.n_outputs == 0
    assert np.array_equal(s.push(signal), F.extract(signal, FS))


def test_align_to_frames_shifts_by_one_and_repeats_the_last_row():
    feats = np.arange(12, dtype=np.float64).reshape(4, 3) + 1
    a = F.align_to_frames(feats, 7)
    assert a.shape == (7, 3)
    assert np.all(a[0] == 0)
    np.testing.assert_array_equal(a[1:5], feats)
    np.testing.assert_array_equal(a[5:], np.repeat(feats[-1:], 2, axis=0))
    np.testing.assert_array_equal(F.align_to_frames(feats, 2), np.vstack([np.zeros(3), feats[0]]))
    assert np.all(F.align_to_frames(np.zeros((0, 3)), 3) == 0)


def golden_signals():
    return {
        "clicks_noise": clicks(120, 6.0) + noise(6.0, std=0.05, seed=11),
        "bursts_low_high": bursts(75.0, 6.0, amp=0.4) + bursts(4800.0, 6.0, amp=0.2, rate_hz=3.0),
        "noise_48k": noise(6.0, fs=48_000, std=0.2, seed=12),
    }


def test_golden_values_regression():
    """Outputs of this implementation stored by tests/data (regenerate only for a deliberate change)."""
    ref = np.load(GOLDEN)
    for name, x in golden_signals().items():
        fs = 48_000 if name.endswith("48k") else FS
        np.testing.assert_allclose(F.extract(x, fs), ref[name], rtol=1e-9, atol=1e-12, err_msg=name)


if __name__ == "__main__":  # python tests/test_features_stream.py regenerates the golden file
    np.savez(GOLDEN, **{n: F.extract(x, 48_000 if n.endswith("48k") else FS) for n, x in golden_signals().items()})
