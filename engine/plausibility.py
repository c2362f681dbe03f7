"""The body-plausibility rule: a pose whose *shape* leaves what the training data holds is bad output.

The coordinate-range rule (engine.reset_rule.good_poses) only sees single coordinates: a dancer folded
into a crouch, head 2 cm above the root, has every coordinate inside its training range and
passes it (measured on a model trained on real ballroom dance). This rule looks at the body as a
whole, with a few distances and one angle that any dance keeps within bounds:

    head_root_m     |head - root|            how far the head is from the pelvis (a fold shrinks it)
    l_hand_root_m   |l_hand - root|          the reach of each limb (a limb pulled into the body,
    r_hand_root_m   |r_hand - root|          or flung beyond what the skeleton did in training)
    l_foot_root_m   |l_ankle - root|
    r_foot_root_m   |r_ankle - root|
    torso_up        cos(angle(neck - root, +Z))   1 upright, 0 lying, < 0 upside down

Each measure's training range [lo, hi] is fitted on the training recordings (`fit_body_range`),
stored in the model's metadata under `body_range`, and widened by a margin before it is applied:
distances by BODY_MARGIN_FRACTION of their span but at least BODY_MARGIN_MIN_M, uprightness by
UPRIGHT_MARGIN. A model without `body_range` (exported before this rule) has the rule off (`OFF`):
its prime alone is one short recording, far narrower than the training set.

Used by the live engine (a pose that breaks it resets the dancer, like a coordinate out of range)
and by `dancer evaluate` (the "collapsed" fraction: generated frames that break it).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from engine.contract import JOINT_SHAPE, POSE_DIM
from engine.skeleton import INDEX

BODY_MEASURES = ("head_root_m", "l_hand_root_m", "r_hand_root_m", "l_foot_root_m", "r_foot_root_m", "torso_up")
DISTANCE_JOINTS = ("head", "l_hand", "r_hand", "l_ankle", "r_ankle")  # the distance measures' joints, in order
BODY_MARGIN_FRACTION = 0.25  # of a distance's training span, each side
BODY_MARGIN_MIN_M = 0.10  # metres: never tighter than this (a steady dancer's head-root span is ~2 cm)
UPRIGHT_MARGIN = 0.25  # in cos: a dancer who leaned to 60 degrees in training may lean to ~70
OFF = (np.full(len(BODY_MEASURES), -np.inf), np.full(len(BODY_MEASURES), np.inf))  # bounds of a model without body_range
_ROOT, _NECK = INDEX["root"], INDEX["neck"]
_DISTANCE_INDEX = np.array([INDEX[name] for name in DISTANCE_JOINTS], np.int64)


def body_measures(poses: np.ndarray) -> np.ndarray:
    """poses (..., 66) or (..., 22, 3) metres -> (..., 6) float64 in BODY_MEASURES order."""
    p = np.asarray(poses, np.float64)
    p = p.reshape(p.shape[:-1] + JOINT_SHAPE) if p.shape[-1] == POSE_DIM else p
    root = p[..., INDEX["root"], :]
    out = np.empty(p.shape[:-2] + (len(BODY_MEASURES),))
    for i, name in enumerate(DISTANCE_JOINTS):
        out[..., i] = np.linalg.norm(p[..., INDEX[name], :] - root, axis=-1)
    spine = p[..., INDEX["neck"], :] - root
    out[..., -1] = spine[..., 2] / np.maximum(np.linalg.norm(spine, axis=-1), 1e-9)
    return out


@njit(cache=True)
def _depth_kernel(p, lo, hi, joints, root, neck, depth):
    """body_measures and how far past [lo, hi] the worst of them is, in one pass per pose (on a
    live frame's (1, 66) array numpy's calls cost more than the arithmetic): p (B, 66) -> depth (B,)."""
    n_dist = joints.shape[0]
    for b in range(p.shape[0]):
        finite = True
        for k in range(p.shape[1]):
            if not np.isfinite(p[b, k]):
                finite = False
        if not finite:
            depth[b] = np.inf
            continue
        rx, ry, rz = p[b, 3 * root], p[b, 3 * root + 1], p[b, 3 * root + 2]
        worst = 0.0
        for i in range(n_dist + 1):
            if i < n_dist:
                j = joints[i]
                dx, dy, dz = p[b, 3 * j] - rx, p[b, 3 * j + 1] - ry, p[b, 3 * j + 2] - rz
                m = np.sqrt(dx * dx + dy * dy + dz * dz)
            else:  # torso uprightness: cos of the root-to-neck line against +Z
                dx, dy, dz = p[b, 3 * neck] - rx, p[b, 3 * neck + 1] - ry, p[b, 3 * neck + 2] - rz
                m = dz / max(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
            worst = max(worst, lo[i] - m, m - hi[i])
        depth[b] = worst


def depth_past(poses: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """poses (B, 66) metres, bounds (lo (6,), hi (6,)) -> (B,) float64: how far the body measure
    furthest outside its bounds is past them (metres; cosine units for uprightness), 0 for a pose
    inside every bound, inf for a pose that is not finite. The body rule and the body keeper
    (engine.steer) both read it."""
    p = np.ascontiguousarray(np.asarray(poses, np.float64).reshape(-1, POSE_DIM))
    lo, hi = bounds
    depth = np.empty(len(p))
    _depth_kernel(p, np.asarray(lo, np.float64), np.asarray(hi, np.float64), _DISTANCE_INDEX, _ROOT, _NECK, depth)
    return depth


def mean_shape(poses: np.ndarray) -> np.ndarray:
    """poses (T, 66) or (T, 22, 3) metres -> (22, 3): the mean root-relative joint positions."""
    p = np.asarray(poses, np.float64).reshape(-1, *JOINT_SHAPE)
    return (p - p[:, _ROOT:_ROOT + 1]).mean(axis=0)


def fit_body_range(poses: np.ndarray) -> dict:
    """poses (T, 66) or (T, 22, 3) metres, finite -> {"names", "lo", "hi", "mean_shape"}: the raw
    training range of each measure (JSON-able; the margin is applied by `limits`, so it stays one
    rule) and the training poses' mean root-relative shape (66 floats, where engine.steer pulls)."""
    m = body_measures(poses).reshape(-1, len(BODY_MEASURES))
    return {"names": list(BODY_MEASURES), "lo": m.min(axis=0).tolist(), "hi": m.max(axis=0).tolist(),
            "mean_shape": mean_shape(poses).reshape(POSE_DIM).tolist()}


