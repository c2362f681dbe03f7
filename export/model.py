"""The LSTM mixture density network (MDRNN) of Wallace et al. 2020 and its loss, in one file.

Three stacked LSTM layers (the paper: 1024, 512, 256 units) read one frame per step,
a normalised pose (66) followed by normalised audio features (F = 3), and a linear head gives the
parameters of a K-component diagonal Gaussian mixture (the paper: K = 3) over the next pose:

    frame (B, 69) -> LSTM 1024 -> LSTM 512 -> LSTM 256 -> Linear -> pi_logits (B, K),
                                                                   mu (B, K, 66), sigma (B, K, 66)

`forward` runs whole sequences (training); `step` runs one frame with an explicit state (the ONNX
export and the live engine). Both use the same `nn.LSTM` modules, so a T-step forward equals T
calls of `step` (tests/export/test_model.py checks this).

Sigma is `ELU(x) + 1 + sigma_min`, as in keras-mdn-layer (the paper's implementation), so the
trained distributions match the paper's form. For x < 0 this is exp(x) + sigma_min: log sigma is
linear in x, which keeps the NLL's gradient well conditioned as sigma shrinks, and the floor
`sigma_min` (normalised units, 1e-4 of the training range ≈ 0.1 mm) stops the density from
collapsing onto a single training point. For x > 0 it grows linearly rather than exponentially,
so a large activation cannot blow sigma up.

`residual=True` (the small and paper presets) makes the head predict each component's mean *relative to the
input pose*: mu = pose_t + head. The graph's outputs are unchanged (mu is still the absolute next
pose in normalised units), but the untrained network starts at the hold-last-pose predictor instead
of at an arbitrary pose. At 30 Hz the next pose is within ~0.03 normalised units of the current one,
so a plain head spends most of a CPU training budget learning the identity, and a short run never
reaches even constant-velocity extrapolation's likelihood (measured: val NLL -54 nats/frame after
6 epochs against constant velocity's -209). Preset `paper-original` keeps the paper's absolute head.

`velocity=True` (`dancer train --head velocity`) goes one step further: each component's mean is
relative to *constant-velocity extrapolation*, mu = pose_t + (pose_t - pose_{t-1}) + head, so the
head only learns how the next pose departs from it, and a zero head is that baseline (the untrained
network starts near it: the mean weights are scaled by 0.1). On real motion capture at 30 Hz
constant velocity is a hard baseline (measured on 40 s of real dance: the residual head reached a
held-out NLL of -160 nats/frame, constant velocity -229), and from a few recordings an LSTM does
not learn to subtract two frames. The previous pose is kept where the contract already keeps state:
the first layer's H_0 state units are H_0 - 66 LSTM units and a 66-unit delay line holding the
previous input pose (the last 66 entries of `h0`; those of `c0` stay 0). The graph's inputs and
outputs, their names and shapes, are unchanged; the zero state means "no previous pose", so the
first step from it predicts from the pose alone. Layer 1 reads the LSTM's output and the velocity.
The velocity is damped: each coordinate's carry-over `velocity_gain` is its least-squares value
in the training data (set_scales), at most VELOCITY_GAIN_MAX.

Free-running, a model that extrapolates the pose it drew last turns its own sampling noise into
velocity, a random walk (measured: 1.3-4x the dancers' body speed, FID_k 100-230x on real dance).
`velocity_dropout` (`--velocity-dropout`, 0.5 by default with this head) hides the previous pose
from that fraction of training windows (`blind` rows: velocity 0, as from the zero state), so the
same network also predicts from the pose alone; such a model free-runs blind (the engine empties
the delay line before every generate step) and is told the previous pose when it is fed true
motion (follow mode, the likelihood tables).

`dropout` (`dancer train --dropout P`, default 0) zeroes a fraction P of each LSTM layer's outputs in
training only, a regulariser for fine-tuning on a few recordings; the exported graph has none.

`standardise=True` (the small and paper presets) adds fixed, training-set scales inside the network: the LSTM
sees each input (min-max pose, normalised features) as a z-score, and the head's mean offset and
sigma are in units of each coordinate's frame-to-frame change. The min-max pose changes by only
~0.03 per frame, so with the default initialisation the first layer cannot resolve velocity and
training settles on hold-last-pose (measured: error / hold error 1.00 after 300 updates on 32
sequences; with the scales 0.84 after 200 and falling). The scales are buffers: they travel in the
checkpoint and become constants in the ONNX graph, whose inputs and outputs stay the contract's.
`set_scales` fills them from the training data before training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from engine.contract import FEATURE_NAMES, POSE_DIM

N_FEATURES = len(FEATURE_NAMES)  # the default input: pulse_clarity, flux_low, flux_high
# The largest per-frame velocity carry-over of the velocity head: below 1, so a free run's velocity
# decays by at least 2 % a frame (undamped, measured: the mean rollout's limbs grow 40x in 10 s).
VELOCITY_GAIN_MAX = 0.98


@dataclass
class MDRNNConfig:
    """Shape of the network. Defaults are the paper's model (about 8.5 M parameters)."""

    n_inputs: int = POSE_DIM + N_FEATURES
    n_outputs: int = POSE_DIM
    hidden: tuple[int, ...] = (1024, 512, 256)
    mixtures: int = 3
    sigma_min: float = 1e-4  # normalised pose units: floor on every component's std
    preset: str = "paper"
    residual: bool = False  # mu relative to the input pose (the first n_outputs inputs)
    standardise: bool = False  # fixed input z-scores and output scales (buffers, see set_scales)
    dropout: float = 0.0  # fraction of each LSTM layer's outputs zeroed in training; off in eval and ONNX
    velocity: bool = False  # mu relative to constant-velocity extrapolation (needs residual; see module doc)
    velocity_dropout: float = 0.0  # velocity head: fraction of training windows not told the previous pose

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)  # a checkpoint stores it as a list
        if self.velocity and not self.residual:
            raise ValueError("velocity=True needs residual=True (the offset is from the extrapolated pose)")
        if self.velocity and self.hidden[0] <= self.n_outputs:
            raise ValueError(f"velocity=True needs a first layer wider than {self.n_outputs} (its delay line)")

    @property
    def generates_blind(self) -> bool:
        """A velocity model trained also without the previous pose free-runs without it: generation
        is not told the pose it fed last, so its own sampling noise never becomes velocity."""
        return self.velocity and self.velocity_dropout > 0

    @property
    def lstm_sizes(self) -> tuple[int, ...]:
        """Units of each nn.LSTM: `hidden`, less the first layer's delay line with velocity=True."""
        if not self.velocity:
            return self.hidden
        return (self.hidden[0] - self.n_outputs, *self.hidden[1:])


