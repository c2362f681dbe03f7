"""The free-run loss (`dancer train --free-run W`, export/free_run_loss.py): the draw carries a
gradient through the chosen component, the score is zero for the dancer's own motion and grows
for a faster, calmer or folded free run, and a few updates on it move a model's free run towards
the dancer's speed."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from engine import normalise  # noqa: E402
from engine.contract import FPS, POSE_DIM  # noqa: E402
from engine.plausibility import fit_body_range  # noqa: E402
from engine.skeleton import INDEX, REST_POSE_M  # noqa: E402
from engine.skeleton import joint_bone_lengths, project_to_bones  # noqa: E402
from export.free_run_loss import (FreeRunPool, FreeRunScore, free_run, free_run_terms, lock_to_bones,  # noqa: E402
                                  reparameterised_sample)
from export.model import PRESETS, MDRNN  # noqa: E402
from tiny_dataset import train_run, write_tiny_dataset  # noqa: E402

T = 91  # three seconds of drawn frames after the start frame


def _dance(seconds_frames: int = T, amplitude_m: float = 0.2, hz: float = 1.0, seed: int = 0) -> np.ndarray:
    """(frames, 66) metres: the rest pose with the hands and ankles swinging sinusoidally."""
    t = np.arange(seconds_frames) / FPS
    pose = np.tile(np.asarray(REST_POSE_M, np.float64).reshape(1, POSE_DIM), (seconds_frames, 1))
    for k, joint in enumerate(("l_hand", "r_hand", "l_ankle", "r_ankle")):
        pose[:, 3 * INDEX[joint]] += amplitude_m * np.sin(2 * np.pi * hz * t + k + seed)
    return pose


def _score_for(motion_m: np.ndarray) -> tuple[FreeRunScore, np.ndarray, np.ndarray]:
    lo, hi = motion_m.min(0) - 1.0, motion_m.max(0) + 1.0  # wide: a fold stays inside the coordinate range
    body = fit_body_range(motion_m)
    return FreeRunScore(normalise.pose_span(lo, hi), lo, body["lo"], body["hi"]), lo, hi


def _units(motion_m, lo, hi) -> torch.Tensor:
    return torch.as_tensor(normalise.pose_to_unit(motion_m, lo, hi))[None]


def test_the_draw_has_a_gradient_through_the_chosen_component_only():
    torch.manual_seed(0)
    pi = torch.tensor([[-20.0, 20.0, -20.0]])  # component 1, always
    mu = torch.zeros(1, 3, 4, requires_grad=True)
    sigma = torch.ones(1, 3, 4, requires_grad=True)
    reparameterised_sample(pi, mu, sigma).sum().backward()
    assert mu.grad[0, 1].eq(1).all() and mu.grad[0, [0, 2]].eq(0).all()
    assert sigma.grad[0, 1].abs().sum() > 0 and sigma.grad[0, [0, 2]].eq(0).all()


def test_the_dancers_own_motion_scores_zero_and_faster_calmer_folded_or_strayed_runs_do_not():
    dance = _dance()
    score, lo, hi = _score_for(dance)
    true = _units(dance, lo, hi)
    speed, body = score(true[:, 0], true[:, 1:], true)
    assert float(speed) == pytest.approx(0.0, abs=1e-10) and float(body) == pytest.approx(0.0, abs=1e-6)
    for factor in (2.0, 0.5):  # twice as fast, half as fast: log 2 either way, the same penalty
        other = _units(_dance(amplitude_m=0.2 * factor), lo, hi)
        s, _ = score(other[:, 0], other[:, 1:], true)
        assert float(s) > 0.05
    folded = dance.copy()
    head = slice(3 * INDEX["head"], 3 * INDEX["head"] + 3)
    folded[:, head] = folded[:, 3 * INDEX["root"]:3 * INDEX["root"] + 3] + [0.0, 0.0, 0.1]  # head 10 cm over the pelvis
    f = _units(folded, lo, hi)
    _, b = score(f[:, 0], f[:, 1:], true)
    head_root = np.linalg.norm(dance[0, head] - dance[0, 3 * INDEX["root"]:3 * INDEX["root"] + 3])
    assert float(b) == pytest.approx(head_root - 0.1, rel=1e-3)  # metres below the training range's least
    moved = dance.copy()
    moved[:, 0::3] += 1.3  # 1.3 m to the side: a still joint 0.3 m past its range
    m = _units(moved, lo, hi)
    _, b = score(m[:, 0], m[:, 1:], true)  # the shape is the dancer's: only the range counts
    past = np.maximum(moved[1:] - hi, 0).sum(1).mean()  # metres past the range's top, summed per frame
    assert past > 18 * 0.3 - 1e-9 and float(b) == pytest.approx(past, rel=1e-3)


def test_the_torch_bone_lock_is_the_engines_and_the_free_run_stays_on_the_start_poses_skeleton():
    rng = np.random.default_rng(0)
    clean = np.asarray(REST_POSE_M, np.float64).reshape(1, 22, 3) + 0.02 * rng.standard_normal((5, 22, 3))
    noisy = clean + 0.01 * rng.standard_normal(clean.shape)
    lo, hi = clean.reshape(-1, POSE_DIM).min(0) - 0.3, clean.reshape(-1, POSE_DIM).max(0) + 0.3
    span, t = normalise.pose_span(lo, hi), lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    out = lock_to_bones(_units(noisy, lo, hi)[0], _units(clean, lo, hi)[0], t(span), t(lo))
    want = np.stack([project_to_bones(n, joint_bone_lengths(c)) for n, c in zip(noisy, clean)]).reshape(-1, POSE_DIM)
    assert np.abs(normalise.unit_to_pose(out.numpy(), lo, hi) - want).max() < 1e-5  # metres, float32 rounding
    torch.manual_seed(0)
    model = MDRNN(PRESETS["small"])
    x = torch.cat([_units(clean, lo, hi)[:, :1].repeat(1, 60, 1), torch.rand(1, 60, 3)], dim=-1)
    _, drawn = free_run(model, x, 35, 20, lock=(t(span), t(lo)))
    lengths = [joint_bone_lengths(normalise.unit_to_pose(d, lo, hi).reshape(1, 22, 3)) for d in drawn[0].detach().numpy()]
    assert np.allclose(lengths, joint_bone_lengths(clean[0]), atol=1e-5)


def test_the_free_run_feeds_back_its_own_draws_and_truncates_the_gradient():
    torch.manual_seed(0)
    model = MDRNN(PRESETS["small"])
    x = torch.rand(2, 100, model.cfg.n_inputs, requires_grad=True)
    anchor, drawn = free_run(model, x, 40, 45, chunk=30)
    assert drawn.shape == (2, 45, POSE_DIM) and torch.equal(anchor, x[:, 40, :POSE_DIM])
    # the first chunk's draws depend on the start frame through the fed-back poses, the second
    # chunk's do not (the cut); the warm-up before it carries no gradient at all
    first = torch.autograd.grad(drawn[:, 29].sum(), x, retain_graph=True)[0]
    assert first[:, 40].abs().sum() > 0 and first[:, :40].eq(0).all()
    second = torch.autograd.grad(drawn[:, 35].sum(), x, retain_graph=True)[0]
    assert second[:, :70].eq(0).all() and second[:, 70].abs().sum() > 0
    with pytest.raises(ValueError, match="too short"):
        free_run_terms(model, x[:, :60].detach(), None, 45)


def test_the_lead_dances_unscored_and_the_scored_part_starts_where_it_ended():
    """With a lead the scored draws continue the model's own run: the same random stream gives the
    same draws as one long run, and no gradient reaches the lead's frames."""
    model = MDRNN(PRESETS["small"])
    x = torch.rand(2, 100, model.cfg.n_inputs, requires_grad=True)
    torch.manual_seed(5)
    _, whole = free_run(model, x, 40, 50, chunk=100)
    torch.manual_seed(5)
    anchor, scored = free_run(model, x, 40, 30, chunk=100, lead=20)
    assert torch.allclose(anchor, whole[:, 19]) and torch.allclose(scored, whole[:, 20:], atol=1e-6)
    g = torch.autograd.grad(scored.sum(), x)[0]
    assert g[:, :60].eq(0).all() and g[:, 60:].abs().sum() > 0


