"""The engine's bad-output rule and what follows a bad output, in one place: `Engine.step` (engine/
loop.py) and `dancer evaluate`'s generate rows (export/evaluate/rollout.py) both use `ResetRule`.

Bad output (NaN/Inf, a coordinate beyond `engine.normalise.range_margin_m` outside
pose_min/pose_max, or a body shape outside the training set's: engine.plausibility, a `collapse`)
puts that dancer (only) back at the snapshot taken right after the prime, state and pose together;
what goes out repeats the last good pose on the bad frame and glides to the restarted dance over
RESET_BLEND_FRAMES (`ResetGlide`). engine/loop.py's docstring says why state and pose go back together.
"""

from __future__ import annotations

import numpy as np

from engine.contract import JOINT_SHAPE, POSE_DIM
from engine.normalise import range_margin_m
from engine.plausibility import plausible

RESET_BLEND_FRAMES = 9  # frames over which the emitted pose glides from the last good pose after a reset


def lock_bones(poses_m: np.ndarray, bone_lengths: np.ndarray) -> np.ndarray:
    """The bone lock: poses_m (B, 66) metres -> (B, 66) float64 metres with every bone at
    bone_lengths (21,) metres (engine.skeleton.project_to_bones), directions kept. Rows that are
    not finite come back as they are, for the bad-output rule to catch."""
    from engine.skeleton import project_to_bones
    out = np.array(np.reshape(poses_m, (-1, POSE_DIM)), np.float64)
    finite = np.isfinite(out).all(axis=1)
    if finite.any():
        out[finite] = project_to_bones(out[finite].reshape(-1, *JOINT_SHAPE), bone_lengths).reshape(-1, POSE_DIM)
    return out


class ResetGlide:
    """What goes out after a reset: the last good pose, then a linear glide to the model's pose.

    Per dancer: `start(rows, last_out)` on the frame a row is reset; `apply(poses)` every frame
    maps the model's poses (B, 66) metres to the emitted ones. The reset frame itself repeats the
    last good pose exactly; RESET_BLEND_FRAMES later the row is on the model's pose again. With
    `bone_lengths` the blended poses are put back on the skeleton (a straight blend shortens the
    bones that turn between the two poses). Shared by the engine and `dancer evaluate`.
    """

    def __init__(self, dancers: int, bone_lengths: np.ndarray | None = None, frames: int = RESET_BLEND_FRAMES):
        self.frames = int(frames)
        self.bone_lengths = bone_lengths
        self.left = np.zeros(dancers, np.int64)
        self.origin = np.zeros((dancers, POSE_DIM))

    def start(self, rows: np.ndarray, last_out: np.ndarray) -> None:
        self.origin[rows] = last_out[rows]
        self.left[rows] = self.frames

    def apply(self, poses: np.ndarray) -> np.ndarray:
        if not self.left.any():
            return poses
        out = np.array(poses, np.float64)
        rows = self.left > 0
        w = (self.left[rows] / self.frames)[:, None]
        mixed = w * self.origin[rows] + (1.0 - w) * out[rows]
        if self.bone_lengths is not None:
            mixed = lock_bones(mixed, self.bone_lengths)
        first = w[:, 0] == 1.0
        mixed[first] = self.origin[rows][first]  # the bad frame repeats exactly
        out[rows] = mixed
        self.left[rows] -= 1
        return out


