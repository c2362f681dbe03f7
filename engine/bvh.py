"""BVH motion files: the hierarchy of a model's skeleton, one line of channels per frame.

The hierarchy is engine.rotations' BVH skeleton (the contract's 22 joints, named as the contract,
plus four zero-offset link joints at the branch points), its offsets the skeleton's bone lengths
along the rest T-pose. The root has 6 channels (Xposition Yposition Zposition Zrotation Xrotation
Yrotation), every other joint 3 (Zrotation Xrotation Yrotation, CMU's order); head, hands and toes
end in an End Site. Frame Time is the contract's frame period. Axes: `up="y"` (the BVH convention,
the default) maps the contract's (x, y, z) (Z up, facing +Y) to (-x, z, y): Y up, facing +Z, a
proper rotation; `up="z"` keeps the contract's axes. Units: UNITS_PER_M (centimetres by default).
docs/contract.md, "BVH", is the user-facing description.

`write_bvh` writes a whole motion (to a temporary file in the same folder, then os.replace);
`BvhAppender` grows one frame by frame for `dancer run --record`: its "Frames:" count is a fixed
width field rewritten in place after the frames it counts are on disk, so a file cut off at any
moment holds whole frames and says how many.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from engine.contract import FRAME_PERIOD_S, JOINT_SHAPE, N_JOINTS
from engine.errors import UsageError
from engine.files import atomic_output
from engine.rotations import (BvhSkeleton, bvh_skeleton, euler_zxy_degrees, local_rotations,
                              pose_from_directions, t_pose_directions, world_rotations)
from engine.skeleton import REST_POSE_M, joint_bone_lengths

UNITS_PER_M = {"cm": 100.0, "m": 1.0, "mm": 1000.0}
DEFAULT_UNITS, DEFAULT_UP = "cm", "y"
# contract (x, y, z) -> file axes; "y": Y up, facing +Z, left side +X (det +1, so no mirror)
AXES = {"y": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]), "z": np.eye(3)}
POSITION_DECIMALS = {"cm": 4, "m": 6, "mm": 3}  # 1 micrometre in every unit
ANGLE_DECIMALS = 5  # 1e-5 degree: under a micrometre at the end of a 2 m chain
END_SITE_FRACTION = 0.5  # a leaf's End Site continues its bone by this fraction of the bone's length
END_SITE_MIN_M = 0.02  # ... and by at least this much, so a zero-length leaf bone still has a tip
FRAMES_FIELD_WIDTH = 10  # digits of the "Frames:" count, padded with spaces, rewritten in place
ROOT_CHANNELS = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"
JOINT_CHANNELS = "Zrotation Xrotation Yrotation"


@dataclass(frozen=True)
class BvhLayout:
    """Everything fixed about one BVH file: skeleton, axes, units, offsets (K, 3) in file units and axes,
    the rest pose (22, 3) in file axes (unit-free: only its directions are used), lengths (22,) metres."""

    skeleton: BvhSkeleton
    up: str
    units: str
    offsets: np.ndarray
    end_sites: dict[int, np.ndarray]
    rest: np.ndarray
    lengths_m: np.ndarray

    @property
    def n_channels(self) -> int:
        return 3 + 3 * len(self.skeleton.names)


def make_layout(bone_lengths_m, units: str = DEFAULT_UNITS, up: str = DEFAULT_UP) -> BvhLayout:
    """bone_lengths_m (22,): each joint's bone length in metres (root 0), e.g. DancerModel.bone_lengths."""
    if units not in UNITS_PER_M or up not in AXES:
        raise UsageError(f"units {units!r} / up {up!r}: choose {'|'.join(UNITS_PER_M)} and {'|'.join(AXES)}")
    lengths = np.asarray(bone_lengths_m, dtype=np.float64).reshape(N_JOINTS)
    if not np.isfinite(lengths).all() or (lengths < 0).any():
        raise ValueError(f"bone lengths must be finite and >= 0, got {lengths}")
    skeleton, axes, scale = bvh_skeleton(), AXES[up], UNITS_PER_M[units]
    dirs = t_pose_directions() @ axes.T
    pose = pose_from_directions(dirs, lengths) * scale  # joint positions of the rest pose, file units
    offsets = np.array([pose[s] - pose[skeleton.sits[p]] if p >= 0 else np.zeros(3)
                        for s, p in zip(skeleton.sits, skeleton.parents)])
    end_sites = {k: dirs[skeleton.sits[k]] * max(END_SITE_FRACTION * lengths[skeleton.sits[k]], END_SITE_MIN_M) * scale
                 for k in skeleton.leaves}
    # the twist references need a rest pose with no zero-length bone: directions at the rest lengths
    rest = pose_from_directions(dirs, joint_bone_lengths(REST_POSE_M))
    return BvhLayout(skeleton, up, units, offsets, end_sites, rest, lengths)


def hierarchy_text(layout: BvhLayout) -> str:
    """The HIERARCHY section, ending with a newline (MOTION follows)."""
    sk, d = layout.skeleton, POSITION_DECIMALS[layout.units]
    children = {k: [c for c, p in enumerate(sk.parents) if p == k] for k in range(len(sk.names))}
    lines = ["HIERARCHY"]

    def vec(v) -> str:
        return " ".join(f"{x:.{d}f}" for x in v)

    def write(k: int, depth: int) -> None:
        pad = "  " * depth
        root = sk.parents[k] < 0
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {sk.names[k]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {vec(layout.offsets[k])}")
        chs = ROOT_CHANNELS if root else JOINT_CHANNELS
        lines.append(f"{pad}  CHANNELS {len(chs.split())} {chs}")
        for c in children[k]:
            write(c, depth + 1)
        if k in layout.end_sites:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {vec(layout.end_sites[k])}", f"{pad}  }}"])
        lines.append(pad + "}")

    write(0, 0)
    return "\n".join(lines) + "\n"


