"""Heading (yaw) augmentation: a dancer may face any way on a stage.

The synthetic dancers turn slowly (an Ornstein-Uhlenbeck heading, std 20 degrees, 8 s), real ones
turn fully; a next-pose model trained on windows of a few seconds learns the heading as a random
walk and, free-running, wanders out of the headings the training set happened to cover (measured:
the first coordinates to leave the range are the head's and neck's x/y, a turned or leaning torso).
Rotating every training window about the vertical by a random angle makes every heading a training
heading: the model learns the dance, not where the dancer happened to face, and the pose range it
is normalised to (and the engine's divergence rule reads) covers every heading.

    yaw_range(motion (N, 22, 3)) -> (pose_min (66,), pose_max (66,))   x, y in [-r_j, r_j] per joint
    rotate_yaw(poses (..., 66) metres, theta (...,) radians) -> (..., 66)
"""

from __future__ import annotations

import numpy as np

from engine.contract import JOINT_SHAPE, POSE_DIM


def yaw_range(motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """motion (..., 22, 3) or (..., 66) metres -> (pose_min, pose_max) (66,) each: per joint, x and y
    within +-(its largest horizontal distance from the root axis), z as in the data. The range every
    rotation about Z of the data falls in."""
    m = np.asarray(motion, np.float64).reshape(-1, *JOINT_SHAPE)
    radius = np.sqrt(m[:, :, 0] ** 2 + m[:, :, 1] ** 2).max(axis=0)  # (22,)
    lo = np.stack([-radius, -radius, m[:, :, 2].min(axis=0)], axis=1)
    hi = np.stack([radius, radius, m[:, :, 2].max(axis=0)], axis=1)
    return lo.reshape(POSE_DIM), hi.reshape(POSE_DIM)


def rotate_yaw(poses, theta):
    """poses (..., 66) metres (numpy or torch), theta (...) radians, broadcast over the leading axes
    -> the poses rotated by theta about the vertical (Z) axis through the root."""
    xyz = poses.reshape(*poses.shape[:-1], *JOINT_SHAPE)
    if isinstance(poses, np.ndarray):
        c, s, out = np.cos(theta), np.sin(theta), xyz.copy()
    else:  # torch
        import torch
        theta = torch.as_tensor(theta, dtype=poses.dtype)
        c, s, out = torch.cos(theta), torch.sin(theta), xyz.clone()
    c, s = c[..., None], s[..., None]
    x, y = xyz[..., 0], xyz[..., 1]
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    return out.reshape(poses.shape)
