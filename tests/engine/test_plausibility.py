"""The body-plausibility rule (engine.plausibility): what it measures, what it rejects, and that the
engine resets a dancer whose sampled body shape leaves the training set's."""

from __future__ import annotations

import numpy as np
import pytest

from engine import plausibility as pl
from engine.skeleton import INDEX, REST_POSE_M


def _swaying(frames: int = 300) -> np.ndarray:
    """(T, 22, 3) the rest pose with arms swinging and a gentle lean: a small training set."""
    t = np.arange(frames) / 30.0
    poses = np.repeat(REST_POSE_M[None], frames, axis=0).copy()
    for hand, sign in (("l_hand", 1), ("r_hand", -1)):
        poses[:, INDEX[hand], 1] += sign * 0.15 * np.sin(2 * np.pi * t)
    poses[:, :, 1] += 0.03 * np.sin(2 * np.pi * 0.3 * t)[:, None] * (REST_POSE_M[:, 2] - REST_POSE_M[:, 2].min())[None]
    return poses - poses[:, INDEX["root"]:INDEX["root"] + 1]


def test_measures_of_the_rest_pose():
    m = pl.body_measures(REST_POSE_M)
    root = REST_POSE_M[INDEX["root"]]
    assert m[0] == pytest.approx(np.linalg.norm(REST_POSE_M[INDEX["head"]] - root))
    assert m[1] == pytest.approx(np.linalg.norm(REST_POSE_M[INDEX["l_hand"]] - root))
    assert m[4] == pytest.approx(np.linalg.norm(REST_POSE_M[INDEX["r_ankle"]] - root))
    assert m[5] > 0.99  # upright
    # lying on the back: the spine along -Y, uprightness ~0; upside down: ~-1
    lying = REST_POSE_M @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    assert abs(pl.body_measures(lying)[5]) < 0.05
    assert pl.body_measures(REST_POSE_M * np.array([1, 1, -1]))[5] < -0.99


def test_the_training_shapes_pass_and_a_crouch_a_flung_limb_lying_and_nan_fail():
    train = _swaying()
    bounds = pl.limits(pl.fit_body_range(train))
    assert pl.plausible(train.reshape(-1, 66), bounds).all()
    crouch = train[0].copy()
    crouch[[INDEX["head"], INDEX["neck"]], 2] = [0.02, 0.01]  # head 2 cm above the root
    flung = train[0].copy()
    flung[INDEX["r_hand"]] = [2.0, 0.0, 0.0]
    lying = train[0] @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    nan = train[0].copy()
    nan[3, 1] = np.nan
    got = pl.plausible(np.stack([crouch, flung, lying, nan]).reshape(4, 66), bounds)
    assert not got.any()


def test_margins_allow_a_little_more_than_training_did():
    train = _swaying()
    rng = pl.fit_body_range(train)
    lo, hi = pl.limits(rng)
    assert np.all(lo[:-1] <= np.asarray(rng["lo"][:-1]) - pl.BODY_MARGIN_MIN_M + 1e-12)
    assert hi[-1] == pytest.approx(rng["hi"][-1] + pl.UPRIGHT_MARGIN)
    reach = train[0].copy()
    reach[INDEX["l_hand"], 1] += 0.05  # 5 cm further than training reached: still a body
    assert pl.plausible(reach.reshape(1, 66), (lo, hi)).all()


def test_a_malformed_body_range_is_a_model_error(tmp_path, random_checkpoint_dict):
    """Export loads what it wrote with the engine's reader, so a bad range never reaches a file."""
    from engine.model import ModelError
    from export.onnx.export import export_checkpoint

    ckpt = dict(random_checkpoint_dict, body_range={"names": ["head_root_m"], "lo": [0.0], "hi": [1.0]})
    path = tmp_path / "bad_body.onnx"
    with pytest.raises(ModelError, match="body_range"):
        export_checkpoint(ckpt, path, parity_steps=5)
    assert not path.exists()


@pytest.fixture(scope="module")
def narrow_model(tmp_path_factory, random_checkpoint_dict):
    """The random small model with a body range fitted on its own (gently swaying) prime: its
    free-wandering draws break it often."""
    from engine.model import DancerModel
    from export.onnx.export import export_checkpoint

    prime = np.asarray(random_checkpoint_dict["prime"]["poses"])
    ckpt = dict(random_checkpoint_dict, body_range=pl.fit_body_range(prime))
    path = tmp_path_factory.mktemp("models") / "narrow_body.onnx"
    export_checkpoint(ckpt, path, parity_steps=5)
    return DancerModel(path)


def test_the_engine_resets_a_collapsing_dancer_and_never_feeds_back_a_collapsed_pose(narrow_model, random_model_path):
    from engine.loop import Engine
    from engine.model import DancerModel
    from engine.sampler import MixtureSampler

    feats = np.array([0.5, 0.02, 0.005])
    eng = Engine(narrow_model, MixtureSampler(seed=0), sigma_temperature=0.05, steer=False)  # the rule alone
    fed = []
    for _ in range(150):
        eng.step(feats)
        fed.append(eng.model_poses.copy())
    assert eng.stats["collapses"] > 0 and eng.stats["resets"] >= eng.stats["collapses"] > 0
    assert pl.plausible(np.concatenate(fed), narrow_model.body_bounds).all()
    # the same weights without a body range (a model exported before the rule): the rule is off
    plain = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), sigma_temperature=0.05)
    for _ in range(150):
        plain.step(feats)
    assert plain.stats["collapses"] == 0 and plain.steer is None  # and the body keeper has no range to keep


def test_the_body_keeper_holds_the_dancer_in_the_training_shapes_with_fewer_resets(narrow_model):
    """The same random model and seed with and without engine.steer: the keeper steers drawn poses
    back, so the dancer is reset less often; what is fed back stays plausible either way."""
    from engine.loop import Engine
    from engine.sampler import MixtureSampler

    feats = np.array([0.5, 0.02, 0.005])
    runs = {}
    for steer in (False, True):
        eng = Engine(narrow_model, MixtureSampler(seed=0), sigma_temperature=0.05, steer=steer)
        fed = []
        for _ in range(150):
            eng.step(feats)
            fed.append(eng.model_poses.copy())
        assert pl.plausible(np.concatenate(fed), narrow_model.body_bounds).all()
        runs[steer] = eng.stats
    assert runs[False]["steered"] == 0 and runs[True]["steered"] > 0
    assert runs[True]["resets"] < runs[False]["resets"]
