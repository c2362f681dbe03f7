"""The free-run loss (`dancer train --free-run W`, export/train/free_run_loss.py): the draw carries a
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
from export.train.free_run_loss import (TRAIN_NOISE_SEED, FreeRunPool, FreeRunScore, free_run, free_run_terms,  # noqa: E402
                                        lock_to_bones, pool_sounds)
from export.model import MDRNN, PRESETS, mixture_sample  # noqa: E402
from tiny_dataset import train_run, write_tiny_dataset  # noqa: E402

T = 91  # three seconds of drawn frames after the start frame


def _dance(seconds_frames: int = T, amplitude_m: float = 0.2, hz: float = 1.0, seed: int = 0) -> np.ndarray:
    """(frames, 66) metres: the rest pose with the hands and ankles swinging sinusoidally."""
    t = np.arange(seconds_frames) / FPS
    pose = np.tile(np.asarray(REST_POSE_M, np.float64).reshape(1, POSE_DIM), (seconds_frames, 1))
    for k, joint in enumerate(("l_hand", "r_hand", "l_ankle", "r_ankle")):
        pose[:, 3 * INDEX[joint]] += amplitude_m * np.sin(2 * np.pi * hz * t + k + seed)
    return pose


def _score_for(motion_m: np.ndarray, **options) -> tuple[FreeRunScore, np.ndarray, np.ndarray]:
    lo, hi = motion_m.min(0) - 1.0, motion_m.max(0) + 1.0  # wide: a fold stays inside the coordinate range
    body = fit_body_range(motion_m)
    return FreeRunScore(normalise.pose_span(lo, hi), lo, body["lo"], body["hi"], **options), lo, hi


def _units(motion_m, lo, hi) -> torch.Tensor:
    return torch.as_tensor(normalise.pose_to_unit(motion_m, lo, hi))[None]


def test_the_draw_has_a_gradient_through_the_chosen_component_only():
    torch.manual_seed(0)
    pi = torch.tensor([[-20.0, 20.0, -20.0]])  # component 1, always
    mu = torch.zeros(1, 3, 4, requires_grad=True)
    sigma = torch.ones(1, 3, 4, requires_grad=True)
    mixture_sample(pi, mu, sigma).sum().backward()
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
    monkeypatch.setattr(FreeRunScore, "__call__",
                        lambda self, a, d, t, timed=None, heard=None: captured.append((a, d)) or real_score(a, d, t, timed, heard))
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


def test_the_bounce_is_scored_apart_from_the_joints_speeds():
    """A root that bobs three times as deep barely changes the all-joint mean speed, but the bounce
    part (root height over the feet, as export.measures.root_bounce measures it) sees it."""
    from export.measures import root_bounce

    dance = _dance()
    t = np.arange(T) / FPS
    deep = dance.copy()
    for depth, pose in ((0.02, dance), (0.06, deep)):
        pose[:, 3 * INDEX["root"] + 2] += depth * np.sin(2 * np.pi * 2.0 * t)
    score, lo, hi = _score_for(np.concatenate([dance, deep]))
    s0, s1 = (score.speeds(score.metres(_units(m, lo, hi))) for m in (dance, deep))
    assert torch.allclose(s0[..., :2], s1[..., :2])  # hands and feet: the same
    assert float((s1[..., 2] / s0[..., 2]).max()) < 1.1  # every joint: hardly moved
    assert torch.allclose(s1[..., 3] / s0[..., 3], torch.tensor(3.0), rtol=0.05)  # the bounce: three times
    per_second = root_bounce(deep.reshape(T, 22, 3))[:FPS * 3].reshape(3, FPS).mean(1)
    assert np.allclose(s1[0, :, 3].numpy(), per_second, rtol=0.1)  # the evaluation's measure, per second
    speed, _ = score(*(lambda u: (u[:, 0], u[:, 1:]))(_units(deep, lo, hi)), _units(dance, lo, hi))
    assert float(speed) > 0.05


def test_only_rows_danced_to_what_they_heard_have_a_speed_to_keep():
    dance = _dance()
    score, lo, hi = _score_for(dance)
    true = _units(dance, lo, hi).repeat(2, 1, 1)
    fast = true.clone()
    fast[1] = _units(_dance(amplitude_m=0.6), lo, hi)[0]  # row 1 three times as fast
    speed, body = score(fast[:, 0], fast[:, 1:], true, torch.tensor([True, False]))
    assert float(speed) == pytest.approx(0.0, abs=1e-10)
    assert float(body) > 0.01  # the untimed row's wide swings still leave the body range: its body counts
    assert float(score(fast[:, 0], fast[:, 1:], true)[0]) > 0.05  # timed, the same row counts
    none, _ = score(fast[:, 0], fast[:, 1:], true, torch.tensor([False, False]))
    assert float(none) == 0.0


def test_with_a_still_floor_silence_must_keep_moving_and_nothing_above_the_floor_counts():
    dance = _dance()
    score, lo, hi = _score_for(dance, still=0.25)
    true = _units(dance, lo, hi).repeat(3, 1, 1)
    runs = true.clone()
    runs[1] = _units(np.repeat(dance[:1], len(dance), axis=0), lo, hi)[0]  # row 1 stands still
    runs[2] = _units(_dance(amplitude_m=0.1), lo, hi)[0]  # row 2 at half the dancer's speed: above 0.25x
    untimed = torch.tensor([False, False, False])
    still, _ = score(runs[:, 0], runs[:, 1:], true, untimed)
    moving, _ = score(runs[[0, 2], 0], runs[[0, 2], 1:], true[[0, 2]], untimed[:2])
    assert float(still) > 0.01 and float(moving) == 0.0
    # timed rows keep their own speed term; the floor is for silence and noise only
    timed_still, _ = score(runs[1:2, 0], runs[1:2, 1:], true[1:2], torch.tensor([True]))
    assert float(timed_still) == pytest.approx(float(_score_for(dance)[0](runs[1:2, 0], runs[1:2, 1:], true[1:2])[0]))
    off, _ = _score_for(dance)[0](runs[:, 0], runs[:, 1:], true, untimed)
    assert float(off) == 0.0


def _two_recordings(frames: int = 200):
    """Two recordings told apart by their poses (the second 0.3 m to the side) and their features
    (0 and 1), normalised on both: -> (frames list, lo, hi)."""
    a, b = _dance(seconds_frames=frames), _dance(seconds_frames=frames, seed=1)
    b[:, 0::3] += 0.3
    both = np.concatenate([a, b])
    lo, hi = both.min(0) - 0.5, both.max(0) + 0.5
    return [np.concatenate([normalise.pose_to_unit(m, lo, hi), np.full((frames, 3), k, np.float32)], axis=1)
            for k, m in enumerate((a, b))], lo, hi


def test_pool_dancers_sent_to_another_song_start_from_their_own_dancer_and_hear_the_other():
    frames, lo, hi = _two_recordings()
    torch.manual_seed(0)
    model = MDRNN(PRESETS["small"])
    pool = FreeRunPool(frames, rows=6, max_minutes=1.0, hear_other=1.0)  # no sounds: only the other song
    pool._restart(model, torch.ones(6, dtype=torch.bool))
    x = pool._inputs(5)
    for row in range(6):
        heard = int(pool.rec[row])
        assert x[row, :, POSE_DIM:].eq(heard).all()  # the other recording's features, and its poses as the truth
        assert torch.equal(x[row, 0, :POSE_DIM], torch.as_tensor(frames[heard][int(pool.pos[row]), :POSE_DIM]))
        starts = [np.abs(f[:, :POSE_DIM] - pool.pose[row].numpy()).sum(1).min() for f in frames]
        assert starts[1 - heard] < 1e-6 < starts[heard]  # started at a true moment of the other dancer
    stay = FreeRunPool(frames, rows=6, max_minutes=1.0, hear_other=0.0)
    stay._restart(model, torch.ones(6, dtype=torch.bool))
    for row in range(6):
        assert np.abs(frames[int(stay.rec[row])][:, :POSE_DIM] - stay.pose[row].numpy()).sum(1).min() < 1e-6


def test_pool_dancers_switched_in_mid_dance_keep_their_state_and_hear_and_are_scored_on_the_other_song(monkeypatch):
    """--free-run-switch: the song changes under a dancer without a restart: its recurrent state,
    pose, skeleton and age are its own, it hears the other recording from a random frame, and the
    truth it is scored against is that recording's dancer; a dancer hearing a sound stays on it."""
    frames, lo, hi = _two_recordings()
    torch.manual_seed(2)
    model = MDRNN(PRESETS["small"])
    monkeypatch.setattr(FreeRunPool, "RESTART_P", 0.0)
    pool = FreeRunPool(frames, rows=6, max_minutes=1.0, sounds=[np.zeros((1, 3), np.float32)], switch=1.0)
    pool._restart(model, torch.ones(6, dtype=torch.bool))
    pool.sound[5] = 0  # this one hears silence
    before = (pool.rec.clone(), [(h.clone(), c.clone()) for h, c in pool.state], pool.pose.clone(),
              pool.bones.clone(), pool.age.clone())
    pool._switch_songs()
    assert torch.equal(pool.rec[:5], 1 - before[0][:5]) and pool.rec[5] == before[0][5]
    assert all(torch.equal(h, h0) and torch.equal(c, c0) for (h, c), (h0, c0) in zip(pool.state, before[1]))
    assert torch.equal(pool.pose, before[2]) and torch.equal(pool.bones, before[3]) and torch.equal(pool.age, before[4])
    x = pool._inputs(5)
    for row in range(5):
        heard = int(pool.rec[row])
        assert x[row, :, POSE_DIM:].eq(heard).all()
        assert torch.equal(x[row, :, :POSE_DIM], torch.as_tensor(frames[heard][int(pool.pos[row]) + np.arange(5), :POSE_DIM]))
    still = FreeRunPool(frames, rows=6, max_minutes=1.0)  # default: no switch
    still._restart(model, torch.ones(6, dtype=torch.bool))
    recs = still.rec.clone()
    still.terms(model, _score_for(_dance())[0], frames=30, lead=0)
    assert torch.equal(still.rec, recs)