def test_the_pools_dancers_carry_on_across_updates_and_restart_at_a_true_moment_when_old(monkeypatch):
    dance = _dance(seconds_frames=200)
    score, lo, hi = _score_for(dance)
    torch.manual_seed(0)
    model = MDRNN(PRESETS["small"])
    frames = [np.concatenate([normalise.pose_to_unit(dance, lo, hi), np.zeros((200, 3), np.float32)], axis=1)]
    pool = FreeRunPool(frames, rows=3, max_minutes=70 / (60 * FPS))  # 70 frames of its own dancing at most
    monkeypatch.setattr(FreeRunPool, "RESTART_P", 0.0)
    captured = []
    real_score = score.__call__
    monkeypatch.setattr(FreeRunScore, "__call__", lambda self, a, d, t: captured.append((a, d)) or real_score(a, d, t))
    pool.terms(model, score, frames=30, lead=0)  # fresh: every dancer starts at a true moment
    start = pool.pos.clone() - 30
    assert torch.allclose(captured[0][0], torch.as_tensor(frames[0][start.numpy(), :POSE_DIM]))
    pool.terms(model, score, frames=30, lead=0)  # carried on: it starts where the last update ended
    assert torch.equal(captured[1][0], captured[0][1][:, -1].detach()) and pool.age.eq(60).all()
    pool.terms(model, score, frames=30, lead=0)  # 90 frames old now, past the 70
    pool.terms(model, score, frames=30, lead=0)  # restarted: at a true moment again
    start = (pool.pos.clone() - 30) % 200
    assert pool.age.eq(30).all()
    assert torch.allclose(captured[3][0], torch.as_tensor(frames[0][start.numpy(), :POSE_DIM]))


