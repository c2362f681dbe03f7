"""A velocity-head model (dancer train --head velocity) in the engine: its delay line (the last 66
units of h0) holds the pose fed last, and a correction the engine makes to a draw before feeding it
back (bone lock, body keeper) goes into the delay line too, so the model extrapolates the draw's
velocity and not the correction (without it the keeper's pulls tripled the body speed)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.contract import POSE_DIM
from engine.loop import Engine
from engine.model import DancerModel
from engine.normalise import pose_to_unit
from engine.sampler import MixtureSampler

pytest.importorskip("torch")


def _velocity_model(tmp_path_factory, velocity_dropout: float):
    from export.onnx.export import export_checkpoint, random_checkpoint

    ckpt = random_checkpoint("small", seed=5, velocity=True)
    ckpt["config"] = {**ckpt["config"], "velocity_dropout": velocity_dropout}
    path = tmp_path_factory.mktemp("models") / f"velocity_{velocity_dropout}.onnx"
    export_checkpoint(ckpt, path, parity_steps=50)
    return path


@pytest.fixture(scope="module")
def velocity_model_path(tmp_path_factory):
    """A velocity model that free-runs told its previous pose (trained with --velocity-dropout 0)."""
    return _velocity_model(tmp_path_factory, 0.0)


@pytest.fixture(scope="module")
def blind_model_path(tmp_path_factory):
    """A velocity model trained with --velocity-dropout 0.5: it free-runs without the previous pose."""
    return _velocity_model(tmp_path_factory, 0.5)


def _frames(model: DancerModel, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.3, 0.7, (n, 1, POSE_DIM + model.n_features)).astype(np.float32)


def test_a_carried_correction_is_what_feeding_the_corrected_pose_would_have_been(velocity_model_path):
    """Up to the LSTM units' memory of the uncorrected pose (a 1e-5 effect): the velocity, which
    is what the correction would otherwise turn into motion, is the corrected pose's."""
    a, b = DancerModel(velocity_model_path), DancerModel(velocity_model_path)
    assert a.velocity_head and not a.generate_blind
    frames = _frames(a, 2, 0)
    delta = np.random.default_rng(1).normal(0, 0.05, (1, POSE_DIM)).astype(np.float32)
    a.step(frames[0])
    a.carry_correction(delta)  # as if frames[0]'s pose had been frames[0] + delta
    shifted = frames[0].copy()
    shifted[:, :POSE_DIM] += delta
    b.step(shifted)
    carried, fed = a.step(frames[1])[1].copy(), b.step(frames[1])[1].copy()
    uncarried = DancerModel(velocity_model_path).step_frames(frames)[1][1]
    assert np.abs(carried - fed).max() < 0.01 * np.abs(uncarried - fed).max()


def test_carry_correction_leaves_a_residual_model_alone(random_model_path):
    model = DancerModel(random_model_path)
    assert not model.velocity_head
    model.step(_frames(model, 1, 2)[0])
    before = model.state
    model.carry_correction(np.ones((1, POSE_DIM), np.float32))
    for x, y in zip(before, model.state):
        np.testing.assert_array_equal(x, y)


def test_the_engine_feeds_the_keepers_correction_into_the_delay_line(velocity_model_path):
    """In generate mode, after every step: (pose fed next) - (delay line) = (draw) - (pose fed now),
    the draw's own velocity, whatever the bone lock and the keeper did to it."""
    model = DancerModel(velocity_model_path)
    engine = Engine(model, MixtureSampler(seed=0))
    draws = []
    sample = engine.sampler.sample

    def recording_sample(*args, **kw):  # a spy: the real sampler's draw, kept for the check
        draws.append(sample(*args, **kw).copy())
        return draws[-1]

    engine.sampler.sample = recording_sample
    feats = np.array([0.5, 1.0, 1.0])
    corrected = 0
    for _ in range(60):
        fed_now = pose_to_unit(engine.model_poses, model.pose_min, model.pose_max).reshape(1, POSE_DIM)
        resets = engine.stats["resets"]
        engine.step(feats)
        if engine.stats["resets"] != resets:
            continue  # the state went back to the prime's: nothing to compare
        fed_next = pose_to_unit(engine.model_poses, model.pose_min, model.pose_max).reshape(1, POSE_DIM)
        delay = model.state[0][:, -POSE_DIM:]
        np.testing.assert_allclose(fed_next - delay, draws[-1] - fed_now, atol=1e-5)
        corrected += int(np.abs(fed_next - draws[-1]).max() > 1e-4)
    assert corrected >= 15  # the bone lock and keeper moved many draws: the check had work to do


def test_a_blind_model_generates_without_its_previous_pose_and_follows_with_it(blind_model_path):
    """Every generate-mode step of a --velocity-dropout model starts from an empty delay line (its
    own draws' noise never becomes velocity); in follow mode, fed the recording, it keeps it."""
    model = DancerModel(blind_model_path)
    assert model.velocity_head and model.generate_blind
    seen = []
    step = model.step

    def recording_step(frame):  # a spy: the delay line each real step is called with
        seen.append(model.state[0][:, -POSE_DIM:].copy())
        return step(frame)

    model.step = recording_step
    feats = np.array([0.5, 1.0, 1.0])
    for mode in ("generate", "follow"):
        engine = Engine(model, MixtureSampler(seed=0), mode=mode)
        seen.clear()
        for _ in range(10):
            engine.step(feats)
        delays = np.abs(np.concatenate(seen[1:])).max(axis=1)
        if mode == "generate":
            assert np.all(delays == 0.0)
        else:
            assert np.all(delays > 0.0)
