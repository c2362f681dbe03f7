"""Joint rotations solved from joint positions, for the BVH writer (engine/bvh.py).

The BVH skeleton (`bvh_skeleton`) is the contract's 22 joints plus four zero-offset link joints
where a joint has several children (`l_pelvis`, `r_pelvis` at the root, `l_clavicle`,
`r_clavicle` at the neck, as CMU's LHipJoint / LeftShoulder): one rotation can aim only one bone,
so each bone that leaves a branch point gets its own joint and every position is reproduced
exactly, whatever the angles between the bones at the branch.

Each joint with a bone to aim gets a world frame per pose: its first axis along the bone it aims,
its second the part of a reference direction taken from neighbouring bones that is perpendicular
to that bone (the hips' left-right axis for the pelvis, the shoulders' axis for the chest and
neck), the third their cross product. The same rule applied to the rest pose (a T-pose) gives the
rest frame, and the joint's world rotation is frame(pose) @ frame(rest)^T: it carries the rest bone
onto the posed bone exactly, and its twist about the bone follows the body. The limbs (thighs,
shins, feet, arms, hands) take their parent's rotation and the least swing from the rest bone to
the posed one, so their twist is the bone's before them: the spine, head and hands do not spin.
Leaf joints (head, hands, toes) and joints whose bone has zero length keep their parent's orientation.

All arrays are float64; T frames. Vectorised over frames: one numpy pass per joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.contract import JOINTS, N_JOINTS
from engine.skeleton import INDEX, PARENTS, REST_POSE_M

LINKS: dict[str, str] = {  # contract joint -> the zero-offset link joint between it and its parent
    "l_hip": "l_pelvis", "r_hip": "r_pelvis", "l_shoulder": "l_clavicle", "r_shoulder": "r_clavicle",
}
T_POSE_ARM_DIRECTIONS: dict[str, tuple[float, float, float]] = {  # contract frame: left is -X, right +X
    "l_elbow": (-1.0, 0.0, 0.0), "l_wrist": (-1.0, 0.0, 0.0), "l_hand": (-1.0, 0.0, 0.0),
    "r_elbow": (1.0, 0.0, 0.0), "r_wrist": (1.0, 0.0, 0.0), "r_hand": (1.0, 0.0, 0.0),
}
# Twist references per joint: (reference name of `_references`, weight). Each reference's part
# perpendicular to the aimed bone is weighted and summed; a weak second reference takes over
# smoothly where the first one runs along the bone (a torso bent far over).
TWIST_REFERENCES: dict[str, list[tuple[str, float]]] = {
    "root": [("hips_side", 1.0), ("shoulders_side", 0.1)],
    "l_pelvis": [("spine_up", 1.0)], "r_pelvis": [("spine_up", 1.0)],
    "t10": [("shoulders_side", 1.0), ("hips_side", 0.1)],
    "neck": [("shoulders_side", 1.0), ("torso_forward", 0.1)],
    "l_clavicle": [("chest_up", 1.0)], "r_clavicle": [("chest_up", 1.0)],
}
# The limbs take the twist of the bone before them: the parent's rotation, then the least turn that
# swings the rest bone onto the posed one. Any body direction runs along a limb in some pose, and a
# bend plane vanishes with a straight arm (measured: such references flipped the wrists half a turn
# between frames of a generated dance); the swing is singular only for a bone folded straight back
# from its rest direction relative to its parent.
SWING_JOINTS = frozenset(f"{s}_{j}" for s in "lr" for j in ("hip", "knee", "ankle", "foot", "shoulder", "elbow", "wrist"))
DEGENERATE_M = 1e-9  # a bone or reference shorter than this has no direction
GIMBAL_COS = 1e-9  # |cos x| below this: the ZXY decomposition puts the whole turn into y


@dataclass(frozen=True)
class BvhSkeleton:
    """The BVH joints in hierarchy (depth-first) order; K = 26 joints.

    names (K,): joint names; parents (K,): BVH parent index, -1 for the root; sits (K,): the contract
    joint whose position the joint has (a link joint sits at its contract parent); aims (K,): the
    contract joint whose bone the joint's rotation aims, -1 for a leaf; leaves: indices with End Site.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    sits: tuple[int, ...]
    aims: tuple[int, ...]

    @property
    def leaves(self) -> tuple[int, ...]:
        return tuple(k for k, a in enumerate(self.aims) if a < 0)


