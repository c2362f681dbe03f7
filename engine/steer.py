"""The body keeper: a sampled pose whose body shape has left the training set's range is pulled
back towards the model's average shape before it goes out and is fed back.

A free-running next-pose model has no restoring force: trained on true histories only, it never
saw its own drift, so once a knee bends or a hand comes in a little further than any training
pose, the next poses continue from there (measured on the shipped model: the bare model's ankles
come 0.6 m closer to the pelvis within 10-20 s, a fold the body-plausibility rule then catches and
answers with a reset to the prime, 6-10 times a minute, each one a jump that also loses the beat).
The keeper acts earlier and softer, on the body measures of engine.plausibility (head, hands and
ankles to the root, torso uprightness): where a measure is past the training set's own range
(`body_range`, no margin) by `depth`, the pose's root-relative joint positions are blended towards
the training set's mean shape (`body_range["mean_shape"]`) by

    beta = min(STEER_GAIN * depth, 1)        depth in metres (cosine units for uprightness)

and put back on the skeleton. Poses inside the training range are untouched; the root (where the
dancer is) is kept. Because the model's means are relative to the pose it is fed, it continues
from the kept pose: the dance goes on instead of restarting.

Used by the live engine (every sampled pose, both modes) and by `dancer evaluate` (which reports
the fraction of frames it touched, "steered"); `--no-steer` turns it off to see the model alone.
"""

from __future__ import annotations

import numpy as np

from engine.contract import JOINT_SHAPE, POSE_DIM
from engine.plausibility import check_body_range, depth_past, mean_shape
from engine.skeleton import INDEX, project_to_bones

# Blend fraction per metre past the training range: the whole way back at 1 cm. Chosen by
# measurement on the shipped model (dancer evaluate, 2 test songs x 5 seeds, pulled towards its
# prime's mean shape): gain 10, 30, 100, 1000 gave FID_k 2.9x, 2.3x, 1.8x, 2.6x the recordings'.
# A keeper that starts later (half-way into the rule's margin, or 1-3 cm past the range) touches
# fewer frames but lets the dance into shapes the data never held (FID_k 4-87x); pulling only the
# limb whose measure broke leaves the coordinate-range resets (0.7-1.7 a minute). Towards the
# training set's mean shape instead of the prime's (one calm 10 s recording) the speeds come to the
# recordings' (hand 1.0x instead of 0.65x) at FID_k 2.7-3.4x; models/default.md has the table.
STEER_GAIN = 100.0
_ROOT = INDEX["root"]


class BodySteer:
    """body_range: the model's (engine.plausibility.fit_body_range dict). target_shape: (22, 3)
    metres, root-relative: where a pose is pulled (kept as `mean_shape`). bone_lengths: (21,) metres to re-lock the
    blended poses onto (None: not re-locked). gain: STEER_GAIN."""

    def __init__(self, body_range: dict, target_shape: np.ndarray, bone_lengths: np.ndarray | None = None,
                 gain: float = STEER_GAIN):
        check_body_range(body_range)
        self.lo = np.asarray(body_range["lo"], np.float64)
        self.hi = np.asarray(body_range["hi"], np.float64)
        self.mean_shape = np.asarray(target_shape, np.float64).reshape(JOINT_SHAPE)
        self.bone_lengths = bone_lengths
        self.gain = float(gain)

    def blend(self, poses_m: np.ndarray) -> np.ndarray:
        """poses_m (B, 66) metres -> beta (B,) in [0, 1]: how far each pose is pulled (0: inside the
        training range, or not finite, left to the bad-output rule)."""
        depth = depth_past(poses_m, (self.lo, self.hi))
        return np.where(np.isfinite(depth), np.minimum(self.gain * depth, 1.0), 0.0)

    def apply(self, poses_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """poses_m (B, 66) metres -> (poses (B, 66) float64 metres, steered (B,) bool). Rows with
        beta 0 come back unchanged (bit for bit)."""
        out = np.array(np.reshape(poses_m, (-1, POSE_DIM)), np.float64)
        beta = self.blend(out)
        steered = beta > 0
        if steered.any():
            p = out[steered].reshape(-1, *JOINT_SHAPE)
            root = p[:, _ROOT:_ROOT + 1]
            b = beta[steered, None, None]
            p = root + (1.0 - b) * (p - root) + b * self.mean_shape
            if self.bone_lengths is not None:  # the bone lock (engine.reset_rule.lock_bones); rows are finite here
                p = project_to_bones(p, self.bone_lengths)
            out[steered] = p.reshape(-1, POSE_DIM)
        return out, steered


def model_steer(model, on: bool = True, bone_lock: bool = True) -> BodySteer | None:
    """The keeper for a loaded model (engine.model.DancerModel or its interface): its body_range,
    the training set's mean shape stored with it (body_range["mean_shape"]; a model exported before
    that: its prime's), its skeleton (bone_lock False: steered poses are not re-locked). None when
    off or when the model has no body_range (exported before the plausibility rule)."""
    body_range = getattr(model, "body_range", None)
    if not on or body_range is None:
        return None
    if "mean_shape" in body_range:
        shape = np.asarray(body_range["mean_shape"], np.float64).reshape(JOINT_SHAPE)
    elif getattr(model, "prime_poses", None) is not None:
        shape = mean_shape(model.prime_poses)
    else:
        return None
    return BodySteer(body_range, shape, getattr(model, "bone_lengths", None) if bone_lock else None)

