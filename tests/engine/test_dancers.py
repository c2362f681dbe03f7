"""Many dancers from one engine: one batched step per frame, each dancer independent.

A batched step of N dancers must equal N single-dancer runs (own state, own prime offset, own
sampler stream), and `dancer run --dancers 3` must send three complete, different skeletons.
"""

from __future__ import annotations

import socket
import subprocess
import time

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle

from engine.loop import Engine, prime_offsets
from engine.reset_rule import RESET_BLEND_FRAMES
from engine.normalise import range_margin_m
from engine.model import DancerModel
from engine.sampler import MixtureSampler
from engine.skeleton import JOINTS, project_to_bones
from cli_helpers import DANCER, ENV, free_port  # noqa: E402

LOW_SIGMA_T = 1e-4  # keeps the random model's draws inside the pose range (no resets)
FEATS = np.array([0.5, 0.02, 0.005])
STEPS = 12
N = 3


def _single_dancer_run(path, dancer: int, dancers: int, seed: int = 0,
                       sigma_t: float = LOW_SIGMA_T) -> tuple[np.ndarray, int]:
    """Dancer `dancer` of `dancers` done alone at batch 1 -> (poses (STEPS, 66) metres, resets).

    Its sampler stream is the sampler's stream `dancer` (a batch of dancer + 1 streams, only its
    row used: the sampler's streams do not depend on the batch size). The bad-output rule is the
    engine's: a non-finite or out-of-range draw puts state and pose back at the prime snapshot, and
    what is emitted glides there from the last good pose over RESET_BLEND_FRAMES; every draw is
    put back on the model's skeleton first (the engine's bone lock)."""
    model = DancerModel(path)
    sampler = MixtureSampler(seed=seed, batch=dancer + 1)
    poses, feats = model.prime_poses, model.prime_features
    n = len(poses)
    offset = prime_offsets(n, dancers)[dancer]
    margin_m = range_margin_m(model.pose_min, model.pose_max)

    def draw(pi, mu, sigma):
        # the engine's frame: the draw decoded to metres once, bone-locked and checked there
        rows = dancer + 1
        units = sampler.sample(np.repeat(pi, rows, 0), np.repeat(mu, rows, 0), np.repeat(sigma, rows, 0), 1.0, sigma_t)
        row = model.decode(units[dancer:dancer + 1])
        if np.isfinite(row).all():
            row = project_to_bones(row.reshape(-1, 22, 3), model.bone_lengths).reshape(1, 66)
        good = (not sampler.last_bad[dancer] and np.isfinite(row).all()
                and (row >= model.pose_min - margin_m).all() and (row <= model.pose_max + margin_m).all())
        return row, good

    for t in range(n):
        idx = (offset + t) % n
        out = model.step(model.encode(poses[idx][None], feats[idx][None]))
    drawn, good = draw(*out)
    pose = drawn[0] if good else poses[-1]
    snapshot, snapshot_pose = model.state, pose.copy()
    result, resets, emitted, glide_from, left = [], 0, pose, None, 0
    for _ in range(STEPS):
        drawn, good = draw(*model.step(model.encode(pose[None], FEATS[None])))
        if good:
            pose = drawn[0]
        else:
            resets += 1
            model.state, pose = snapshot, snapshot_pose.copy()
            glide_from, left = emitted, RESET_BLEND_FRAMES
        if left:
            w = left / RESET_BLEND_FRAMES
            emitted = glide_from if w == 1 else project_to_bones(
                (w * glide_from + (1 - w) * pose).reshape(22, 3), model.bone_lengths).reshape(66)
            left -= 1
        else:
            emitted = pose
        result.append(emitted)
    return np.stack(result), resets


@pytest.mark.parametrize("sigma_t", [LOW_SIGMA_T, 0.3], ids=["no-resets", "with-resets"])
def test_batched_step_equals_single_dancer_runs(random_model_path, sigma_t):
    eng = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), dancers=N, sigma_temperature=sigma_t)
    batched = np.stack([eng.step(FEATS).copy() for _ in range(STEPS)])  # (STEPS, N, 66)
    assert batched.shape == (STEPS, N, 66)
    total_resets = 0
    for i in range(N):
        alone, resets = _single_dancer_run(random_model_path, i, N, sigma_t=sigma_t)
        total_resets += resets
        # a batched GEMM may round differently from batch 1: 1e-5 m is far below any motion
        np.testing.assert_allclose(batched[:, i], alone, atol=1e-5, rtol=0)
    assert eng.stats["resets"] == total_resets  # and each dancer reset exactly when it would alone
    assert (total_resets == 0) == (sigma_t == LOW_SIGMA_T), total_resets
    # and they are different dancers (own prime offset, own stream)
    for i in range(N):
        for j in range(i + 1, N):
            assert np.abs(batched[:, i] - batched[:, j]).max() > 1e-3