def test_pool_dancers_hearing_silence_or_noise_hear_it_and_are_scored_on_their_body_only(monkeypatch):
    frames, lo, hi = _two_recordings()
    score = FreeRunScore(normalise.pose_span(lo, hi), lo, *(np.array([-9.0] * 5 + [-1.0]), np.array([9.0] * 6)))
    sounds = [np.full((1, 3), -7.0, np.float32), np.arange(90, dtype=np.float32)[:, None].repeat(3, 1)]
    torch.manual_seed(1)
    model = MDRNN(PRESETS["small"])
    pool = FreeRunPool(frames[:1], rows=8, max_minutes=1.0, sounds=sounds, hear_other=1.0)  # one song: sounds only
    monkeypatch.setattr(FreeRunPool, "RESTART_P", 0.0)
    timed = []
    real_score = score.__call__
    monkeypatch.setattr(FreeRunScore, "__call__", lambda self, a, d, t, m=None, h=None: timed.append(m) or real_score(a, d, t, m, h))
    speed, _ = pool.terms(model, score, frames=30, lead=0)
    assert float(speed) == 0.0 and not timed[0].any()  # silence and noise: no recorded dance, no speed
    assert set(pool.sound.tolist()) == {0, 1}
    x = pool._inputs(100)
    for row in range(8):
        k = int(pool.sound[row])
        want = sounds[k][(int(pool.pos[row]) + np.arange(100)) % len(sounds[k])]
        assert np.array_equal(x[row, :, POSE_DIM:].numpy(), want)  # the sound, looped, in place of the song
    pool.hear_other = 0.0
    pool.age[:] = pool.max_frames  # all restart, now on their own music
    pool.terms(model, score, frames=30, lead=0)
    assert timed[1].all() and pool.sound.eq(-1).all()


