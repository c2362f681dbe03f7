"""The closed-loop training options of `dancer train`: drift noise (export/train/pose_noise.py), the GEN-frame
loss (export/train/autocondition.py), the closed-loop check (export/train/closed_loop.py), and the body range a
checkpoint carries."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from export.train import autocondition
from export.train import closed_loop
from export.train import pose_noise  # noqa: E402
from export.model import mdn_nll_sum  # noqa: E402


def test_drift_noise_is_an_ou_walk_with_the_asked_step_and_memory():
    torch.manual_seed(0)
    step = torch.tensor([0.01, 0.1])
    d = pose_noise.drift_noise((4000, 200), step, tau_frames=30.0)
    a = math.exp(-1 / 30)
    stationary = step / math.sqrt(1 - a * a)
    # stationary from the first frame on, at the OU spread
    np.testing.assert_allclose(d[:, 0].std(0).numpy(), stationary.numpy(), rtol=0.05)
    np.testing.assert_allclose(d[:, -1].std(0).numpy(), stationary.numpy(), rtol=0.05)
    # memory: correlation a**30 = 1/e at a lag of tau frames, and the step is the increment's spread
    x, y = d[:, 50, 1].numpy(), d[:, 80, 1].numpy()
    assert np.corrcoef(x, y)[0, 1] == pytest.approx(math.exp(-1), abs=0.05)
    inc = (d[:, 1:] - a * d[:, :-1]).reshape(-1, 2).std(0)
    np.testing.assert_allclose(inc.numpy(), step.numpy(), rtol=0.02)


def test_gen_mask_marks_the_gen_stretches_of_the_cycle():
    m = autocondition.gen_mask(12, 2, 3)
    assert m.tolist() == [False, False, True, True, True] * 2 + [False, False]
    assert not autocondition.gen_mask(7, 5, 0).any()


def test_closed_loop_loss_is_nll_on_gt_frames_and_scaled_squared_error_on_gen_frames():
    torch.manual_seed(1)
    B, T, K, D = 3, 10, 2, 4
    pi = torch.randn(B, T, K)
    mu = torch.randn(B, T, K, D)
    sigma = torch.rand(B, T, K, D) + 0.1
    y = torch.randn(B, T, D)
    gen = autocondition.gen_mask(T, 2, 3)
    scale = torch.tensor([0.5, 1.0, 2.0, 4.0])
    loss, n = autocondition.closed_loop_loss(pi, mu, sigma, y, gen, scale)
    assert n == B * T
    nll, _ = mdn_nll_sum(pi[:, ~gen], mu[:, ~gen], sigma[:, ~gen], y[:, ~gen])
    mean = (torch.softmax(pi, -1).unsqueeze(-1) * mu).sum(-2)
    mse = 0.5 * (((mean - y) / scale) ** 2)[:, gen].sum()
    assert float(loss) == pytest.approx(float(nll + mse), rel=1e-5)
    # the spreads get no gradient from GEN frames: they are learned from true history only
    sigma.requires_grad_(True)
    loss, _ = autocondition.closed_loop_loss(pi, mu, sigma, y, gen, scale)
    loss.backward()
    assert float(sigma.grad[:, gen].abs().max()) == 0.0 and float(sigma.grad[:, ~gen].abs().max()) > 0.0


def test_held_spread_loss_is_the_nll_whose_gen_frames_move_means_and_weights_not_spreads():
    torch.manual_seed(2)
    B, T, K, D = 2, 10, 3, 4
    pi = torch.randn(B, T, K, requires_grad=True)
    mu = torch.randn(B, T, K, D, requires_grad=True)
    sigma = (torch.rand(B, T, K, D) + 0.1).requires_grad_(True)
    y = torch.randn(B, T, D)
    gen = autocondition.gen_mask(T, 2, 3)
    loss, n = autocondition.held_spread_loss(pi, mu, sigma, y, gen)
    full, n_full = mdn_nll_sum(pi, mu, sigma, y)
    assert n == n_full == B * T and float(loss) == pytest.approx(float(full), rel=1e-6)  # same value
    loss.backward()
    assert float(sigma.grad[:, gen].abs().max()) == 0.0 and float(sigma.grad[:, ~gen].abs().max()) > 0.0
    assert float(mu.grad[:, gen].abs().max()) > 0.0 and float(pi.grad[:, gen].abs().max()) > 0.0


@pytest.mark.slow
def test_training_with_the_recipe_options_writes_the_closed_loop_columns_and_a_body_range(tmp_path):
    from tiny_dataset import read_metrics, train_run, write_tiny_dataset

    # long enough for the closed-loop check (2 s prime + 30 s free run)
    data = write_tiny_dataset(tmp_path / "data", frames=1000)
    out = tmp_path / "run"
    code = train_run(data, out, "--stride", "50", "--pose-noise-walk", "0.3", "--auto-condition", "4,4",
                     "--auto-condition-loss", "mse", "--epochs", "2")
    assert code == 0
    rows = read_metrics(out)
    assert len(rows) == 2
    for row in rows:
        assert 0.0 <= float(row["val_gen_in_range"]) <= 1.0 and float(row["val_gen_speed_ratio"]) >= 0.0
    ckpt = torch.load(out / "best.pt", map_location="cpu", weights_only=True)
    from engine.plausibility import BODY_MEASURES, check_body_range
    check_body_range(ckpt["body_range"])
    assert ckpt["body_range"]["names"] == list(BODY_MEASURES)
    assert len(ckpt["body_range"]["mean_shape"]) == 66  # where the engine's body keeper pulls
    # the held-spread GEN loss trains too (a fine-tune of that run, one epoch)
    assert train_run(data, tmp_path / "held", "--stride", "50", "--auto-condition", "4,4", "--auto-condition-loss",
                     "nll-held", "--epochs", "1", "--init", str(out / "best.pt")) == 0


def test_select_score_prefers_a_dancer_that_stays_in_range_at_the_data_speed():
    frozen = closed_loop.select_score("free-run", -300.0, 1.0, 0.1)  # in range by barely moving
    jitter = closed_loop.select_score("free-run", -300.0, 0.97, 6.0)  # in range, six times too fast
    dancing = closed_loop.select_score("free-run", -280.0, 0.6, 1.0)
    assert dancing > frozen and dancing > jitter
    # the NLL alone decides with --select nll, and when the check could not run
    assert closed_loop.select_score("nll", -300.0, 0.1, 1.0) > closed_loop.select_score("nll", -280.0, 0.9, 1.0)
    assert closed_loop.select_score("free-run", -300.0, None, None) > closed_loop.select_score("free-run", -280.0, None, None)
    assert dancing > closed_loop.select_score("free-run", -300.0, None, None)
