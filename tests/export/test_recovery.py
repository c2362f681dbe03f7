"""Recovery demonstrations (`dancer train --recovery P`, export/train/recovery.py): a chosen window becomes
one continuous trajectory from its knock on, a body off its pose that returns, with the root in
place; the rest of the batch and a run without the option are untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from engine.contract import POSE_DIM  # noqa: E402
from engine.skeleton import INDEX  # noqa: E402
from export.train.recovery import RECOVERY_TAU_FRAMES, add_recovery  # noqa: E402
from tiny_dataset import train_run, write_tiny_dataset  # noqa: E402

B, T, F = 64, 120, 3
ROOT_COLS = slice(3 * INDEX["root"], 3 * INDEX["root"] + 3)


def _batch(seed: int = 0):
    """x (B, T, 66 + F) and y (B, T, 66) from one smooth random walk per row: y[:, t] == x[:, t + 1]."""
    g = torch.Generator().manual_seed(seed)
    walk = torch.cumsum(0.01 * torch.randn(B, T + 1, POSE_DIM, generator=g), dim=1) + 0.5
    feats = torch.rand(B, T, F, generator=g)
    return torch.cat([walk[:, :-1], feats], dim=-1), walk[:, 1:].clone()


def _knocked(x, x2):
    """Rows add_recovery changed, and each one's knock frame t0."""
    changed = (x2 != x).any(-1)  # (B, T)
    rows = torch.nonzero(changed.any(-1))[:, 0]
    return rows, changed[rows].float().argmax(-1)


def test_a_knocked_window_is_one_trajectory_returning_with_the_root_in_place():
    x, y = _batch()
    span = torch.linspace(0.5, 2.0, POSE_DIM)
    torch.manual_seed(1)
    x2, y2 = add_recovery(x, y, 0.5, span)
    rows, t0 = _knocked(x, x2)
    assert 16 < len(rows) < 48  # about half the batch
    assert torch.equal(x2[..., POSE_DIM:], x[..., POSE_DIM:])  # the features are never touched
    untouched = torch.ones(B, dtype=torch.bool)
    untouched[rows] = False
    assert torch.equal(x2[untouched], x[untouched]) and torch.equal(y2[untouched], y[untouched])
    a = math.exp(-1.0 / RECOVERY_TAU_FRAMES)
    for r, t in zip(rows.tolist(), t0.tolist()):
        assert 0.1 * T <= t < 0.8 * T
        # before the knock: the truth; the target of t0 - 1 is the true next pose (the knock is not predicted)
        torch.testing.assert_close(x2[r, :t], x[r, :t])
        torch.testing.assert_close(y2[r, :t], y[r, :t])
        # from the knock on, every target is the next input: one continuous trajectory
        torch.testing.assert_close(y2[r, t:-1], x2[r, t + 1:, :POSE_DIM])
        d = x2[r, :, :POSE_DIM] - x[r, :, :POSE_DIM]
        assert float(d[t].abs().max()) > 0
        torch.testing.assert_close(d[t + 1:], d[t:-1] * a, atol=1e-6, rtol=1e-4)  # returning by a per frame
        assert float(d[t:, ROOT_COLS].abs().max()) == 0.0  # the root stays where it is


def test_the_knock_is_a_shape_change_between_two_bodies_of_the_batch():
    """In metres, the offset is beta x (another body's root-relative shape - this one's), |beta| <= 1."""
    x, y = _batch(2)
    span = torch.full((POSE_DIM,), 0.8)
    torch.manual_seed(3)
    x2, _ = add_recovery(x, y, 1.0, span)
    rows, t0 = _knocked(x, x2)
    assert len(rows) == B
    poses_m = (x[..., :POSE_DIM] * span).view(B, T, -1, 3)
    shapes = (poses_m - poses_m[:, :, INDEX["root"]:INDEX["root"] + 1]).reshape(B * T, POSE_DIM)
    for r, t in zip(rows.tolist()[:8], t0.tolist()[:8]):
        own = shapes[r * T + t]
        d0 = ((x2[r, t, :POSE_DIM] - x[r, t, :POSE_DIM]) * span).double()
        # d0 = beta (other - own) for some frame of the batch: the best beta fits it exactly
        diffs = (shapes - own).double()
        beta = (diffs @ d0) / (diffs * diffs).sum(-1).clamp(min=1e-12)
        resid = ((d0[None] - beta[:, None] * diffs) ** 2).sum(-1)
        best = int(resid.argmin())
        assert float(resid[best]) < 1e-8 * float((d0 ** 2).sum()) + 1e-12
        assert abs(float(beta[best])) <= 1.0 + 1e-5


def test_fraction_zero_changes_nothing_and_draws_nothing():
    x, y = _batch()
    torch.manual_seed(5)
    x2, y2 = add_recovery(x, y, 0.0, torch.ones(POSE_DIM))
    after = torch.rand(1)
    torch.manual_seed(5)
    assert x2 is x and y2 is y and torch.equal(after, torch.rand(1))


def test_recovery_option_trains_and_rejects_bad_fractions(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "run", "--epochs", "1", "--recovery", "1") == 0
    ckpt = torch.load(tmp_path / "run" / "best.pt", weights_only=False)
    assert ckpt["args"]["recovery"] == 1.0
    for bad in ("1.5", "-0.1", "nan"):
        assert train_run(data, tmp_path / "bad", "--epochs", "1", "--recovery", bad) == 2
        assert "--recovery must be a fraction from 0 to 1" in capsys.readouterr().err


def test_the_default_is_half_the_windows_for_the_residual_head_and_none_for_the_velocity_head(tmp_path, capsys):
    """The residual head's recipe was measured with it; the velocity head's real-dance recipe without."""
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "res", "--epochs", "1") == 0
    assert "recovery demonstrations in 0.5 of the windows (this head's default)" in capsys.readouterr().out
    assert train_run(data, tmp_path / "vel", "--epochs", "1", "--head", "velocity") == 0
    assert "recovery demonstrations in 0 of the windows (this head's default)" in capsys.readouterr().out