def test_the_pools_sounds_are_silence_and_a_white_noise_other_than_the_evaluations():
    from engine.features import VALID_FROM_J, extract
    from engine.music import make_stimulus
    from engine.normalise import apply_feature_norm, fit_feature_norm

    names = ("pulse_clarity", "flux_low", "flux_high")
    rng = np.random.default_rng(0)
    norm = fit_feature_norm(np.abs(rng.standard_normal((500, 3))) + [0.0, 1.0, 2.0], names)
    silence, noise = pool_sounds(norm, names, seconds=4.0)
    assert np.array_equal(silence, apply_feature_norm(np.zeros((1, 3)), norm).astype(np.float32))
    assert noise.shape == (4 * FPS, 3) and np.isfinite(noise).all()
    assert TRAIN_NOISE_SEED != 0
    evaluated = extract(make_stimulus("noise", 4.0 + VALID_FROM_J / FPS + 1.0), 44_100, names=names)
    evaluated = apply_feature_norm(evaluated[VALID_FROM_J:VALID_FROM_J + 4 * FPS], norm)
    assert not np.allclose(noise, evaluated)  # another draw of white noise
    assert (np.abs(noise - silence)[:, 1:].min(0) > 1.0).all()  # both fluxes of every row: a sound, not silence


@pytest.mark.slow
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