PRESETS: dict[str, MDRNNConfig] = {
    # Wallace et al. 2020's size: 1024/512/256, K = 3 -> 8.53 M parameters with 69 inputs (the paper's
    # 8.5 M), with the same head as `small` (residual means, training-set scales: the recipe's head;
    # the paper's absolute head scored below hold-last-pose after 6 CPU epochs). `paper-original` is
    # the paper's model exactly, absolute head and all, for reproducing it.
    "paper": MDRNNConfig(hidden=(1024, 512, 256), mixtures=3, preset="paper", residual=True, standardise=True),
    "paper-original": MDRNNConfig(hidden=(1024, 512, 256), mixtures=3, preset="paper-original"),
    # The shipped default: the paper's shape at a quarter of the width, 0.61 M parameters, 2.4 MB
    # of fp32 weights. On 2 CPU cores it processes ~10^4 frames/s in training, so a useful number of
    # passes over the synthetic dataset fits in ~20 minutes, and one ONNX step costs well under a
    # millisecond, leaving the live engine's 33 ms frame almost free. Width 256 in the first layer is
    # enough for 54 synthetic recordings: the paper's 8.5 M parameters would overfit and take hours.
    "small": MDRNNConfig(hidden=(256, 128, 64), mixtures=3, preset="small", residual=True, standardise=True),
}

State = list[tuple[torch.Tensor, torch.Tensor]]