def _contract_children() -> dict[int, list[int]]:
    children: dict[int, list[int]] = {j: [] for j in range(N_JOINTS)}
    for j, p in enumerate(PARENTS):
        if p >= 0:
            children[p].append(j)
    return children


def bvh_skeleton() -> BvhSkeleton:
    """The contract's tree as BVH joints (link joints at the branch points), depth first from the root."""
    children = _contract_children()
    names, parents, sits, aims = [], [], [], []

    def add(name: str, parent: int, sit: int, aim: int) -> int:
        names.append(name), parents.append(parent), sits.append(sit), aims.append(aim)
        return len(names) - 1

    def visit(j: int, parent: int) -> None:
        direct = [c for c in children[j] if JOINTS[c] not in LINKS]
        if len(direct) > 1:
            raise ValueError(f"joint {JOINTS[j]} has several children without a link joint")
        k = add(JOINTS[j], parent, j, direct[0] if direct else -1)
        for c in children[j]:
            if JOINTS[c] in LINKS:
                visit(c, add(LINKS[JOINTS[c]], k, j, c))
            else:
                visit(c, k)

    visit(INDEX["root"], -1)
    return BvhSkeleton(tuple(names), tuple(parents), tuple(sits), tuple(aims))


def t_pose_directions() -> np.ndarray:
    """Unit direction of each contract bone (parent -> joint) in the rest T-pose, contract frame: (22, 3);
    the root row is zero. The body as engine.skeleton's rest pose, the arms straight out sideways."""
    dirs = np.zeros((N_JOINTS, 3))
    for j, p in enumerate(PARENTS):
        if p >= 0:
            v = REST_POSE_M[j] - REST_POSE_M[p]
            dirs[j] = T_POSE_ARM_DIRECTIONS.get(JOINTS[j], v / np.linalg.norm(v))
    return dirs