@pytest.mark.slow
def test_the_option_trains_and_rejects_bad_values(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    short = ("--epochs", "1", "--seq-len", "80", "--free-run", "5", "--free-run-frames", "30", "--free-run-lead", "10")
    assert train_run(data, tmp_path / "run", *short) == 0
    assert ("free-run loss: weight 5 (body 30), 30 frames scored after 10 unscored, carried on across updates for "
            "up to 10 min, 0.375 of the restarts then hearing another song, silence or noise") in capsys.readouterr().out
    ckpt = torch.load(tmp_path / "run" / "best.pt", weights_only=False)
    assert ckpt["args"]["free_run"] == 5.0
    for option, value, message in (
            ("--free-run", "-1", "--free-run must be a non-negative weight"),
            ("--free-run-frames", "20", "--free-run-frames must be at least 30"),
            ("--free-run-minutes", "-1", "--free-run-minutes must be a non-negative number"),
            ("--free-run-hear", "1.5", "--free-run-hear must be a fraction from 0 to 1"),
            ("--free-run-rhythm", "nan", "--free-run-rhythm must be a non-negative weight"),
            ("--free-run-still", "1", "--free-run-still must be a fraction from 0 up to 1"),
            ("--free-run-phase", "-1", "--free-run-phase must be a non-negative weight"),
            ("--free-run-switch", "2", "--free-run-switch must be a fraction from 0 to 1")):
        weight = () if option == "--free-run" else ("--free-run", "5")
        assert train_run(data, tmp_path / "bad", "--epochs", "1", *weight, option, value) == 2, option
        assert message in capsys.readouterr().err
    assert train_run(data, tmp_path / "bad", "--epochs", "1", "--seq-len", "80", "--free-run", "5", "--free-run-frames", "40",
                     "--free-run-lead", "10", "--free-run-minutes", "0") == 2  # from each window: it must fit
    assert "--free-run-frames must be 30 to 39" in capsys.readouterr().err
    assert train_run(data, tmp_path / "rhythm", *short, "--free-run-rhythm", "0.5") == 0
    assert "free-run loss: weight 5 (body 30, rhythm 0.5), 30 frames" in capsys.readouterr().out
    assert torch.load(tmp_path / "rhythm" / "best.pt", weights_only=False)["args"]["free_run_rhythm"] == 0.5
    assert train_run(data, tmp_path / "still", *short, "--free-run-still", "0.25") == 0
    assert "silence and noise kept at >= 0.25x the dancer's speed" in capsys.readouterr().out
    assert train_run(data, tmp_path / "bad", *short, "--free-run-phase", "1") == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]  # after the features' progress bar
    assert "--free-run-phase needs a model that hears the beat (beat_sin, beat_cos)" in last
    assert train_run(data, tmp_path / "phase", *short, "--features", "pulse_clarity,flux_low,flux_high,beat_sin,beat_cos",
                     "--free-run-phase", "1", "--free-run-switch", "0.5") == 0
    out = capsys.readouterr().out
    assert "free-run loss: weight 5 (body 30, phase 1), 30 frames" in out
    assert "switched to another song in mid-dance with probability 0.5 an update" in out


def test_the_rhythm_term_asks_for_the_dancers_pulse_and_phase_not_its_amplitude():
    """--free-run-rhythm: the per-second speeds cannot tell a dance a quarter cycle off the dancer's (its
    speed peaks where the dancer's dips) from the dancer's own; the rhythm term can, and it ignores a
    larger or smaller swing in the dancer's phase (the speed term scores that)."""
    frames = 151  # a free run's 150 scored frames and the start
    dance = _dance(frames, hz=1.5)
    off_beat = _dance(frames, hz=1.5, seed=np.pi / 2)  # a quarter cycle late: speed in anti-phase
    own_rate = _dance(frames, amplitude_m=0.2 * 1.5 / 2.2, hz=2.2)  # its own rate, the same mean speed
    bigger = _dance(frames, amplitude_m=0.3, hz=1.5)
    score, lo, hi = _score_for(np.concatenate([dance, off_beat, own_rate, bigger]))
    true = _units(dance, lo, hi)
    rhythm = {name: float(score.rhythm_term(score.metres(_units(m, lo, hi)), score.metres(true)))
              for name, m in (("own", dance), ("off", off_beat), ("rate", own_rate), ("bigger", bigger))}
    assert rhythm["own"] == pytest.approx(0.0, abs=1e-6) and rhythm["bigger"] == pytest.approx(0.0, abs=1e-4)
    assert rhythm["off"] > 1.5 and rhythm["rate"] > 0.7
    plain_off, _ = score(*(lambda u: (u[:, 0], u[:, 1:]))(_units(off_beat, lo, hi)), true)
    assert float(plain_off) < 0.02  # the speed term alone hardly sees the off-beat dance
    weighted = FreeRunScore(score.span.numpy(), score.pose_min.numpy(), score.lo.numpy(), score.hi.numpy(), rhythm=0.5)
    u = _units(off_beat, lo, hi).requires_grad_(True)
    with_rhythm, _ = weighted(u[:, 0], u[:, 1:], true)
    assert float(with_rhythm.detach()) == pytest.approx(float(plain_off) + 0.5 * rhythm["off"], rel=1e-5)
    with_rhythm.backward()
    assert float(u.grad.abs().sum()) > 0  # a gradient reaches the drawn poses


