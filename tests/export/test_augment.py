"""Heading augmentation (export/data/augment.py, `dancer train --yaw-augment`)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.skeleton import INDEX, REST_POSE_M, bone_lengths
from export.data.augment import rotate_yaw, yaw_range


def _motion(frames: int = 90) -> np.ndarray:
    t = np.arange(frames) / 30.0
    m = np.repeat(REST_POSE_M[None], frames, axis=0).copy()
    m[:, INDEX["l_hand"], 1] += 0.2 * np.sin(2 * np.pi * t)
    return m - m[:, INDEX["root"]:INDEX["root"] + 1]


def test_rotation_keeps_heights_and_bones_and_numpy_equals_torch():
    torch = pytest.importorskip("torch")
    m = _motion().reshape(-1, 66)
    r = rotate_yaw(m, 0.7)
    np.testing.assert_allclose(r.reshape(-1, 22, 3)[..., 2], m.reshape(-1, 22, 3)[..., 2])
    np.testing.assert_allclose(bone_lengths(r.reshape(-1, 22, 3)), bone_lengths(m.reshape(-1, 22, 3)), atol=1e-12)
    # a quarter turn sends +Y (the facing direction) to -X
    head = REST_POSE_M[INDEX["head"]] + np.array([0.0, 0.1, 0.0])
    pose = np.tile(head, 22)
    np.testing.assert_allclose(rotate_yaw(pose, np.pi / 2).reshape(22, 3)[0], [-head[1], head[0], head[2]], atol=1e-12)
    t = rotate_yaw(torch.from_numpy(m.astype(np.float32)), 0.7)
    np.testing.assert_allclose(t.numpy(), r, atol=1e-5)


def test_the_range_holds_every_heading_of_the_data():
    m = _motion()
    lo, hi = yaw_range(m)
    for theta in np.linspace(-np.pi, np.pi, 13):
        r = rotate_yaw(m.reshape(-1, 66), theta)
        assert (r >= lo - 1e-9).all() and (r <= hi + 1e-9).all()
    # and no wider than needed: the largest radius is reached by some rotation
    radius = np.sqrt(m[..., 0] ** 2 + m[..., 1] ** 2).max(axis=0)
    np.testing.assert_allclose(hi.reshape(22, 3)[:, 0], radius)


def test_augmented_windows_are_rotated_copies_of_the_recording(tmp_path):
    pytest.importorskip("torch")
    from export.data.dataset import Recording, SequenceDataset, fit_norms

    m = _motion(120).astype(np.float32)
    feats = np.random.default_rng(0).uniform(0, 1, (120, 3)) * [1, 0.1, 0.01]
    rec = Recording(id="r", motion=m, features=feats, dancer="d", stimulus="s", split="train",
                    audio_path=tmp_path / "a.wav")
    norms = fit_norms([rec], yaw_augment=True)
    plain = SequenceDataset([rec], 30, 30, norms)
    aug = SequenceDataset([rec], 30, 30, norms, yaw_augment=True)
    span = np.maximum(norms.pose_max - norms.pose_min, 1e-3)
    headings = []
    for i in range(len(aug)):
        (x, y), (x0, _) = aug[i], plain[i]
        np.testing.assert_array_equal(x[:, 66:].numpy(), x0[:, 66:].numpy())  # the music is not rotated
        poses = x[:, :66].numpy() * span + norms.pose_min
        start = aug.index[i][1]
        true = m[start:start + 30].reshape(30, 66)
        # the same window turned by one angle: heights equal, and the head's heading turned
        np.testing.assert_allclose(poses.reshape(30, 22, 3)[..., 2], true.reshape(30, 22, 3)[..., 2], atol=1e-5)
        h, h0 = poses.reshape(30, 22, 3)[0, INDEX["head"]], true.reshape(30, 22, 3)[0, INDEX["head"]]
        theta = np.arctan2(h[1], h[0]) - np.arctan2(h0[1], h0[0])
        np.testing.assert_allclose(poses, rotate_yaw(true, theta), atol=1e-4)
        headings.append(theta % (2 * np.pi))
        assert (x[:, :66].numpy() >= -1e-5).all() and (x[:, :66].numpy() <= 1 + 1e-5).all()
        np.testing.assert_allclose(y[:-1].numpy(), x[1:, :66].numpy(), atol=1e-6)  # targets are the next inputs
    assert np.ptp(headings) > 0.5  # the angle differs from window to window
