"""export/model.py: the LSTM-MDN, its single step and its NLL."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from export.data.dataset import SequenceDataset, fit_norms, load_dataset
from export.model import MDRNN, PRESETS, MDRNNConfig, count_parameters, mdn_nll
from tiny_dataset import write_tiny_dataset

TINY = MDRNNConfig(hidden=(24, 16, 8), mixtures=3, preset="tiny")


def _numpy_nll(pi_logits, mu, sigma, target):
    """The mixture density written out directly: -mean log sum_k pi_k prod_d N(t_d; mu_kd, sigma_kd)."""
    pi = np.exp(pi_logits - pi_logits.max(-1, keepdims=True))
    pi /= pi.sum(-1, keepdims=True)
    dens = np.exp(-0.5 * ((target[..., None, :] - mu) / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma)
    return -np.mean(np.log((pi * dens.prod(-1)).sum(-1)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nll_equals_direct_mixture_density(seed):
    rng = np.random.default_rng(seed)
    b, t, k, d = 3, 4, 3, 66
    pi_logits = rng.normal(0, 2, (b, t, k))
    mu = rng.normal(0, 0.3, (b, t, k, d))
    sigma = rng.uniform(0.3, 1.2, (b, t, k, d))  # densities stay far from float64 under/overflow
    target = mu[:, :, 0] + rng.normal(0, 0.3, (b, t, d))
    expected = _numpy_nll(pi_logits, mu, sigma, target)
    got = mdn_nll(*(torch.tensor(a, dtype=torch.float32) for a in (pi_logits, mu, sigma, target)))
    np.testing.assert_allclose(float(got), expected, rtol=1e-5)


def test_nll_and_gradients_finite_for_tiny_sigma():
    torch.manual_seed(0)
    model = MDRNN(TINY)
    k, d = TINY.mixtures, TINY.n_outputs
    with torch.no_grad():
        model.head.bias[k + k * d:] = -50.0  # every sigma at its floor, sigma_min = 1e-4
    x = torch.rand(2, 5, TINY.n_inputs)
    target = torch.rand(2, 5, d)
    pi, mu, sigma, _ = model(x)
    assert torch.allclose(sigma, torch.tensor(1e-4 + np.exp(-50.0), dtype=torch.float32), rtol=1e-2)
    loss = mdn_nll(pi, mu, sigma, target)
    loss.backward()
    assert torch.isfinite(loss) and loss > 1e3  # far-off targets under tiny sigma: large, not inf
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_paper_preset_has_8_5_million_parameters():
    n = count_parameters(MDRNN(PRESETS["paper"]))
    assert abs(n - 8.5e6) <= 0.1e6, n
    small = count_parameters(MDRNN(PRESETS["small"]))
    assert small * 4 < 4e6  # the shipped default stays a few MB of fp32


def _forward_equals_steps(cfg: MDRNNConfig, frames: int, seed: int):
    """Runs cfg's untrained model over random frames both ways, asserts they agree; -> (x, outputs
    of the forward (pi, mu, sigma, state), the state after the steps)."""
    torch.manual_seed(seed)
    model = MDRNN(cfg).eval()
    x = torch.rand(2, frames, cfg.n_inputs)
    with torch.no_grad():
        pi, mu, sigma, state = model(x)
        s = model.zero_state(2)
        for t in range(frames):
            p_t, m_t, s_t, s = model.step(x[:, t], s)
            torch.testing.assert_close(p_t, pi[:, t], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(m_t, mu[:, t], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(s_t, sigma[:, t], rtol=1e-5, atol=1e-6)
    for (h1, c1), (h2, c2) in zip(s, state):
        torch.testing.assert_close(h1, h2, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(c1, c2, rtol=1e-5, atol=1e-6)
    return x, (pi, mu, sigma, state), s


def test_forward_over_T_equals_T_steps():
    _, (pi, mu, sigma, _), s = _forward_equals_steps(TINY, 12, seed=1)
    assert len(s) == 3 and [h.shape for h, _ in s] == [(2, 24), (2, 16), (2, 8)]
    assert pi.shape == (2, 12, 3) and mu.shape == (2, 12, 3, 66) and (sigma > 0).all()


def test_a_few_adam_steps_lower_the_loss(tmp_path):
    root = write_tiny_dataset(tmp_path / "d", splits=("train", "train", "val"), frames=60)
    train = load_dataset(root).split("train")
    seq = SequenceDataset(train, seq_len=30, stride=10, norms=fit_norms(train))
    x = torch.stack([seq[i][0] for i in range(len(seq))])
    y = torch.stack([seq[i][1] for i in range(len(seq))])
    torch.manual_seed(0)
    model = MDRNN(TINY)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(30):
        loss = mdn_nll(*model(x)[:3], y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    # An untrained MDN scores about +60 nats per frame on 66 coordinates in 0..1; 30 steps must
    # give up a good part of that (sigma alone shrinking from ~1 to ~0.3 is worth 66 * ln 3 ≈ 70).
    assert losses[-1] < losses[0] - 30, losses


def test_set_scales_starts_the_small_model_at_hold_last_pose_level():
    """With the training-set scales the untrained residual model's error is the hold error and its
    sigma the per-frame change, so its NLL starts near hold-last-pose's (export/model.py docstring)."""
    torch.manual_seed(0)
    t = torch.arange(400, dtype=torch.float32)[:, None]
    poses = 0.5 + 0.3 * torch.sin(2 * math.pi * t / 45 + torch.arange(66) * 0.1)  # (400, 66) in 0..1
    frames = torch.cat([poses, torch.zeros(400, 3)], 1)
    x, y = frames[:-1][None], poses[1:][None]
    model = MDRNN(PRESETS["small"])
    untuned = mdn_nll(*model(x)[:3], y).item()
    model.set_scales(x[0].numpy(), y[0].numpy())
    step = (y - x[..., :66]).std(1)[0]
    assert torch.allclose(model.out_scale, step, rtol=1e-5)
    pi, mu, sigma, _ = model(x)
    hold_nll = -torch.distributions.Normal(x[..., :66], step).log_prob(y).sum(-1).mean().item()
    scaled = mdn_nll(pi, mu, sigma, y).item()
    assert scaled < untuned - 100  # sigma ~ the per-frame change instead of ~1
    assert abs(scaled - hold_nll) < 0.2 * abs(hold_nll)


