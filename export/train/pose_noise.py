"""The noise `dancer train` adds to input poses (targets stay clean): i.i.d. pose noise (--pose-noise)
and drift noise (--pose-noise-walk), so the model leans less on exact history and learns to steer a
drifted pose back (docs/audio-matters.md).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from engine.contract import FPS, POSE_DIM

WALK_TAU_FRAMES = 1.0 * FPS  # frames: the drift noise's memory (1 s), a free run's error accumulates over ~that


def drift_noise(shape, step_scale: torch.Tensor, tau_frames: float = WALK_TAU_FRAMES, device=None) -> torch.Tensor:
    """Drift noise (B, T, D) for `--pose-noise-walk`: per window and coordinate, an
    Ornstein-Uhlenbeck walk d_t = a d_{t-1} + step_scale * N(0, 1), a = exp(-1 / tau_frames), started
    from its stationary spread. It is what sampling errors add up to when a model is fed its own
    poses: slow, correlated, growing over tens of frames, unlike i.i.d. noise, which an LSTM can
    average away. Added to the input poses with the targets left clean, it teaches the mean to steer
    a drifted pose back (the model cannot copy its input; it must know where the dance should be).
    step_scale (D,) normalised units per frame (`drift_step_scale`: --pose-noise-walk x the per-frame change)."""
    b, t = shape
    a = math.exp(-1.0 / tau_frames)
    steps = torch.randn(b, t, step_scale.shape[0], device=device) * step_scale
    out = torch.empty_like(steps)
    out[:, 0] = steps[:, 0] / math.sqrt(1.0 - a * a)  # stationary start
    for i in range(1, t):
        out[:, i] = a * out[:, i - 1] + steps[:, i]
    return out


def drift_step_scale(walk: float, train, norms, device: torch.device) -> torch.Tensor | None:
    """The drift noise's step (POSE_DIM,): `walk` x each coordinate's per-frame change over the
    training recordings, normalised units; None when walk is 0 (no drift noise)."""
    if walk <= 0:
        return None
    step_std = np.concatenate([np.diff(norms.frames(r.motion, r.features)[:, :POSE_DIM], axis=0)
                               for r in train]).std(0)
    return torch.as_tensor(walk * np.maximum(step_std, 1e-4), dtype=torch.float32, device=device)


def add_pose_noise(x: torch.Tensor, pose_noise: float, walk_scale: torch.Tensor | None,
                   device: torch.device) -> tuple[torch.Tensor, torch.Tensor | None]:
    """x (B, T, POSE_DIM + F) model inputs -> (x with noise on its poses, the noise (B, T, POSE_DIM) or
    None when there is none). i.i.d. N(0, pose_noise) first, then the drift walk, from torch's global
    generator in that order."""
    noise = None
    if pose_noise > 0:  # lean less on exact history, more on the audio (docs/audio-matters.md)
        noise = pose_noise * torch.randn_like(x[..., :POSE_DIM])
    if walk_scale is not None:  # the drift a free run accumulates, which the model must undo
        walk = drift_noise(x.shape[:-1], walk_scale, WALK_TAU_FRAMES, device)
        noise = walk if noise is None else noise + walk
    if noise is not None:
        x = torch.cat([x[..., :POSE_DIM] + noise, x[..., POSE_DIM:]], dim=-1)
    return x, noise
