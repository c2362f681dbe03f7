"""Recovery demonstrations, `dancer train --recovery P`: in a fraction P of the training windows the
dancer is knocked off its pose at a random frame and shown coming back.

Why: a next-pose model trained on true histories never sees a pose a little off what the dancers
did, so nothing teaches it to come back from one. Free-running, its small errors carry it into such
poses and its prediction from there continues the departure (measured on the previous default,
with no rule: within 8-20 s the torso tips past anything in the training set, head and feet fold in
towards the pelvis, and it stays folded for the rest of a 10-minute run). The engine's body keeper
(engine.steer) answers that at run time; these windows teach the model itself, in the spirit of
DART (Laskey et al. 2017: perturb the demonstrator so the learner sees recoveries).

In a chosen window, from frame t0 on, every joint is moved by an offset that decays back to zero,

    pose'_t = pose_t + d0 * a^(t - t0),     a = exp(-1 / RECOVERY_TAU_FRAMES),  t >= t0,

inputs and targets alike, so the window is one continuous trajectory from frame t0 on: a body
that was off and returns. The target of frame t0 - 1 stays the true pose (the knock itself is
never something to predict). The offset is a shape change, the root keeps its place:

    d0 = beta * ((other - other_root) - (pose_t0 - pose_t0_root)),    beta ~ U(-1, 1),

`other` a pose from a random window and frame of the batch: a difference between two real bodies
points where bodies move (a knee bend, a lean, an arm out), and with beta < 0 it goes past what
either did, which is where a free run drifts. The bones' lengths can change; the engine's bone lock
puts a drawn pose back on the skeleton.

Measured (models/default.md, "Why the bare model falls"): trained from random weights with the
rest of the defaults for the same 40 minutes, `--recovery 0.5` reproduces every documented music
coupling at 0.69-0.85x the dataset's r where the same recipe without it gave 0.27-0.88x (hand
0.54-0.61x, head 0.27-0.39x), at the dancers' speed (hand 0.87-0.95x) and FID_k 1.8-3.0x the
recordings' (without: 1.5-1.9x); trained on for 40 minutes more, it was the default before the
free-run fine-tune (e27: every coupling 0.78-0.95x, FID_k 1.1-1.8x). Its bare model still fell, a median 8.5 s into a free run
against 7.8 s without the windows (96 runs each; fine-tuning with them: 10.5 s; `--recovery 1` with
beta up to 2 no better); the fall is less a drift of the shape than the motion's energy growing in
a calm passage.
A knock that is a decaying swing about the true path instead of a shift (a body moving more than
the dancer, calming down; half the knocked windows, 0.5-3 Hz, as fast as a shift's return) was
tried against that and removed: from random weights for the same 40 minutes the fall came sooner
(a median 6.5 s against 8.5 s over 96 runs) and FID_k rose to 3.5-4.5x (e28 in the card).
"""

from __future__ import annotations

import math

import torch

from engine.contract import FPS, POSE_DIM
from engine.skeleton import INDEX

RECOVERY_FRACTION = 0.5  # --recovery's default: half the windows
RECOVERY_TAU_FRAMES = 0.5 * FPS  # frames: the return's time constant (back to 5 % in 1.5 s)
RECOVERY_BETA_MAX = 1.0  # the knock's beta ~ U(-max, max); 2 measured no better (models/default.md)
RECOVERY_START_FRACTION = (0.1, 0.8)  # t0 is drawn in this part of the window: a warm state, room to return
_ROOT = INDEX["root"]


def add_recovery(x: torch.Tensor, y: torch.Tensor, fraction: float, span: torch.Tensor,
                 tau_frames: float = RECOVERY_TAU_FRAMES) -> tuple[torch.Tensor, torch.Tensor]:
    """x (B, T, 66 + F) inputs, y (B, T, 66) next poses (y[:, t] is the pose of frame t + 1), both
    normalised; span (66,) metres per unit -> (x, y) with a fraction of the rows turned into recovery
    demonstrations (new tensors; the features are untouched). Uses torch's global generator."""
    if fraction <= 0:
        return x, y
    b, t = x.shape[0], x.shape[1]
    rows = torch.nonzero(torch.rand(b, device=x.device) < fraction)[:, 0]
    if len(rows) == 0:
        return x, y
    lo, hi = (max(1, int(f * t)) for f in RECOVERY_START_FRACTION)
    t0 = torch.randint(lo, max(hi, lo + 1), (len(rows),), device=x.device)
    pose = x[rows, t0, :POSE_DIM]
    other = x[torch.randint(0, b, (len(rows),), device=x.device),
              torch.randint(0, t, (len(rows),), device=x.device), :POSE_DIM]
    delta_m = ((other - pose) * span).view(-1, POSE_DIM // 3, 3)  # metres
    shape_m = delta_m - delta_m[:, _ROOT:_ROOT + 1]  # the root stays where it is
    beta = (torch.rand(len(rows), 1, device=x.device) * 2.0 - 1.0) * RECOVERY_BETA_MAX
    d0 = beta * shape_m.reshape(-1, POSE_DIM) / span  # (R, 66) units
    frames = torch.arange(t, device=x.device)
    age = (frames[None] - t0[:, None]).float()  # (R, T): frames since the knock
    decay = torch.where(age >= 0, torch.exp(-age.clamp(min=0) / tau_frames), torch.zeros_like(age))
    offset = decay[..., None] * d0[:, None]  # (R, T, 66): the offset of frame t
    x, y = x.clone(), y.clone()
    x[rows, :, :POSE_DIM] += offset
    # the target of frame t is frame t + 1's pose; the one of t0 - 1 stays true (the knock is not predicted)
    next_offset = torch.cat([offset[:, 1:], offset[:, -1:] * math.exp(-1.0 / tau_frames)], dim=1)
    y[rows] += next_offset * (age >= 0)[..., None]
    return x, y