VELOCITY = MDRNNConfig(hidden=(80, 16, 8), mixtures=3, preset="tiny", residual=True, velocity=True)


def test_velocity_head_forward_equals_steps_and_keeps_the_previous_pose_in_h0():
    """--head velocity: the previous input pose lives in the last 66 units of h0 (the contract's
    state, no new graph input), so a T-step forward equals T steps with the state fed back."""
    x, _, s = _forward_equals_steps(VELOCITY, 10, seed=2)
    assert [h.shape for h, _ in s] == [(2, 80), (2, 16), (2, 8)]
    torch.testing.assert_close(s[0][0][:, -66:], x[:, -1, :66])  # the delay line: the last input pose
    assert torch.count_nonzero(s[0][1][:, -66:]) == 0
    with pytest.raises(ValueError):
        MDRNNConfig(hidden=(80, 16, 8), velocity=True)  # needs the residual head
    with pytest.raises(ValueError):
        MDRNNConfig(hidden=(60, 16, 8), residual=True, velocity=True)  # no room for the delay line


def test_untrained_velocity_head_predicts_constant_velocity_and_the_zero_state_holds():
    """The untrained velocity model's mean is near pose_t + (pose_t - pose_{t-1}) where the residual
    model's is near pose_t; from the zero state (no previous pose) the first mean is near the pose."""
    torch.manual_seed(0)
    t = torch.arange(200, dtype=torch.float32)[:, None]
    poses = 0.5 + 0.3 * torch.sin(2 * math.pi * t / 45 + torch.arange(66) * 0.1)  # (200, 66) in 0..1
    frames = torch.cat([poses, torch.zeros(200, 3)], 1)[None]
    errors = {}
    for velocity in (False, True):
        model = MDRNN(MDRNNConfig(hidden=(256, 128, 64), residual=True, standardise=True, velocity=velocity))
        model.set_scales(frames[0, :-1].numpy(), poses[1:].numpy())
        with torch.no_grad():
            pi, mu, _, _ = model(frames[:, :-1])
        mean = (torch.softmax(pi, -1).unsqueeze(-1) * mu).sum(-2)[0]  # (199, 66)
        errors[velocity] = (mean[1:] - poses[2:]).abs().mean().item(), (mean[0] - poses[0]).abs().mean().item()
    cv_error = (2 * poses[1:-1] - poses[:-2] - poses[2:]).abs().mean().item()
    hold_error = (poses[1:-1] - poses[2:]).abs().mean().item()
    assert errors[True][0] < 0.5 * hold_error and errors[True][0] < cv_error + 0.2 * hold_error
    assert errors[False][0] > 0.5 * hold_error
    assert errors[True][1] < 0.5 * hold_error  # first frame from the zero state: about the pose itself


def test_a_blind_row_predicts_as_a_free_run_that_forgets_the_previous_pose_each_step():
    """--velocity-dropout trains rows with blind=True; the engine free-runs such a model by zeroing
    its delay line before every step (DancerModel.forget_previous_pose). The two must be the same
    function, and a blind row must differ from a seeing one (the velocity is really withheld)."""
    torch.manual_seed(3)
    model = MDRNN(VELOCITY).eval()
    x = torch.rand(2, 8, VELOCITY.n_inputs)
    blind = torch.tensor([True, False])
    with torch.no_grad():
        _, mu, _, _ = model(x, blind=blind)
        s = model.zero_state(2)
        for t in range(8):
            h0, c0 = s[0]
            h0 = h0.clone()
            h0[0, -66:] = 0.0  # row 0 forgets; row 1 keeps its previous pose
            s = [(h0, c0), *s[1:]]
            _, m_t, _, s = model.step(x[:, t], s)
            torch.testing.assert_close(m_t, mu[:, t], rtol=1e-5, atol=1e-6)
        _, seeing, _, _ = model(x)
    torch.testing.assert_close(seeing[1], mu[1])
    assert (seeing[0, 1:] - mu[0, 1:]).abs().max() > 1e-3
