"""Streaming equals batch bitwise (docs/features.md §4.3, §6.2), robustness, alignment, golden values."""

from __future__ import annotations


import numpy as np
import pytest

from engine import features as F
from features_signals import FS, bursts, clicks, noise
from project_files import ROOT

GOLDEN = str(ROOT / "tests" / "data" / "features_golden.npz")


def stream(x, sizes, fs=FS, beat=False, names=None):
    s = F.FeatureStream(fs, beat=beat, names=names)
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


@pytest.mark.parametrize("beat", [False, True], ids=["3", "beat"])
@pytest.mark.parametrize("sizes", [[1470], [4410], [7, 13, 101, 997, 1, 2], [44100]], ids=["1470", "4410", "primes", "1s"])
def test_stream_equals_batch_for_any_block_size(signal, sizes, beat):
    got, s = stream(signal, sizes, beat=beat)
    want = F.extract(signal, FS, beat=beat)
    assert want.shape == (len(signal) // F.HOP_SAMPLES, 5 if beat else 3)
    assert s.n_outputs == len(want)
    assert np.array_equal(got, want)


@pytest.mark.parametrize("fs", [FS, 48_000])
@pytest.mark.parametrize("sizes", [pytest.param([1], id="1", marks=pytest.mark.slow),  # one sample a call: 4-5 s
                                   pytest.param([7, 13, 101, 997, 1, 2], id="primes"), pytest.param([1470], id="1470"),
                                   pytest.param([30000], id="big")])
def test_every_feature_stream_equals_batch(sizes, fs):
    """All seven features (the beat tracker and the quick ones too), any chunking, 44.1 and 48 kHz."""
    x = noise(4.0, fs=fs, std=0.05, seed=9) + clicks(130, 4.0, fs=fs)
    got, s = stream(x, sizes, fs=fs, names=F.ALL_FEATURE_NAMES)
    want = F.extract(x, fs, names=F.ALL_FEATURE_NAMES)
    assert want.shape[1] == len(F.ALL_FEATURE_NAMES) == 7
    assert np.array_equal(got, want)
    assert np.array_equal(want[:, :5], F.extract(x, fs, beat=True))  # asking for more changes nothing


@pytest.mark.parametrize("beat", [False, True], ids=["3", "beat"])
def test_stream_equals_batch_one_sample_at_a_time(beat):
    x = clicks(120, 2.0) + noise(2.0, std=0.05, seed=4)
    assert np.array_equal(stream(x, [1], beat=beat)[0], F.extract(x, FS, beat=beat))


@pytest.mark.parametrize("beat", [False, True], ids=["3", "beat"])
def test_stream_equals_batch_for_random_blocks_at_48k(beat):
    x = noise(6.0, fs=48_000, std=0.1, seed=6) + clicks(100, 6.0, fs=48_000)
    sizes = np.random.default_rng(0).integers(0, 44100, 50)  # includes empty pushes
    got, _ = stream(x, sizes, fs=48_000, beat=beat)
    want = F.extract(x, 48_000, beat=beat)
    assert len(want) == (-(-len(x) * 147 // 160)) // F.HOP_SAMPLES
    assert np.array_equal(got, want)


def test_beat_leaves_the_three_features_bitwise_unchanged(signal):
    five = F.extract(signal, FS, beat=True)
    assert np.array_equal(five[:, :3], F.extract(signal, FS))
    assert F.FeatureStream(FS, beat=True).names == ("pulse_clarity", "flux_low", "flux_high", "beat_sin", "beat_cos")
    assert F.ALL_FEATURE_NAMES == F.FeatureStream(FS, beat=True).names + ("onset", "loudness")
    fields = F.extract_all(signal, FS, beat=True)
    assert np.array_equal(fields["beat_sin"], five[:, 3]) and np.array_equal(fields["beat_cos"], five[:, 4])
    assert np.all(np.isfinite(five)) and np.abs(five[:, 3:]).max() <= 1.0


def test_beat_stream_cleans_dirty_odd_channel_audio_as_batch():
    x = clicks(110, 5.0) + noise(5.0, std=0.05, seed=9)
    st = np.stack([x, -0.5 * x, 0.25 * x], axis=1)  # 3 channels
    st[[10, 30000, 90000], 1] = [np.nan, np.inf, 1e300]
    st[50000, 0] = -1e9  # clipped to -1
    mono = st.mean(axis=1)  # channels are averaged first, then the mono sample is cleaned
    mono[~np.isfinite(mono)] = 0.0
    want = F.extract(np.clip(mono, -1.0, 1.0), FS, beat=True)
    sizes = [1, 2205, 333, 4410, 7]
    s = F.FeatureStream(FS, channels=3, beat=True)
    out, p, i = [], 0, 0
    while p < len(st):
        k = sizes[i % len(sizes)]
        out.append(s.push(st[p : p + k]))
        p, i = p + k, i + 1
    got = np.concatenate(out)
    assert s.bad_samples == 2  # the NaN and the inf; 1e300 / 3 is finite and clipped to 1
    assert np.all(np.isfinite(got))
    assert np.array_equal(got, want)
    assert np.array_equal(got, F.extract(st, FS, beat=True))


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


@pytest.mark.parametrize("beat", [False, True], ids=["3", "beat"])
def test_reset_starts_again_from_silence(signal, beat):
    s = F.FeatureStream(FS, beat=beat)
    s.push(signal)
    s.reset()
    assert s.n_outputs == 0
    assert np.array_equal(s.push(signal), F.extract(signal, FS, beat=beat))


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


if __name__ == "__main__":  # python tests/engine/test_features_stream.py regenerates the golden file
    np.savez(GOLDEN, **{n: F.extract(x, 48_000 if n.endswith("48k") else FS) for n, x in golden_signals().items()})


def test_an_edited_kernel_file_drops_the_cached_kernels_that_compiled_it_in():
    """numba checks a cached function against its own file only; stream.advance compiles in beat.py's
    kernels, so the package keeps its sources' hash beside the cache and flushes when it changes."""
    from pathlib import Path

    from engine.features import stream
    folder = getattr(getattr(stream.advance, "_cache", None), "_cache_path", None)
    if folder is None:
        pytest.skip("numba caching is off")
    marker = Path(folder) / "engine.features.stream.advance.sources"
    assert stream.drop_stale_kernels() is False  # nothing changed since the import
    marker.write_text("the hash of an older beat.py")
    assert stream.drop_stale_kernels() is True
    assert marker.read_text() != "the hash of an older beat.py"
    assert stream.drop_stale_kernels() is False
    x = clicks(120, 2.0)
    assert np.array_equal(stream.FeatureStream(FS, beat=True).push(x), F.extract(x, FS, beat=True))