def test_a_diverged_dancer_resets_alone(random_model_path):
    def run(poison: bool):
        eng = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), dancers=N, sigma_temperature=LOW_SIGMA_T)
        eng.step(FEATS)
        before = eng.last_poses.copy()
        if poison:
            state = eng.model.state
            for array in state:
                array[1] = np.nan  # dancer 1 blows up
            eng.model.state = state
        eng.step(FEATS)
        return eng, before

    clean, _ = run(False)
    poisoned, before = run(True)
    assert poisoned.stats["resets"] >= 1 and np.isfinite(poisoned.last_poses).all()
    np.testing.assert_array_equal(poisoned.last_poses[1], before[1])  # dancer 1 repeats its last good pose
    snapshot = poisoned.rule.snapshot[0]
    for got, want, other in zip(poisoned.model.state, snapshot, clean.model.state):
        np.testing.assert_array_equal(got[1], want[1])  # dancer 1's state is its prime snapshot again
        np.testing.assert_array_equal(got[[0, 2]], other[[0, 2]])  # the others never noticed
    np.testing.assert_array_equal(poisoned.last_poses[[0, 2]], clean.last_poses[[0, 2]])


def _parse(data: bytes) -> dict:
    bundle = OscBundle(data)
    return {m.address: list(m.params) for m in bundle}


@pytest.mark.timing
def test_run_with_three_dancers_sends_three_complete_different_skeletons(random_model_path, tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.settimeout(0.5)
    proc = subprocess.Popen(DANCER + ["run", "--model", str(random_model_path),
                                      "--dancers", str(N), "--seconds", "1.5", "--sigma-temperature", "0.01",
                                      "--osc-out", f"127.0.0.1:{rx.getsockname()[1]}", "--osc-in", f"127.0.0.1:{free_port()}"],
                            env=ENV, stderr=subprocess.PIPE)
    bundles = []
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            try:
                bundles.append(_parse(rx.recv(65536)))
            except socket.timeout:
                if proc.poll() is not None:
                    break
        err = proc.communicate(timeout=20)[1].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
        rx.close()
    assert proc.returncode == 0, err
    by_dancer = {i: [b for b in bundles if f"/dancer/{i}/pose" in b] for i in range(N)}
    for i in range(N):
        got = by_dancer[i]
        assert len(got) >= 30, f"dancer {i}: {len(got)} bundles in 1.5 s at 30 Hz"
        want = {f"/dancer/{i}/frame", f"/dancer/{i}/pose", f"/dancer/{i}/features"}
        want |= {f"/dancer/{i}/joint/{name}" for name in JOINTS}
        for bundle in got:
            assert set(bundle) == want  # one complete skeleton per bundle, nothing of another dancer
            assert len(bundle[f"/dancer/{i}/pose"]) == 66 and np.isfinite(bundle[f"/dancer/{i}/pose"]).all()
    assert not any("/dancer/pose" in b for b in bundles)  # no un-numbered stream when N > 1
    # the same frame index of different dancers: different poses (independent dancers)
    frames = [{b[f"/dancer/{i}/frame"][0]: np.array(b[f"/dancer/{i}/pose"]) for b in by_dancer[i]} for i in range(N)]
    common = sorted(set(frames[0]) & set(frames[1]) & set(frames[2]))
    assert len(common) >= 20
    for k in common[:20]:
        assert np.abs(frames[0][k] - frames[1][k]).max() > 1e-4 and np.abs(frames[1][k] - frames[2][k]).max() > 1e-4


@pytest.mark.parametrize("value", ["0", "-2"])
def test_dancers_below_one_is_a_usage_error(value):
    from engine.cli import main
    assert main(["run", "--dancers", value, "--seconds", "1"]) == 2
