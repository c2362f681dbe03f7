"""export/data/dataset.py: the dataset folder as training windows."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from engine import audio_io, features, normalise
from engine.errors import UsageError
from export.data.dataset import SequenceDataset, fit_norms, load_dataset, with_features_of
from tiny_dataset import write_tiny_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny"), frames=120)


def test_features_are_the_engines_aligned_features_and_cached(tiny):
    ds = load_dataset(tiny)
    rec = ds.recordings[0]
    audio, sr = audio_io.load_audio(str(rec.audio_path))
    expected = features.align_to_frames(features.extract(audio, sr), rec.n_frames)
    np.testing.assert_array_equal(rec.features, expected)
    cache = tiny / "features" / f"{rec.id}.npy"
    assert cache.is_file()
    # A cache that holds different numbers is used while its key matches ...
    np.save(cache, np.full((rec.n_frames, 3), 7.0))
    assert np.all(load_dataset(tiny).recordings[0].features == 7.0)
    # ... and recomputed once the audio file changes (mtime).
    st = os.stat(rec.audio_path)
    os.utime(rec.audio_path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    np.testing.assert_array_equal(load_dataset(tiny).recordings[0].features, expected)


def test_splits_and_norms_fitted_on_train_only(tiny):
    ds = load_dataset(tiny)
    assert ds.id == "tiny" and {k: len(v) for k, v in ds.splits().items()} == {"train": 4, "val": 2, "test": 1}
    norms = fit_norms(ds.split("train"))
    train_motion = np.concatenate([r.motion.reshape(-1, 66) for r in ds.split("train")])
    np.testing.assert_allclose(norms.pose_min, train_motion.min(0))
    np.testing.assert_allclose(norms.pose_max, train_motion.max(0))
    # The held-out recordings are not in the fit: their range differs from the train range.
    all_motion = np.concatenate([r.motion.reshape(-1, 66) for r in ds.recordings])
    assert not np.allclose(norms.pose_max, all_motion.max(0))


def test_windows_are_shifted_pose_targets_with_features(tiny):
    ds = load_dataset(tiny)
    train = ds.split("train")
    norms = fit_norms(train)
    seq = SequenceDataset(train, seq_len=50, stride=7, norms=norms)
    # floor((T - seq_len - 1) / stride) + 1 windows per recording of T = 120 frames
    assert len(seq) == 4 * ((120 - 50 - 1) // 7 + 1)
    x, y = seq[3]  # recording 0, start 21
    assert x.shape == (50, 69) and y.shape == (50, 66)
    rec = train[0]
    poses = normalise.pose_to_unit(rec.motion.reshape(-1, 66), norms.pose_min, norms.pose_max)
    np.testing.assert_array_equal(x[:, :66].numpy(), poses[21:71])
    np.testing.assert_array_equal(y.numpy(), poses[22:72])
    np.testing.assert_array_equal(x[:, 66:].numpy(), normalise.apply_feature_norm(rec.features[21:71], norms.feature_norm))
    # Paper count: 1800 frames, seq 300, stride 1 -> 1500 windows per recording.
    assert (1800 - 300 - 1) // 1 + 1 == 1500
    # Windows share memory with the per-recording array (no copies).
    assert x.data_ptr() == seq.frames[0][21].data_ptr()


def test_shuffled_features_come_from_another_recording(tiny):
    val = load_dataset(tiny).split("val")
    swapped = with_features_of(val, val)
    np.testing.assert_array_equal(swapped[0].features, val[1].features)
    np.testing.assert_array_equal(swapped[1].features, val[0].features)
    np.testing.assert_array_equal(swapped[0].motion, val[0].motion)


def _edit_manifest(root, fn):
    m = json.loads((root / "manifest.json").read_text())
    fn(m)
    (root / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("case, expect", [
    ("no_manifest", "manifest.json"),
    ("missing_key", "missing key 'split'"),
    ("missing_motion", "motion file"),
    ("missing_audio", "audio file"),
    ("bad_shape", "expected (T >= 2, 22, 3)"),
])
def test_bad_dataset_is_a_one_line_usage_error(tmp_path, case, expect):
    root = write_tiny_dataset(tmp_path / "d", splits=("train", "val"), frames=40)
    if case == "no_manifest":
        (root / "manifest.json").unlink()
    elif case == "missing_key":
        _edit_manifest(root, lambda m: m["recordings"][1].pop("split"))
    elif case == "missing_motion":
        (root / "motion" / "r01.npy").unlink()
    elif case == "missing_audio":
        (root / "audio" / "r01.wav").unlink()
    elif case == "bad_shape":
        np.save(root / "motion" / "r01.npy", np.zeros((40, 21, 3), np.float32))
    with pytest.raises(UsageError) as info:
        load_dataset(root)
    message = str(info.value)
    assert expect in message and "\n" not in message