class MDRNN(nn.Module):
    """LSTM stack + mixture density head. See the module docstring for shapes."""

    def __init__(self, cfg: MDRNNConfig):
        super().__init__()
        self.cfg = cfg
        ins, outs = (cfg.n_inputs, *cfg.hidden[:-1]), cfg.lstm_sizes  # layer l+1 reads all of layer l's state
        # Separate layers because the sizes differ (nn.LSTM(num_layers=3) needs one size).
        self.lstms = nn.ModuleList(nn.LSTM(i, o, batch_first=True) for i, o in zip(ins, outs))
        k, d = cfg.mixtures, cfg.n_outputs
        self.head = nn.Linear(cfg.hidden[-1], k + 2 * k * d)
        if cfg.velocity:  # start near constant-velocity extrapolation, not at a random offset from it
            with torch.no_grad():
                self.head.weight[k:k + k * d].mul_(0.1)
                self.head.bias[k:k + k * d].zero_()
        # Between layers and before the head (no parameters: checkpoints without it load unchanged).
        self.drop = nn.Dropout(cfg.dropout) if cfg.dropout > 0 else None
        if cfg.standardise:
            self.register_buffer("in_mean", torch.zeros(cfg.n_inputs))
            self.register_buffer("in_std", torch.ones(cfg.n_inputs))
            self.register_buffer("out_scale", torch.ones(cfg.n_outputs))
        if cfg.velocity:  # each coordinate's velocity carry-over per frame (set_scales: the data's AR(1))
            self.register_buffer("velocity_gain", torch.full((cfg.n_outputs,), VELOCITY_GAIN_MAX))

    @torch.no_grad()
    def set_scales(self, inputs, targets) -> None:
        """inputs (N, T, n_inputs) or (T, n_inputs) model inputs, targets (..., n_outputs) next poses.

        in_mean/in_std: per-input mean and std; out_scale: std of the frame-to-frame change
        (target - input pose). Floors keep constant inputs (the root) finite. velocity_gain (with
        velocity=True): the least-squares carry-over of each coordinate's per-frame change into the
        next, sum(v_t v_{t+1}) / sum(v_t^2), in [0, VELOCITY_GAIN_MAX], with consecutive rows taken as
        consecutive frames (the few pairs that straddle two recordings barely move the sums).
        """
        x = torch.as_tensor(inputs, dtype=torch.float32).reshape(-1, self.cfg.n_inputs)
        y = torch.as_tensor(targets, dtype=torch.float32).reshape(-1, self.cfg.n_outputs)
        step = y - x[:, : self.cfg.n_outputs]
        if self.cfg.velocity:
            gain = (step[:-1] * step[1:]).sum(0) / (step[:-1] * step[:-1]).sum(0).clamp_min(1e-12)
            self.velocity_gain.copy_(gain.clamp(0.0, VELOCITY_GAIN_MAX))
        if not self.cfg.standardise:
            return
        self.in_mean.copy_(x.mean(0))
        self.in_std.copy_(x.std(0).clamp_min(1e-3))
        self.out_scale.copy_(step.std(0).clamp_min(1e-3))

    def zero_state(self, batch: int, device: torch.device | str | None = None) -> State:
        """[(h, c)] per layer, each (batch, H_l) zeros."""
        device = device if device is not None else self.head.weight.device
        return [(torch.zeros(batch, h, device=device), torch.zeros(batch, h, device=device)) for h in self.cfg.hidden]

    def _mixture(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Head activations (..., K + 2KD) -> pi_logits (..., K), mu (..., K, D), sigma (..., K, D)."""
        k, d = self.cfg.mixtures, self.cfg.n_outputs
        pi_logits = out[..., :k]
        mu = out[..., k:k + k * d].unflatten(-1, (k, d))
        spread = (F.elu(out[..., k + k * d:]) + 1.0).unflatten(-1, (k, d))
        if self.cfg.standardise:
            spread = spread * self.out_scale
            if self.cfg.residual:  # the offset from the input pose, in units of the per-frame change
                mu = mu * self.out_scale
        return pi_logits, mu, spread + self.cfg.sigma_min

    def forward(self, x: torch.Tensor, state: State | None = None, blind: torch.Tensor | None = None):
        """x (B, T, n_inputs) -> pi_logits (B, T, K), mu (B, T, K, D), sigma (B, T, K, D), state.
        blind (B,) bool, velocity head only: rows that are not told the previous pose (velocity 0,
        as from the zero state), for --velocity-dropout; None: every row is."""
        if state is None:
            state = self.zero_state(x.shape[0], x.device)
        new_state: State = []
        h = (x - self.in_mean) / self.in_std if self.cfg.standardise else x
        velocity = None
        for layer, (lstm, (h0, c0)) in enumerate(zip(self.lstms, state)):
            if layer == 0 and self.cfg.velocity:
                h, (hn, cn), velocity = self._first_layer_with_delay(lstm, h, x, h0, c0, blind)
            else:
                h, (hn, cn) = lstm(h, (h0.unsqueeze(0), c0.unsqueeze(0)))
                hn, cn = hn.squeeze(0), cn.squeeze(0)
            new_state.append((hn, cn))
            if self.drop is not None:
                h = self.drop(h)
        pi_logits, mu, sigma = self._mixture(self.head(h))
        if self.cfg.residual:
            mu = mu + x[..., : self.cfg.n_outputs].unsqueeze(-2)
        if velocity is not None:
            mu = mu + (self.velocity_gain * velocity).unsqueeze(-2)
        return pi_logits, mu, sigma, new_state

    def _first_layer_with_delay(self, lstm: nn.LSTM, h: torch.Tensor, x: torch.Tensor, h0: torch.Tensor,
                                c0: torch.Tensor, blind: torch.Tensor | None = None):
        """velocity=True's first layer: the LSTM's units, then a delay line of D units holding the
        previous input pose (the last D entries of h0; their c0 entries stay 0). h (B, T, n_inputs)
        standardised inputs, x (B, T, n_inputs) raw -> (layer output (B, T, H_0): the LSTM's output
        then the velocity in per-frame-change units, (h_n, c_n) each (B, H_0), velocity (B, T, D)
        normalised units). A zero delay line (the zero state) means no previous pose: velocity 0,
        so the first frame from the zero state predicts from the pose alone, as the residual head does."""
        n = lstm.hidden_size
        out, (hn, cn) = lstm(h, (h0[:, :n].unsqueeze(0), c0[:, :n].unsqueeze(0)))
        pose = x[..., : self.cfg.n_outputs]
        prev = torch.cat([h0[:, n:].unsqueeze(1), pose[:, :-1]], dim=1)
        known = (prev.abs().amax(dim=-1, keepdim=True) > 0).to(pose.dtype)
        if blind is not None:
            known = known * (~blind).to(pose.dtype)[:, None, None]
        velocity = known * (pose - prev)
        scaled = velocity / self.out_scale if self.cfg.standardise else velocity
        last = pose[:, -1]
        state = (torch.cat([hn.squeeze(0), last], dim=-1), torch.cat([cn.squeeze(0), torch.zeros_like(last)], dim=-1))
        return torch.cat([out, scaled], dim=-1), state, velocity

    def step(self, x: torch.Tensor, state: State, blind: torch.Tensor | None = None):
        """One frame: x (B, n_inputs) -> pi_logits (B, K), mu (B, K, D), sigma (B, K, D), state."""
        pi_logits, mu, sigma, new_state = self.forward(x.unsqueeze(1), state, blind)
        return pi_logits.squeeze(1), mu.squeeze(1), sigma.squeeze(1), new_state


def mdn_nll(pi_logits: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood per frame of `target` under the diagonal Gaussian mixture.

    pi_logits (..., K), mu (..., K, D), sigma (..., K, D), target (..., D) -> scalar.
    Per frame: -log sum_k softmax(pi)_k prod_d N(target_d; mu_kd, sigma_kd), the sum over D in log
    space, the sum over k by logsumexp, so it stays finite for tiny sigma (no density is formed).
    """
    z = (target.unsqueeze(-2) - mu) / sigma
    log_component = -0.5 * (z * z).sum(-1) - torch.log(sigma).sum(-1) - 0.5 * mu.shape[-1] * math.log(2 * math.pi)
    log_mix = torch.logsumexp(F.log_softmax(pi_logits, dim=-1) + log_component, dim=-1)
    return -log_mix.mean()


def mdn_nll_sum(pi_logits, mu, sigma, target) -> tuple[torch.Tensor, int]:
    """(sum of per-frame NLL, number of frames): for exact means across batches and ranks."""
    n_frames = target[..., 0].numel()
    return mdn_nll(pi_logits, mu, sigma, target) * n_frames, n_frames


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def mixture_sample(pi_logits: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """One draw of the mixture, as the engine's sampler makes it at temperature 1 (the one draw of
    the offline side): pi_logits (B, K), mu (B, K, D), sigma (B, K, D) -> (B, D). The component is
    chosen from the softmax of the logits (the choice carries no gradient); the pose is its mean plus
    its spread times a normal draw, so a gradient runs through both (reparameterised). generator:
    torch's global one when None."""
    with torch.no_grad():
        k = torch.multinomial(torch.softmax(pi_logits, dim=-1), 1, generator=generator)[:, 0]
    rows = torch.arange(mu.shape[0], device=mu.device)
    noise = torch.randn(mu.shape[0], mu.shape[-1], generator=generator, device=mu.device, dtype=mu.dtype)
    return mu[rows, k] + sigma[rows, k] * noise