def motion_header(n_frames: int) -> str:
    """MOTION, the fixed-width frame count and the frame time."""
    return f"MOTION\nFrames: {n_frames:<{FRAMES_FIELD_WIDTH}d}\nFrame Time: {FRAME_PERIOD_S:.7f}\n"


def check_motion(motion, name: str) -> np.ndarray:
    """A motion as (T, 22, 3) float64, or UsageError naming `name` (wrong shape, no frames, NaN/Inf)."""
    array = np.asarray(motion)
    if array.ndim == 2 and array.shape[1] == N_JOINTS * JOINT_SHAPE[1]:
        array = array.reshape(len(array), *JOINT_SHAPE)
    if array.ndim != 3 or array.shape[1:] != JOINT_SHAPE:
        raise UsageError(f"{name}: need a (T, 22, 3) or (T, 66) motion in metres, got shape {array.shape}")
    if len(array) == 0:
        raise UsageError(f"{name}: the motion has no frames")
    bad = ~np.isfinite(array).all(axis=(1, 2))
    if bad.any():
        raise UsageError(f"{name}: {int(bad.sum())} frame(s) hold NaN or Inf (the first is frame {int(np.argmax(bad))})")
    return array.astype(np.float64)


def frame_values(motion_m: np.ndarray, layout: BvhLayout) -> np.ndarray:
    """motion_m (T, 22, 3) metres, contract axes -> the BVH channel values (T, C), C = 3 + 3 K:
    root position in file units and axes, then each joint's Z, X, Y rotation in degrees."""
    pos = np.asarray(motion_m, dtype=np.float64) @ AXES[layout.up].T
    world = world_rotations(pos, layout.rest, layout.skeleton, layout.lengths_m)
    angles = euler_zxy_degrees(local_rotations(world, layout.skeleton))  # (T, K, 3)
    root = pos[:, layout.skeleton.sits[0]] * UNITS_PER_M[layout.units]
    return np.concatenate([root, angles.reshape(len(pos), -1)], axis=1)


def format_frames(values: np.ndarray, layout: BvhLayout) -> bytes:
    """values (T, C) -> the frame lines, one per frame, as ASCII bytes."""
    if len(values) == 0:
        return b""
    d = POSITION_DECIMALS[layout.units]
    line = " ".join([f"%.{d}f"] * 3 + [f"%.{ANGLE_DECIMALS}f"] * (values.shape[1] - 3)) + "\n"
    # one printf-style pass over all numbers: several times faster than np.savetxt's per-row format
    return ((line * len(values)) % tuple(values.ravel().tolist())).encode("ascii")


def bvh_bytes(motion_m: np.ndarray, layout: BvhLayout) -> bytes:
    """A whole BVH file of motion_m (T, 22, 3) metres."""
    head = (hierarchy_text(layout) + motion_header(len(motion_m))).encode("ascii")
    return head + format_frames(frame_values(motion_m, layout), layout)


def write_bvh(path, motion_m, bone_lengths_m, units: str = DEFAULT_UNITS, up: str = DEFAULT_UP,
              name: str | None = None) -> str:
    """Write motion_m (T, 22, 3) or (T, 66) metres as a BVH on the skeleton bone_lengths_m (22,).
    UsageError naming the file for an unusable motion or path; nothing is left half-written."""
    path = os.fspath(path)
    motion = check_motion(motion_m, name or path)
    data = bvh_bytes(motion, make_layout(bone_lengths_m, units, up))
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return path


class BvhAppender:
    """A growing BVH: append poses (66,) metres; flush() writes them and then rewrites the frame count.

    Frames are buffered in memory and written once per flush with one os.write, then the
    "Frames:" field is rewritten with os.pwrite: after a crash the count never exceeds the
    whole frames on disk (readers that trust the count, as bvhio, and readers that read to the
    end, as Blender, both get whole frames)."""

    def __init__(self, path, bone_lengths_m, units: str = DEFAULT_UNITS, up: str = DEFAULT_UP):
        self.path = os.fspath(path)
        self.layout = make_layout(bone_lengths_m, units, up)
        self.count = self.written = 0
        self._pending: list[np.ndarray] = []
        head = hierarchy_text(self.layout).encode("ascii")
        self._count_at = len(head) + len(b"MOTION\nFrames: ")
        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise UsageError(f"--record {self.path}: cannot write ({exc.strerror})") from None
        os.write(self.fd, head + motion_header(0).encode("ascii"))

    def append(self, pose) -> None:
        self._pending.append(np.asarray(pose, np.float64).reshape(JOINT_SHAPE))
        self.count += 1

    def flush(self) -> None:
        if not self._pending:
            return
        motion = np.stack(self._pending)
        self._pending.clear()
        good = np.isfinite(motion).all(axis=(1, 2))
        if not good.all():  # the engine never emits NaN; should one come, hold the last pose
            motion = _hold_last_good(motion, good)
        data = format_frames(frame_values(motion, self.layout), self.layout)
        os.write(self.fd, data)  # whole frames, before the count that includes them
        self.written = self.count
        os.pwrite(self.fd, f"{self.written:<{FRAMES_FIELD_WIDTH}d}".encode("ascii"), self._count_at)

    def close(self) -> None:
        if self.fd is not None:
            self.flush()
            os.close(self.fd)
            self.fd = None


def _hold_last_good(motion: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Rows of motion (n, 22, 3) that are not good (n,) take the previous good row (the rest pose first)."""
    out = motion.copy()
    last = REST_POSE_M
    for i in range(len(out)):
        if good[i]:
            last = out[i]
        else:
            out[i] = last
    return out