def check_body_range(body_range) -> None:
    """ValueError naming the problem unless body_range is a fit_body_range dict."""
    if not isinstance(body_range, dict) or list(body_range.get("names", [])) != list(BODY_MEASURES):
        raise ValueError(f"body_range must name {', '.join(BODY_MEASURES)}")
    lo = np.asarray(body_range.get("lo"), np.float64)
    hi = np.asarray(body_range.get("hi"), np.float64)
    if lo.shape != (len(BODY_MEASURES),) or hi.shape != lo.shape or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"body_range lo and hi must be {len(BODY_MEASURES)} finite numbers each")
    if np.any(hi < lo):
        raise ValueError("body_range hi is below lo somewhere")
    if "mean_shape" in body_range:  # optional: models exported before it pull towards their prime's
        shape = np.asarray(body_range["mean_shape"], np.float64)
        if shape.shape != (POSE_DIM,) or not np.isfinite(shape).all():
            raise ValueError(f"body_range mean_shape must be {POSE_DIM} finite numbers")


def limits(body_range: dict) -> tuple[np.ndarray, np.ndarray]:
    """The rule's bounds, (6,) lo and (6,) hi, margins included."""
    lo = np.asarray(body_range["lo"], np.float64)
    hi = np.asarray(body_range["hi"], np.float64)
    margin = np.maximum(BODY_MARGIN_FRACTION * (hi - lo), BODY_MARGIN_MIN_M)
    margin[-1] = UPRIGHT_MARGIN
    return lo - margin, hi + margin


def plausible(poses: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """poses (B, 66) metres, bounds from `limits` -> (B,) bool: every measure within its bounds.
    Non-finite poses are not plausible."""
    return depth_past(poses, bounds) == 0.0


def warm_up() -> None:
    """Compile (or load from NUMBA_CACHE_DIR) the kernel before the first real frame."""
    depth_past(np.zeros((1, POSE_DIM)), OFF)