def pose_from_directions(directions: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Joint positions (22, 3) of bone directions (22, 3) and lengths (22,) (the root at the origin)."""
    from engine.skeleton import FK_ORDER
    pose = np.zeros((N_JOINTS, 3))
    for j in FK_ORDER:
        if PARENTS[j] >= 0:
            pose[j] = pose[PARENTS[j]] + directions[j] * lengths[j]
    return pose


def _references(pos: np.ndarray) -> dict[str, np.ndarray]:
    """Named reference directions of poses pos (T, 22, 3): each (T, 3), not normalised."""
    p = {name: pos[:, i] for i, name in enumerate(JOINTS)}
    refs = {
        "hips_side": p["r_hip"] - p["l_hip"], "shoulders_side": p["r_shoulder"] - p["l_shoulder"],
        "spine_up": p["t10"] - p["root"], "chest_up": p["neck"] - p["t10"],
    }
    refs["torso_forward"] = np.cross(p["neck"] - p["root"], refs["shoulders_side"] + refs["hips_side"])
    return refs


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v (T, 3) -> (unit vectors (T, 3), whether each had a direction (T,) bool); zero rows stay zero."""
    norm = np.linalg.norm(v, axis=-1)
    ok = norm > DEGENERATE_M
    return v / np.where(ok, norm, 1.0)[:, None], ok


def _perpendicular(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The part of v (T, 3) perpendicular to the unit vectors a (T, 3)."""
    return v - np.einsum("ti,ti->t", v, a)[:, None] * a


def _frames(aim: np.ndarray, refs: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """Orthonormal frames (T, 3, 3), columns (bone, reference, bone x reference), of aimed bones
    aim (T, 3) and weighted twist references [((T, 3), weight)]. Where every reference runs along
    the bone, the world axis least aligned with it stands in (no NaN)."""
    a, _ = _unit(aim)
    side = np.zeros_like(a)
    for v, weight in refs:
        side += weight * _perpendicular(a, _unit(v)[0])
    b, ok = _unit(side)
    if not ok.all():
        axes = np.eye(3)[np.argmin(np.abs(a[~ok]), axis=-1)]
        b[~ok] = _unit(_perpendicular(a[~ok], axes))[0]
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The least rotation taking unit vectors a (T, 3) onto unit vectors b (T, 3): (T, 3, 3).
    Opposite vectors (no unique least turn) get a half turn about an axis perpendicular to a."""
    v = np.cross(a, b)
    c = np.einsum("ti,ti->t", a, b)
    k = np.zeros(a.shape[:1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k -= np.swapaxes(k, 1, 2)
    opposite = c < -1 + GIMBAL_COS
    rot = np.eye(3) + k + (k @ k) / np.where(opposite, 1.0, 1.0 + c)[:, None, None]
    if opposite.any():
        axis, _ = _unit(_perpendicular(a[opposite], np.eye(3)[np.argmin(np.abs(a[opposite]), axis=-1)]))
        rot[opposite] = 2 * np.einsum("ti,tj->tij", axis, axis) - np.eye(3)
    return rot


def world_rotations(pos: np.ndarray, rest: np.ndarray, skeleton: BvhSkeleton, lengths: np.ndarray) -> np.ndarray:
    """World rotation of every BVH joint: (T, K, 3, 3).

    pos (T, 22, 3): the poses; rest (22, 3): the rest pose (same axes); lengths (22,): the
    skeleton's bone length of each joint (a zero-length bone has no direction to aim, so its joint
    keeps its parent's orientation, as leaves do).
    """
    n = len(pos)
    cur_refs, rest_refs = _references(pos), _references(rest[None])
    world = np.empty((n, len(skeleton.names), 3, 3))
    for k, (name, parent, sit, aim) in enumerate(zip(skeleton.names, skeleton.parents, skeleton.sits, skeleton.aims)):
        inherited = world[:, parent] if parent >= 0 else np.broadcast_to(np.eye(3), (n, 3, 3))
        if aim < 0 or lengths[aim] <= DEGENERATE_M:
            world[:, k] = inherited
            continue
        if name in SWING_JOINTS:
            rest_dir, _ = _unit(rest[None, aim] - rest[None, sit])
            posed, _ = _unit(np.einsum("tji,tj->ti", inherited, pos[:, aim] - pos[:, sit]))  # in the parent's frame
            world[:, k] = inherited @ swing(np.broadcast_to(rest_dir, posed.shape), posed)
        else:
            spec = TWIST_REFERENCES[name]
            rst = _frames(rest[None, aim] - rest[None, sit], [(rest_refs[r], w) for r, w in spec])[0]
            cur = _frames(pos[:, aim] - pos[:, sit], [(cur_refs[r], w) for r, w in spec])
            world[:, k] = cur @ rst.T
        # a pose whose bone collapsed to a point has no direction either: keep the parent's turn
        _, has_direction = _unit(pos[:, aim] - pos[:, sit])
        world[~has_direction, k] = inherited[~has_direction]
    return world


def local_rotations(world: np.ndarray, skeleton: BvhSkeleton) -> np.ndarray:
    """Each joint's rotation relative to its BVH parent: world (T, K, 3, 3) -> (T, K, 3, 3)."""
    parents = np.array(skeleton.parents)
    parent_world = np.where((parents >= 0)[None, :, None, None], world[:, np.maximum(parents, 0)], np.eye(3))
    return np.swapaxes(parent_world, -1, -2) @ world  # matmul: several times faster than einsum here


def euler_zxy_degrees(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) as BVH "Zrotation Xrotation Yrotation" angles (..., 3) in degrees,
    in that order: R = Rz(z) @ Rx(x) @ Ry(y)."""
    r = rot
    cos_x = np.hypot(r[..., 2, 0], r[..., 2, 2])
    x = np.arctan2(r[..., 2, 1], cos_x)
    locked = cos_x < GIMBAL_COS
    z = np.where(locked, 0.0, np.arctan2(-r[..., 0, 1], r[..., 1, 1]))
    y = np.where(locked, np.arctan2(r[..., 0, 2], r[..., 0, 0]), np.arctan2(-r[..., 2, 0], r[..., 2, 2]))
    return np.degrees(np.stack([z, x, y], axis=-1))


def matrices_zxy(angles_deg: np.ndarray) -> np.ndarray:
    """The inverse of euler_zxy_degrees: (..., 3) degrees (z, x, y) -> (..., 3, 3) = Rz @ Rx @ Ry."""
    z, x, y = np.moveaxis(np.radians(angles_deg), -1, 0)
    one, zero = np.ones_like(z), np.zeros_like(z)
    rz = np.stack([np.cos(z), -np.sin(z), zero, np.sin(z), np.cos(z), zero, zero, zero, one], -1)
    rx = np.stack([one, zero, zero, zero, np.cos(x), -np.sin(x), zero, np.sin(x), np.cos(x)], -1)
    ry = np.stack([np.cos(y), zero, np.sin(y), zero, one, zero, -np.sin(y), zero, np.cos(y)], -1)
    shape = z.shape + (3, 3)
    return rz.reshape(shape) @ rx.reshape(shape) @ ry.reshape(shape)
