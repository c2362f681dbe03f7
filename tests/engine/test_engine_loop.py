"""The engine's frame step and clock, in-process with a real onnxruntime model (no sockets)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from engine.clock import FrameClock
from engine.generate import generate
from engine.loop import FPS, Engine
from engine.model import DancerModel
from engine.recorder import NpyAppender
from engine.sampler import MixtureSampler
from engine.sources import ArraySource
from project_files import ROOT

SR = 44_100
LOW_SIGMA_T = 1e-4  # the random model's sigma is ~1 in unit space; this keeps draws inside the range


def _music(seconds: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    clicks = (np.sin(2 * np.pi * 2 * t) > 0.99).astype(float)  # 2 Hz click track
    return 0.3 * np.sin(2 * np.pi * 220 * t) * (0.5 + clicks) + 0.01 * rng.standard_normal(len(t))


@pytest.fixture(scope="module")
def model(random_model_path):
    return DancerModel(random_model_path)


def _engine(model, **kw):
    kw.setdefault("sigma_temperature", LOW_SIGMA_T)
    return Engine(model, MixtureSampler(seed=kw.pop("seed", 0)), **kw)


def test_live_ticks_equal_offline_generate_bitwise(model):
    """The real-time path (source -> feature stream -> step) and `dancer generate` give the same dance."""
    audio = _music(2.0)
    offline, feats = generate(model, audio, SR, seed=3, sigma_temperature=LOW_SIGMA_T)
    live = _engine(model, seed=3, source=ArraySource(audio, SR))
    rec = []
    live.recorder = type("R", (), {"append": lambda self, p, f: rec.append((p.copy(), f.copy()))})()
    for k in range(len(offline)):
        live.tick(k / FPS)  # exactly what Engine.run does at deadline k, without the waiting
    poses = np.stack([p for p, _ in rec]).reshape(-1, 22, 3).astype(np.float32)
    assert offline.shape == (60, 22, 3) and offline.dtype == np.float32
    np.testing.assert_array_equal(np.stack([f for _, f in rec]).astype(np.float32), feats)
    np.testing.assert_array_equal(poses, offline)
    assert np.isfinite(offline).all()


def test_same_seed_same_dance_other_seed_other_dance(model):
    audio = _music(1.0)
    a, _ = generate(model, audio, SR, seed=1, sigma_temperature=0.01)
    b, _ = generate(model, audio, SR, seed=1, sigma_temperature=0.01)
    c, _ = generate(model, audio, SR, seed=2, sigma_temperature=0.01)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


def test_nan_output_restores_prime_and_repeats_last_good_pose(model):
    eng = _engine(model)
    good = eng.step(np.array([0.5, 1.0, 1.0])).copy()
    eng.model.state = [np.full_like(a, np.nan) for a in eng.model.state]  # a blown-up state
    bad = eng.step(np.array([0.5, 1.0, 1.0]))
    assert eng.stats["resets"] == 1
    np.testing.assert_array_equal(bad, good)
    snapshot_state = eng.rule.snapshot[0]
    for got, want in zip(eng.model.state, snapshot_state):
        np.testing.assert_array_equal(got, want)
    after = eng.step(np.array([0.5, 1.0, 1.0]))
    assert np.isfinite(after).all() and eng.stats["resets"] == 1


def test_a_reset_glides_from_the_last_good_pose_on_the_skeleton(model):
    """After a bad output: the bad frame repeats the last good pose, the next RESET_BLEND_FRAMES
    glide to the restarted dance (every bone at the model's length), and the model itself is fed
    the snapshot pose with the snapshot state (so the restart is the start again, not a blend)."""
    from engine.reset_rule import RESET_BLEND_FRAMES
    from engine.skeleton import joint_bone_lengths
    eng = _engine(model)
    feats = np.array([0.5, 1.0, 1.0])
    for _ in range(5):
        good = eng.step(feats).copy()
    eng.model.state = [np.full_like(a, np.nan) for a in eng.model.state]
    np.testing.assert_array_equal(eng.step(feats), good)  # the bad frame
    np.testing.assert_array_equal(eng.model_poses[0], eng.rule.snapshot[1][0])  # fed the snapshot pose
    glide = []
    for _ in range(RESET_BLEND_FRAMES + 1):
        out = eng.step(feats).copy()
        glide.append((out, eng.model_poses[0].copy()))
    # how far along from the last good pose (0) to the model's pose (1), per frame: linear steps
    along = [1 - np.abs(out - fed).sum() / np.abs(good - fed).sum() for out, fed in glide]
    want = [(k + 1) / RESET_BLEND_FRAMES for k in range(RESET_BLEND_FRAMES)] + [1.0]
    np.testing.assert_allclose(along, want, atol=0.1)  # the bone lock bends a straight blend a little
    assert [float(np.abs(out - fed).max()) for out, fed in glide[-2:]] == [0.0, 0.0]  # then the model's own dance
    for out, _ in glide:
        np.testing.assert_allclose(joint_bone_lengths(out.reshape(1, 22, 3)), model.bone_lengths, atol=1e-6)
    assert eng.stats["resets"] == 1


def test_the_shipped_model_free_runs_a_minute_and_keeps_dancing():
    """Regression: the old reset (state back, pose kept) re-diverged at once, about 1 400 resets a
    minute with the dancer frozen. Now: a handful of resets and the body keeps moving."""
    from engine import features
    from engine.music import make_stimulus
    path = ROOT / "models" / "default.onnx"
    eng = Engine(DancerModel(str(path)), MixtureSampler(seed=0))
    song = make_stimulus("house_120", seconds=60, seed=0)
    heard = features.extract(song, SR, names=eng.model.features)  # the features the shipped model names
    poses = eng.run_offline(features.align_to_frames(heard, 1800)).reshape(-1, 22, 3)
    speed = np.linalg.norm(np.diff(poses, axis=0), axis=-1).mean() * FPS
    assert eng.stats["resets"] <= 30, eng.stats["resets"]
    assert speed > 0.15, speed  # m/s, mean joint speed (frozen: 0.04)


def test_diverging_pose_is_never_emitted(model):
    # sigma temperature 100 throws draws far beyond the divergence margin (half the training span,
    # at least 20 cm), even once they are put back on the skeleton
    from engine.normalise import range_margin_m
    eng = _engine(model, sigma_temperature=100.0)
    margin = range_margin_m(eng.model.pose_min, eng.model.pose_max)
    lo, hi = eng.model.pose_min - margin - 1e-6, eng.model.pose_max + margin + 1e-6
    for _ in range(20):
        pose = eng.step(np.array([0.5, 1.0, 1.0]))
        assert np.isfinite(pose).all() and (pose >= lo).all() and (pose <= hi).all()
    assert eng.stats["resets"] >= 15


@pytest.mark.parametrize("block", [
    np.full((1470, 1), np.nan, np.float32),
    np.full(1470, 1e30),
    np.zeros((1470, 5)),  # a channel count the stream never saw
    np.zeros((10, 2, 2)),  # not audio at all
    np.array(["x"] * 10),
])
def test_bad_audio_block_never_stops_the_stream(model, block):
    class Bad(ArraySource):
        def read_new(self, t_s):
            return block

    eng = _engine(model, source=Bad(np.zeros(10), SR))
    for k in range(3):
        eng.tick(k / FPS)
    assert eng.frame == 3
    assert np.isfinite(eng.features).all() and np.isfinite(eng.last_pose).all()


def test_follow_mode_feeds_the_prime_and_reset_rewinds_it(model):
    # temperature ~0 and sigma temperature 0 make the draw the most likely mean: deterministic
    det = dict(mode="follow", temperature=1e-7, sigma_temperature=0.0)
    eng = _engine(model, **det)
    for _ in range(5):
        eng.step(eng.silence)
    assert eng.follow_index == 5
    eng.reset_to_prime()
    assert eng.follow_index == 0
    after_reset = eng.step(eng.silence).copy()
    fresh = _engine(model, **det)  # primed from scratch: same state, same input, same prediction
    np.testing.assert_array_equal(fresh.step(fresh.silence), after_reset)
    # and the prime really drives it: following the prime differs from generating from the same state
    gen = _engine(model, mode="generate", temperature=1e-7, sigma_temperature=0.0)
    for _ in range(10):
        gen.step(gen.silence)
        eng.step(eng.silence)
    assert np.abs(gen.last_pose - eng.last_pose).max() > 1e-4


@pytest.mark.timing
def test_clock_keeps_the_grid_and_skips_after_a_stall():
    clock = FrameClock(FPS)
    times = []
    for k in range(1, 16):
        if k == 5:
            time.sleep(0.1)  # a 100 ms stall: three deadlines missed
        clock.wait_next()
        times.append(clock.clock() - clock.t0)
    assert clock.overruns == 1
    ks = np.round(np.array(times) * FPS)
    # every emission sits on the grid (t0 + k/30): median within 1 ms; on this shared 2-core machine a
    # preempted wake-up can be a scheduler slice (~3-4 ms) late, so the worst case gets a third of a period
    dev = np.abs(np.array(times) - ks / FPS)
    assert np.median(dev) < 0.001 and dev.max() < 1 / FPS / 3
    assert np.diff(ks).min() >= 1 and np.diff(ks).max() >= 3


def test_npy_recording_is_valid_at_every_flush(tmp_path):
    path = tmp_path / "rec.npy"
    rec = NpyAppender(path, (22, 3))
    assert np.load(path).shape == (0, 22, 3)
    for i in range(10):
        rec.append(np.full(66, i))
    rec.flush()
    rec.append(np.full(66, 99))  # appended, not flushed: a kill here keeps the first 10
    loaded = np.load(path)
    assert loaded.shape == (10, 22, 3) and loaded[9, 0, 0] == 9
    rec.close()
    assert np.load(path).shape == (11, 22, 3)
