"""Auto-conditioning (`--auto-condition GT,GEN`) and the free-running check (`val_gen_hand_flux_r`).

The rollout is checked against a frame-by-frame reference built from `MDRNN.step`, and for what
makes it auto-conditioning: at a GEN frame the true input pose is never read, while the audio
features are. Training with it is checked through the real `dancer train` command on the tiny
dataset (tests/tiny_dataset.py), as tests/export/test_train.py does.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from export.train import closed_loop
from export.data.dataset import fit_norms, load_dataset
from export.model import MDRNN, MDRNNConfig, mdn_nll
from export.train.autocondition import autoconditioned_rollout, gen_frames_at, mode_mean, parse_auto_condition
from export.train.closed_loop import free_run, gen_hand_flux_r
from tiny_dataset import read_metrics as _metrics, train_run as _train, write_tiny_dataset

GT, GEN = 3, 2  # a cycle of 5 frames: frames 3, 4, 8, 9, 13, ... are GEN frames


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = write_tiny_dataset(tmp_path_factory.mktemp("tiny"), frames=60)
    load_dataset(root)  # warm the feature cache
    return root


def _net(seed: int = 0) -> MDRNN:
    torch.manual_seed(seed)
    return MDRNN(MDRNNConfig(hidden=(16, 8), mixtures=2, preset="test")).eval()


def _inputs(seed: int = 1, batch: int = 2, frames: int = 13):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, frames, 69, generator=g), 0.02 * torch.randn(batch, frames, 66, generator=g)


def _is_gen(t: int) -> bool:
    return t % (GT + GEN) >= GT


def _weights(out: Path) -> dict:
    return torch.load(out / "last.pt", map_location="cpu", weights_only=True)["model"]


# --- the rollout ---------------------------------------------------------------------------------

@torch.no_grad()
def test_rollout_equals_a_frame_by_frame_reference():
    """GT stretches as whole-sequence LSTM calls give what one step per frame gives."""
    model, (x, noise) = _net(), _inputs()
    pi, mu, sigma = autoconditioned_rollout(model, x, GT, GEN, noise)
    state, prev, ref = model.zero_state(x.shape[0]), None, []
    for t in range(x.shape[1]):
        frame = x[:, t].clone()
        if _is_gen(t):
            frame[:, :66] = mode_mean(prev[0], prev[1]) + noise[:, t]
        p, m, s, state = model.step(frame, state)
        prev = (p, m)
        ref.append((p, m, s))
    for got, want in zip((pi, mu, sigma), (torch.stack([r[i] for r in ref], 1) for i in range(3))):
        assert got.shape == want.shape
        # float32 rounding only: one (T, 69) input projection vs T (1, 69) ones, measured ~1e-7.
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


@torch.no_grad()
def test_gen_frames_read_the_models_prediction_not_the_true_pose():
    model, (x, noise) = _net(), _inputs()
    base = autoconditioned_rollout(model, x, GT, GEN, noise)
    for t in (3, 4, 9):  # GEN frames: any true pose there is never read
        assert _is_gen(t)
        x2 = x.clone()
        x2[:, t, :66] += 0.5
        for a, b in zip(base, autoconditioned_rollout(model, x2, GT, GEN, noise)):
            assert torch.equal(a, b)
    for t in (2, 5):  # GT frames: the true pose is the input, so what follows changes
        assert not _is_gen(t)
        x2 = x.clone()
        x2[:, t, :66] += 0.5
        changed = autoconditioned_rollout(model, x2, GT, GEN, noise)[1]
        assert torch.equal(changed[:, :t], base[1][:, :t])  # causal
        assert (changed[:, t] - base[1][:, t]).abs().max() > 1e-3
    x2 = x.clone()  # a GEN frame still hears the audio
    x2[:, 4, 66:] += 1.0
    assert (autoconditioned_rollout(model, x2, GT, GEN, noise)[1][:, 4] - base[1][:, 4]).abs().max() > 1e-3


def test_gen_frame_poses_get_no_gradient_from_the_loss_but_gt_poses_do():
    model, (x, noise) = _net(), _inputs()
    x = x.requires_grad_(True)
    target = torch.rand(x.shape[0], x.shape[1], 66)
    mdn_nll(*autoconditioned_rollout(model, x, GT, GEN, noise), target).backward()
    per_frame = x.grad[..., :66].abs().sum(dim=(0, 2))
    gen = torch.tensor([_is_gen(t) for t in range(x.shape[1])])
    assert torch.all(per_frame[gen] == 0)
    assert torch.all(per_frame[~gen] > 0)  # a GT pose feeds at least its own frame's output
    assert torch.all(x.grad[:, gen, 66:].abs().sum(dim=(0, 2)) > 0)  # features of GEN frames do


@torch.no_grad()
def test_gen_zero_is_the_plain_forward_bitwise():
    model, (x, noise) = _net(), _inputs()
    pi, mu, sigma, _ = model(x)
    for a, b in zip((pi, mu, sigma), autoconditioned_rollout(model, x, 5, 0, noise)):
        assert torch.equal(a, b)


def test_parse_and_warmup_schedule():
    assert parse_auto_condition(None) is None
    assert parse_auto_condition("5,5") == (5, 5) and parse_auto_condition("10,0") == (10, 0)
    for bad in ("5", "0,5", "5,-1", "a,b", "5,5,5", ""):
        with pytest.raises(Exception, match="GT,GEN"):
            parse_auto_condition(bad)
    ramp = [gen_frames_at(s, 10, 100.0) for s in range(0, 151)]
    assert ramp[0] == 0 and ramp[50] == 5 and ramp[100] == 10 and ramp[150] == 10
    assert all(b >= a for a, b in zip(ramp, ramp[1:]))  # monotone
    assert gen_frames_at(0, 10, 0.0) == 10  # no warm-up: full length from the start


# --- training with it ----------------------------------------------------------------------------

def test_gen_zero_trains_exactly_like_plain_training(tiny, tmp_path):
    assert _train(tiny, tmp_path / "plain", "--epochs", "1") == 0
    assert _train(tiny, tmp_path / "ac0", "--epochs", "1", "--auto-condition", "5,0") == 0
    # A warm-up far longer than the run keeps GEN at round(5 * 4 / 400) = 0 for all 4 updates.
    assert _train(tiny, tmp_path / "ramp", "--epochs", "1", "--auto-condition", "5,5",
                  "--auto-condition-warmup", "100") == 0
    plain = _weights(tmp_path / "plain")
    for run in ("ac0", "ramp"):
        for name, tensor in _weights(tmp_path / run).items():
            assert torch.equal(tensor, plain[name]), (run, name)


@pytest.mark.slow
def test_auto_conditioned_training_learns_is_deterministic_and_resumes(tiny, tmp_path):
    # recovery windows off: on the tiny set they slow the learning this checks (resume with them: test_train)
    ac = ["--auto-condition", "3,3", "--auto-condition-warmup", "1", "--recovery", "0"]
    straight, split, plain = tmp_path / "straight", tmp_path / "split", tmp_path / "plain"
    assert _train(tiny, straight, "--epochs", "3", *ac) == 0
    assert _train(tiny, split, "--epochs", "1", *ac) == 0
    assert _train(tiny, split, "--epochs", "3", "--resume", *ac) == 0
    a, b = _weights(straight), _weights(split)
    for name, tensor in a.items():  # bit for bit: same batches, noise and GEN schedule after resume
        assert torch.equal(tensor, b[name]), name
    rows = _metrics(straight)
    assert [r["val_nll"] for r in rows] == [r["val_nll"] for r in _metrics(split)]
    # It learns. The small model starts at hold-last-pose level (export/model.py, standardise), so
    # the gains are nats, not tens: epochs 2 and 3 have the full GEN length (the ramp ends after
    # epoch 1), and their train NLL falls (measured +4.0 -> -4.0); val NLL falls from epoch 1 to 3
    # (measured -14.9 -> -16.6).
    assert float(rows[2]["train_nll"]) < float(rows[1]["train_nll"]) - 4
    assert float(rows[2]["val_nll"]) < float(rows[0]["val_nll"]) - 1
    # ... and it is a different training from the plain one (GEN frames really change the updates).
    assert _train(tiny, plain, "--epochs", "3") == 0
    assert any(not torch.equal(t, _weights(plain)[n]) for n, t in a.items())
    # 60-frame recordings are too short for the 2 s + 10 s free run: the column is there, empty.
    assert all(r["val_gen_hand_flux_r"] == r["val_gen_hand_flux_r_shuffled_audio"] == "" for r in rows)


def test_bad_auto_condition_exits_2(tiny, tmp_path, capsys):
    assert _train(tiny, tmp_path / "run", "--auto-condition", "0,5") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--auto-condition" in err[0] and "GT,GEN" in err[0]
    assert _train(tiny, tmp_path / "run", "--auto-condition", "5,5", "--auto-condition-warmup", "-1") == 2


# --- the free-running check ----------------------------------------------------------------------

def test_free_run_dances_on_its_own_samples_and_hears_the_audio(tiny):
    ds = load_dataset(tiny)
    val, norms = ds.split("val"), fit_norms(ds.split("train"))
    model = _net()
    motion, feats, valid_from = free_run(model, val, norms, torch.device("cpu"), prime_frames=10, gen_frames=40)
    assert motion.shape == (2, 40, 22, 3) and feats.shape == (2, 40, 3) and valid_from >= 0
    again, _, _ = free_run(model, val, norms, torch.device("cpu"), prime_frames=10, gen_frames=40)
    assert np.array_equal(motion, again)  # its own seeded generator
    # The true motion after the prime is never read; the true features are.
    start = min(152, val[0].n_frames - 50)
    moved = [replace(r, motion=r.motion.copy()) for r in val]
    moved[0].motion[start + 10:] += 0.3
    assert np.array_equal(free_run(model, moved, norms, torch.device("cpu"), 10, 40)[0], motion)
    loud = [replace(r, features=r.features.copy()) for r in val]
    loud[0].features[start + 10:, 1:] *= 100.0
    assert not np.array_equal(free_run(model, loud, norms, torch.device("cpu"), 10, 40)[0][0], motion[0])
    r = gen_hand_flux_r(model, val, norms, torch.device("cpu"), prime_frames=10, gen_frames=40)
    r_shuf = gen_hand_flux_r(model, val, norms, torch.device("cpu"), prime_frames=10, gen_frames=40, shuffled=True)
    assert r is not None and -1.0 <= r <= 1.0 and -1.0 <= r_shuf <= 1.0 and r != r_shuf
    assert gen_hand_flux_r(model, val, norms, torch.device("cpu")) is None  # 60 frames < 2 s + 10 s


def test_training_writes_the_free_run_column_when_recordings_are_long_enough(tiny, tmp_path, monkeypatch):
    monkeypatch.setattr(closed_loop, "GEN_CHECK_PRIME_FRAMES", 10)
    monkeypatch.setattr(closed_loop, "GEN_CHECK_FRAMES", 40)
    assert _train(tiny, tmp_path / "run", "--epochs", "1") == 0
    row = _metrics(tmp_path / "run")[0]
    for key in ("val_gen_hand_flux_r", "val_gen_hand_flux_r_shuffled_audio"):
        assert math.isfinite(float(row[key])) and -1.0 <= float(row[key]) <= 1.0, key
    assert (tmp_path / "run" / "learning_curve.png").stat().st_size > 1000