def _heard_beat(frames: int, hz: float) -> torch.Tensor:
    """(1, frames, 2) beat_sin, beat_cos of a steady beat at hz, as the model hears it (confidence 1)."""
    t = np.arange(frames) / FPS
    return torch.as_tensor(np.stack([np.sin(2 * np.pi * hz * t), np.cos(2 * np.pi * hz * t)], -1)[None],
                           dtype=torch.float32)


def test_the_phase_term_asks_for_the_dancers_phase_in_the_beat_not_its_jitter_or_amplitude():
    """--free-run-phase: the beat-synchronous speed profile. A dance a quarter cycle off the dancer's (its
    speed peaks where the dancer's dips, every beat) or at its own rate scores high; a bigger swing in
    the dancer's phase scores 0; the draws' frame-to-frame jitter costs the rhythm term far more than
    the phase term, which averages it out over the beats; no beat heard, no phase term."""
    frames = 151
    dance = _dance(frames, hz=1.0)  # the hands' speed pulses twice a cycle: on a 2 Hz beat
    off_beat = _dance(frames, hz=1.0, seed=np.pi / 2)
    own_rate = _dance(frames, hz=1.37)
    bigger = _dance(frames, amplitude_m=0.3, hz=1.0)
    jitter = dance + np.random.default_rng(0).normal(0.0, 0.01, dance.shape)
    score, lo, hi = _score_for(np.concatenate([dance, off_beat, own_rate, bigger, jitter]), phase=1.0, beat_columns=(0, 1))
    heard = _heard_beat(frames, 2.0)
    true = score.metres(_units(dance, lo, hi))
    phase = {name: float(score.phase_term(score.metres(_units(m, lo, hi)), true, heard))
             for name, m in (("own", dance), ("off", off_beat), ("rate", own_rate), ("bigger", bigger), ("jitter", jitter))}
    assert phase["own"] == pytest.approx(0.0, abs=1e-6) and phase["bigger"] == pytest.approx(0.0, abs=1e-4)
    assert phase["off"] > 1.5 and phase["rate"] > 0.7
    rhythm_jitter = float(score.rhythm_term(score.metres(_units(jitter, lo, hi)), true))
    assert phase["jitter"] < 0.1 < rhythm_jitter and phase["jitter"] < rhythm_jitter / 4
    off = score.metres(_units(off_beat, lo, hi))
    assert float(score.phase_term(off, true, heard * 0.0)) == 0.0  # no beat heard: no profile
    assert float(score.phase_term(off, true, _heard_beat(frames, 0.2))) == 0.0  # under PHASE_MIN_BEATS heard
    # in the speed term, with its weight, from the heard features; a gradient reaches the draws
    u = _units(off_beat, lo, hi).requires_grad_(True)
    plain, _ = _score_for(dance)[0](u[:, 0], u[:, 1:], _units(dance, lo, hi))
    with_phase, _ = score(u[:, 0], u[:, 1:], _units(dance, lo, hi), heard=heard)
    assert float(with_phase.detach()) == pytest.approx(float(plain.detach()) + phase["off"], rel=1e-4)
    with_phase.backward()
    assert float(u.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="hears beat_sin and beat_cos"):
        FreeRunScore(score.span.numpy(), score.pose_min.numpy(), score.lo.numpy(), score.hi.numpy(), phase=1.0)