def range_bounds_m(pose_min: np.ndarray, pose_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The coordinate-range rule's bounds, (lo (66,), hi (66,)) metres: pose_min - margin and
    pose_max + margin, margin = engine.normalise.range_margin_m."""
    margin_m = range_margin_m(pose_min, pose_max)
    return np.asarray(pose_min, np.float64) - margin_m, np.asarray(pose_max, np.float64) + margin_m


def good_poses(poses_m: np.ndarray, bounds_m: tuple[np.ndarray, np.ndarray], body_bounds,
               bad_input: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The whole bad-output rule, in metres: poses_m (B, 66) metres (sampled, decoded, bone-locked),
    bounds_m from range_bounds_m, body_bounds the model's (engine.plausibility), bad_input (B,) the
    sampler's `last_bad` -> (good (B,) bool, plausible (B,) bool). good = finite, sampled from good
    input, every coordinate within bounds_m, and the body rule holds; plausible is the body rule
    alone, so a caller can count collapses apart from range exits."""
    lo, hi = bounds_m
    in_range = (~bad_input & np.isfinite(poses_m).all(axis=1)
                & (poses_m >= lo).all(axis=1) & (poses_m <= hi).all(axis=1))
    body_ok = plausible(poses_m, body_bounds)
    return in_range & body_ok, body_ok


class ResetRule:
    """The bad-output rule with its reset for `dancers` rows of a model's batch (rows `rows` of
    model.state: all of them in the engine, the generate rows in evaluate).

    `keep(fed)` takes the snapshot: the rows' state now and the poses (B, D) they are fed next, in
    the caller's form (metres in the engine, units in evaluate). Each frame `reset_bad(poses_m,
    sampler_bad, last_out_m)` judges the draws (B, 66) metres (bone-locked): the bad rows' state
    goes back to the snapshot, their glide starts from last_out_m, and it returns (bad, plausible)
    (B,) bool; the caller feeds a bad row `snapshot[1]` and emits `glide.apply(...)`. `apply` is
    that whole frame for a caller whose fed poses are the metres it judges (the engine).
    `resets` and `collapses` (B,) count per row. bone_lengths: the glide's blends go back on the
    skeleton (None: not)."""

    def __init__(self, model, dancers: int, bone_lengths: np.ndarray | None = None, rows: slice = slice(None)):
        self.model, self.rows, self.bone_lengths = model, rows, bone_lengths
        self.bounds_m = range_bounds_m(model.pose_min, model.pose_max)  # (66,) lo, (66,) hi metres
        self.snapshot = None  # (the rows' state arrays, the poses they are fed after it)
        self.glide = ResetGlide(dancers, bone_lengths)
        self.resets = np.zeros(dancers, np.int64)
        self.collapses = np.zeros(dancers, np.int64)

    def good(self, poses_m: np.ndarray, sampler_bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """good_poses with this model's bounds: (good (B,), plausible (B,))."""
        return good_poses(poses_m, self.bounds_m, self.model.body_bounds, sampler_bad)

    def keep(self, fed: np.ndarray) -> None:
        self.snapshot = ([a[self.rows].copy() for a in self.model.state], np.array(fed, copy=True))

    def clear_glide(self) -> None:
        """No glide under way (the pose was set outright: a new prime, /dancer/reset)."""
        self.glide = ResetGlide(len(self.resets), self.bone_lengths)

    def reset_bad(self, poses_m: np.ndarray, sampler_bad: np.ndarray,
                  last_out_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        good, body_ok = self.good(poses_m, sampler_bad)
        bad = ~good
        if bad.any():
            self.resets += bad
            self.collapses += ~body_ok
            now = self.model.state
            for array, saved in zip(now, self.snapshot[0]):
                array[self.rows][bad] = saved[bad]
            self.model.state = now
            self.glide.start(bad, last_out_m)
        return bad, body_ok

    def apply(self, poses_m: np.ndarray, sampler_bad: np.ndarray, last_out_m: np.ndarray):
        """-> (fed (B, 66) metres: a bad row's is its snapshot pose, out: what goes out, bad, plausible)."""
        bad, body_ok = self.reset_bad(poses_m, sampler_bad, last_out_m)
        fed = poses_m
        if bad.any():
            fed = np.array(poses_m, np.float64)
            fed[bad] = self.snapshot[1][bad]  # state and pose go back together
        return fed, self.glide.apply(fed), bad, body_ok
