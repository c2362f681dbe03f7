"""The body keeper (engine.steer): poses inside the training set's body range pass bit for bit; a
folded one is pulled back towards the mean shape, on the skeleton, the root kept."""

from __future__ import annotations

import numpy as np
import pytest

from engine import plausibility as pl
from engine.skeleton import INDEX, REST_POSE_M, joint_bone_lengths
from engine.plausibility import mean_shape
from engine.steer import STEER_GAIN, BodySteer


def _training(frames: int = 300) -> np.ndarray:
    """(T, 22, 3) the rest pose with arms swinging: a small training set, root at the origin."""
    t = np.arange(frames) / 30.0
    poses = np.repeat(REST_POSE_M[None], frames, axis=0).copy()
    for hand, sign in (("l_hand", 1), ("r_hand", -1)):
        poses[:, INDEX[hand], 1] += sign * 0.10 * np.sin(2 * np.pi * t)
    return poses - poses[:, INDEX["root"]:INDEX["root"] + 1]


@pytest.fixture()
def keeper():
    train = _training()
    lengths = joint_bone_lengths(train)
    return BodySteer(pl.fit_body_range(train), mean_shape(train), lengths), train, lengths


def _crouch(pose: np.ndarray, drop_m: float) -> np.ndarray:
    """The pose with both knees and ankles pulled up by drop_m (the free run's fold)."""
    p = pose.copy()
    for j in ("l_knee", "r_knee", "l_ankle", "r_ankle", "l_foot", "r_foot", "l_toe", "r_toe"):
        p[INDEX[j], 2] += drop_m * (1.0 if "knee" not in j else 0.5)
    return p


def test_training_poses_pass_unchanged(keeper):
    steer, train, _ = keeper
    rows = train.reshape(-1, 66)
    out, steered = steer.apply(rows)
    assert not steered.any()
    assert np.array_equal(out, rows)  # bit for bit: the keeper never touches the data's own shapes


def test_a_fold_is_pulled_back_on_the_skeleton_with_the_root_kept(keeper):
    steer, train, lengths = keeper
    moved = train[7] + np.array([0.4, -0.2, 0.05])  # the dancer has walked; the keeper keeps where
    shallow, deep = _crouch(moved, 0.002), _crouch(moved, 0.25)
    nan = moved.copy()
    nan[3, 0] = np.nan
    rows = np.stack([shallow, deep, nan]).reshape(3, 66)
    beta = steer.blend(rows)
    assert 0 < beta[0] < 1 and beta[1] == 1.0 and beta[2] == 0.0  # deeper: pulled harder; NaN: the rule's
    out, steered = steer.apply(rows)
    assert steered.tolist() == [True, True, False]
    assert np.isnan(out[2]).any()  # left for the bad-output rule to catch
    before, after = pl.body_measures(rows[:2]), pl.body_measures(out[:2])
    foot = pl.BODY_MEASURES.index("l_foot_root_m")
    lo = np.asarray(pl.fit_body_range(train)["lo"])
    assert np.all(lo[foot] - after[:, foot] < lo[foot] - before[:, foot])  # closer to the training range
    assert after[1, foot] >= lo[foot] - 0.01  # the deep fold is back to (about) a training shape
    p = out[:2].reshape(2, 22, 3)
    np.testing.assert_allclose(p[:, INDEX["root"]], moved[INDEX["root"]][None].repeat(2, 0), atol=1e-12)
    np.testing.assert_allclose(joint_bone_lengths(p[1:2]), lengths, atol=1e-9)


def test_gain_sets_how_far_past_the_range_the_pull_is_complete(keeper):
    steer, train, _ = keeper
    m = pl.body_measures(train)
    lo = m.min(axis=0)
    pose = _crouch(train[0], 0.0)
    rows = np.stack([_crouch(pose, d) for d in (0.0, 0.05, 0.5)]).reshape(3, 66)
    depth = np.maximum(lo - pl.body_measures(rows), 0).max(axis=1)
    np.testing.assert_allclose(steer.blend(rows), np.minimum(STEER_GAIN * depth, 1.0), atol=1e-12)