def test_a_few_updates_on_the_speed_term_bring_a_too_fast_free_run_towards_the_dancers_speed():
    """A fresh network's draws are wide: its free run moves far faster than this calm dance."""
    torch.manual_seed(0)
    dance = _dance(seconds_frames=200, amplitude_m=0.05, hz=0.5)
    score, lo, hi = _score_for(dance)
    model = MDRNN(PRESETS["small"])
    x = torch.cat([_units(dance, lo, hi), torch.zeros(1, 200, model.cfg.n_inputs - POSE_DIM)], dim=-1).repeat(4, 1, 1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    before = []
    for step in range(25):
        speed, _ = free_run_terms(model, x, score, 90, generator_start=40)
        before.append(float(speed.detach()))
        opt.zero_grad()
        speed.backward()
        opt.step()
    assert np.mean(before[-5:]) < 0.5 * np.mean(before[:5])


def test_the_option_trains_and_rejects_bad_values(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "run", "--epochs", "1", "--seq-len", "80", "--free-run", "5",
                     "--free-run-frames", "30", "--free-run-lead", "10") == 0
    assert ("free-run loss: weight 5 (body 30), 30 frames scored after 10 unscored, carried on across updates for "
            "up to 10 min") in capsys.readouterr().out
    ckpt = torch.load(tmp_path / "run" / "best.pt", weights_only=False)
    assert ckpt["args"]["free_run"] == 5.0
    assert train_run(data, tmp_path / "bad", "--epochs", "1", "--free-run", "-1") == 2
    assert "--free-run must be a non-negative weight" in capsys.readouterr().err
    assert train_run(data, tmp_path / "bad", "--epochs", "1", "--seq-len", "80", "--free-run", "5", "--free-run-frames", "40",
                     "--free-run-lead", "10", "--free-run-minutes", "0") == 2  # from each window: it must fit
    assert "--free-run-frames must be 30 to 39" in capsys.readouterr().err
    assert train_run(data, tmp_path / "bad", "--epochs", "1", "--free-run", "5", "--free-run-frames", "20") == 2
    assert "--free-run-frames must be at least 30" in capsys.readouterr().err
    assert train_run(data, tmp_path / "bad", "--epochs", "1", "--free-run", "5", "--free-run-minutes", "-1") == 2
    assert "--free-run-minutes must be a non-negative number" in capsys.readouterr().err
