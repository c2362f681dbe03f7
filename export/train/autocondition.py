"""Auto-conditioning (Zhou et al. 2018), `--auto-condition GT,GEN`: in every training sequence GT
frames whose input pose is the truth alternate with GEN frames whose input pose is the model's own
prediction from the previous frame, so the model learns to recover from its own errors and must use
the audio to know where the dance goes. `--auto-condition-warmup E` ramps GEN from 0 to its value
linearly over the first E epochs' worth of updates; `--auto-condition-loss mse` scores GEN frames by
the squared error of the mixture mean (`closed_loop_loss`), `nll-held` by the NLL with the spreads
held (`held_spread_loss`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from engine.errors import UsageError
from export.model import MDRNN, mdn_nll_sum, mixture_sample


def mode_mean(pi_logits: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """The mean of the most likely component: pi_logits (B, K), mu (B, K, D) -> (B, D)."""
    k = pi_logits.argmax(dim=-1)
    return mu[torch.arange(mu.shape[0], device=mu.device), k]


def autoconditioned_rollout(model: MDRNN, x: torch.Tensor, gt_frames: int, gen_frames: int,
                            noise: torch.Tensor | None = None, feed: str = "mean", blind: torch.Tensor | None = None):
    """Auto-conditioned forward: x (B, T, 69) -> pi_logits (B, T, K), mu (B, T, K, 66), sigma (B, T, K, 66).

    Frames cycle GT, GEN: frame t is a GEN frame when t mod (gt + gen) >= gt (frame 0 is always GT).
    A GT frame's input is x[:, t] as given (the true pose, plus its pose noise); a GEN frame's pose
    is the model's own prediction for it made at frame t - 1, plus `noise[:, t]` (B, T, 66), the
    same pose noise a GT frame gets; its features stay x[:, t, 66:], the audio the model hears.
    The outputs score the true next pose at every frame, GT and GEN alike, as in plain training.

    The prediction fed back is the mean of the most likely component, not a sample: it is the
    mixture's best single guess (what Zhou et al. feed, from a regression net), it draws no random
    numbers (so the RNG stream, and with GEN = 0 the whole run, is the plain run's bit for bit), and
    sampling noise enters anyway through the pose noise added to it. It is detached: the gradient
    reaches the recurrent state through the LSTM as usual, but the loss cannot push predictions
    towards poses that are merely easy to continue from (the scheduled-sampling choice, Bengio et
    al. 2015). GT stretches run as one nn.LSTM call each; only GEN frames step (small preset, batch
    32 x 300 frames, 5,5: 1.7x the plain update's time).
    With gen_frames == 0 this is exactly `model(x)`. blind (B,): MDRNN.forward's (--velocity-dropout).
    """
    if gen_frames == 0:
        pi, mu, sigma, _ = model(x, None, blind)
        return pi, mu, sigma
    pis, mus, sigmas = [], [], []
    state = None
    n_frames = x.shape[1]
    t = 0
    while t < n_frames:
        end = min(t + gt_frames, n_frames)
        pi, mu, sigma, state = model(x[:, t:end], state, blind)
        pis.append(pi), mus.append(mu), sigmas.append(sigma)
        last_pi, last_mu, last_sigma = pi[:, -1], mu[:, -1], sigma[:, -1]
        t = min(end + gen_frames, n_frames)
        for u in range(end, t):  # the GEN stretch
            if feed == "sample":  # what generation feeds back: a draw, sampling noise included
                pose = mixture_sample(last_pi, last_mu, last_sigma).detach()
            else:
                pose = mode_mean(last_pi, last_mu).detach()
            if noise is not None and feed != "sample":
                pose = pose + noise[:, u]
            last_pi, last_mu, last_sigma, state = model.step(torch.cat([pose, x[:, u, pose.shape[-1]:]], dim=-1), state,
                                                             blind)
            pis.append(last_pi.unsqueeze(1)), mus.append(last_mu.unsqueeze(1)), sigmas.append(last_sigma.unsqueeze(1))
    return torch.cat(pis, dim=1), torch.cat(mus, dim=1), torch.cat(sigmas, dim=1)


def gen_mask(n_frames: int, gt_frames: int, gen_frames: int, device=None) -> torch.Tensor:
    """(n_frames,) bool: which frames of `autoconditioned_rollout`'s cycle are GEN frames (fed the
    model's own pose)."""
    t = torch.arange(n_frames, device=device)
    return (t % (gt_frames + gen_frames)) >= gt_frames if gen_frames else torch.zeros(n_frames, dtype=torch.bool, device=device)


def closed_loop_loss(pi_logits, mu, sigma, target, gen: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, int]:
    """(summed loss, frames) for --auto-condition-loss mse: the mixture NLL on GT frames, and on GEN
    frames (`gen` (T,) bool) half the squared error of the mixture's mean in units of `scale` (66,),
    each coordinate's per-frame change (Zhou et al.'s regression loss). Why not the NLL there too:
    from its own drifted pose the true next pose is far, and the NLL answers by widening every sigma,
    which sampling then feeds back as noise (measured: in-range fraction of 30 s free runs 0.64 ->
    0.01 after one epoch of NLL-scored sampled feedback). The spreads are learned from true history
    only; the means also learn to steer back.
    pi_logits (B, T, K), mu (B, T, K, D), sigma (B, T, K, D), target (B, T, D)."""
    nll_sum, n_gt = mdn_nll_sum(pi_logits[:, ~gen], mu[:, ~gen], sigma[:, ~gen], target[:, ~gen])
    if not bool(gen.any()):
        return nll_sum, n_gt
    w = torch.softmax(pi_logits[:, gen], dim=-1).unsqueeze(-1)
    mean = (w * mu[:, gen]).sum(-2)
    mse_sum = 0.5 * (((mean - target[:, gen]) / scale) ** 2).sum()
    return nll_sum + mse_sum, n_gt + int(gen.sum()) * target.shape[0]


def held_spread_loss(pi_logits, mu, sigma, target, gen: torch.Tensor) -> tuple[torch.Tensor, int]:
    """(summed loss, frames) for --auto-condition-loss nll-held: the mixture NLL on every frame, but
    on GEN frames (`gen` (T,) bool) with sigma detached, so the NLL there moves the means and the
    weights, never the spreads. Why: scored by the full NLL, the model answers its own drift by
    widening every sigma (sampling then feeds the width back as noise); scored by the squared error
    of the mixture mean (`closed_loop_loss`), the means regress to one average and the motion slows
    (measured: hand speed 0.38x the recordings' after 15 minutes). With the spreads held the
    components stay apart and each mean learns to steer back. Shapes as closed_loop_loss."""
    held = torch.where(gen.view(1, -1, 1, 1), sigma.detach(), sigma)
    return mdn_nll_sum(pi_logits, mu, held, target)


class AutoconditionedRollout(nn.Module):
    """`autoconditioned_rollout` as one module call, so DistributedDataParallel sees one forward per
    update."""

    def __init__(self, model: MDRNN):
        super().__init__()
        self.model = model

    def forward(self, x, gt_frames: int, gen_frames: int, noise=None, feed: str = "mean", blind=None):
        return autoconditioned_rollout(self.model, x, gt_frames, gen_frames, noise, feed, blind)


def parse_auto_condition(text: str | None) -> tuple[int, int] | None:
    """'GT,GEN' -> (gt >= 1, gen >= 0); None -> None (off). UsageError for anything else."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        gt, gen = (int(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        gt = gen = None
    if gt is None or gt < 1 or gen < 0:
        raise UsageError(f"--auto-condition {text!r}: give GT,GEN frame counts, GT >= 1 and GEN >= 0 (e.g. 5,5)")
    return gt, gen


def gen_frames_at(step: int, gen_frames: int, warmup_steps: float) -> int:
    """GEN length for update `step` (0-based): linear from 0 to gen_frames over warmup_steps updates."""
    if warmup_steps <= 0:
        return gen_frames
    return int(math.floor(gen_frames * min(1.0, step / warmup_steps) + 0.5))
