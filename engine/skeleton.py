"""The 22-point skeleton of the contract (MoCap Toolbox layout): names, tree, bones, rest pose.

Coordinates: metres, right-handed, Z up. The dancer faces +Y, so its right side is +X.

Tree (parent -> child), one bone per non-root joint (21 bones):

    root -> t10 -> neck -> head
    neck -> l_shoulder -> l_elbow -> l_wrist -> l_hand        (and the same on the right)
    root -> l_hip -> l_knee -> l_ankle -> l_foot -> l_toe     (and the same on the right)

The foot chain is ankle -> foot -> toe: `foot` is the mid-foot (metatarsal) point between the
ankle and the toe, as the MoCap Toolbox's 22-point reduction places it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from engine.contract import JOINTS, N_JOINTS, PARENT_NAMES  # noqa: F401  (re-exported: the skeleton's names)

QUALISYS_NAMES: tuple[str, ...] = (
    "Head", "neck", "lsho", "lelb", "lwri", "lhan",
    "rsho", "relb", "rwri", "rhan", "t10", "root",
    "lhip", "lknee", "lank", "lfoot", "ltoe",
    "rhip", "rknee", "rank", "rfoot", "rtoe",
)
INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINTS)}
ROOT = INDEX["root"]

PARENTS: tuple[int, ...] = tuple(-1 if PARENT_NAMES[n] is None else INDEX[PARENT_NAMES[n]] for n in JOINTS)
BONES: tuple[tuple[int, int], ...] = tuple((p, j) for j, p in enumerate(PARENTS) if p >= 0)


def _topological_order() -> tuple[int, ...]:
    """Joint indices with every parent before its children (root first)."""
    order, seen = [], set()

    def visit(j: int) -> None:
        if j in seen:
            return
        if PARENTS[j] >= 0:
            visit(PARENTS[j])
        seen.add(j)
        order.append(j)

    for j in range(N_JOINTS):
        visit(j)
    return tuple(order)


FK_ORDER: tuple[int, ...] = _topological_order()

# Rest pose of a ~1.7 m dancer standing on the floor (z = 0), arms hanging, facing +Y.
# World coordinates (root at hip height), metres.
_REST_WORLD = {
    "root": (0.0, 0.0, 0.95), "t10": (0.0, -0.02, 1.22), "neck": (0.0, 0.0, 1.46), "head": (0.0, 0.02, 1.62),
    "l_shoulder": (-0.18, 0.0, 1.42), "l_elbow": (-0.20, 0.0, 1.13), "l_wrist": (-0.21, 0.02, 0.88),
    "l_hand": (-0.21, 0.03, 0.80),
    "l_hip": (-0.09, 0.0, 0.92), "l_knee": (-0.10, 0.01, 0.50), "l_ankle": (-0.10, 0.0, 0.09),
    "l_foot": (-0.10, 0.08, 0.03), "l_toe": (-0.10, 0.17, 0.02),
}
for _name in list(_REST_WORLD):
    if _name.startswith("l_"):
        _x, _y, _z = _REST_WORLD[_name]
        _REST_WORLD["r_" + _name[2:]] = (-_x, _y, _z)

REST_POSE_WORLD_M = np.array([_REST_WORLD[n] for n in JOINTS], dtype=np.float64)  # (22, 3)
REST_POSE_M = REST_POSE_WORLD_M - REST_POSE_WORLD_M[ROOT]  # (22, 3), root-centred
REST_ROOT_HEIGHT_M = float(REST_POSE_WORLD_M[ROOT, 2])
FOOT_JOINTS: tuple[int, ...] = tuple(INDEX[n] for n in ("l_ankle", "l_foot", "l_toe", "r_ankle", "r_foot", "r_toe"))


def bone_offsets(pose: np.ndarray | None = None) -> np.ndarray:
    """Child-minus-parent vectors of a pose, (22, 3); the root row is zero."""
    pose = REST_POSE_M if pose is None else np.asarray(pose, dtype=np.float64)
    offsets = np.zeros((N_JOINTS, 3))
    for p, j in BONES:
        offsets[j] = pose[j] - pose[p]
    return offsets


def bone_lengths(motion: np.ndarray) -> np.ndarray:
    """Length of each bone in BONES order.

    motion: (T, 22, 3) or (22, 3) metres. Returns (T, 21) (or (21,)) metres.
    """
    motion = np.asarray(motion, dtype=np.float64)
    parents = np.array([p for p, _ in BONES])
    children = np.array([j for _, j in BONES])
    return np.linalg.norm(motion[..., children, :] - motion[..., parents, :], axis=-1)


def root_centre(motion: np.ndarray) -> np.ndarray:
    """Translate every frame so the root joint sits at the origin. (T, 22, 3) -> same shape and dtype."""
    motion = np.asarray(motion)
    return motion - motion[..., ROOT : ROOT + 1, :]


def as_motion(array: np.ndarray) -> np.ndarray:
    """(T, 66) or (T, 22, 3) -> (T, 22, 3) view; raises ValueError for anything else."""
    array = np.asarray(array)
    if array.ndim == 2 and array.shape[1] == 3 * N_JOINTS:
        return array.reshape(array.shape[0], N_JOINTS, 3)
    if array.ndim == 3 and array.shape[1:] == (N_JOINTS, 3):
        return array
    raise ValueError(f"expected a (T, 22, 3) or (T, 66) motion, got shape {array.shape}")


def joint_bone_lengths(poses: np.ndarray) -> np.ndarray:
    """Mean length of the bone ending at each joint: poses (T, 22, 3) or (22, 3) -> (22,) metres, root 0."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, N_JOINTS, 3)
    lengths = np.zeros(N_JOINTS)
    for p, j in BONES:
        lengths[j] = np.linalg.norm(poses[:, j] - poses[:, p], axis=-1).mean()
    return lengths


def project_to_bones(poses: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Give every bone its length again, keeping each bone's direction: (..., 22, 3) metres -> same.

    Walks the tree from the root (kept where it is): child = new parent + unit(old child - old
    parent) * length. A free-running next-pose model adds a little independent noise to every joint
    each frame; without this, limbs stretch and drift away from the body over minutes. A zero-length
    direction keeps the old offset. numba: it runs on every frame of the live engine.
    """
    old = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, N_JOINTS, 3))
    new = old.copy()
    _project_kernel(old, new, np.asarray(lengths, dtype=np.float64), _FK_ORDER_ARRAY, _PARENTS_ARRAY)
    return new.reshape(np.shape(poses))


_FK_ORDER_ARRAY = np.array(FK_ORDER, dtype=np.int64)
_PARENTS_ARRAY = np.array(PARENTS, dtype=np.int64)


@njit(cache=True)
def _project_kernel(old, new, lengths, order, parents):
    for b in range(old.shape[0]):
        for jj in range(order.shape[0]):
            j = order[jj]
            p = parents[j]
            if p < 0:
                continue
            dx = old[b, j, 0] - old[b, p, 0]
            dy = old[b, j, 1] - old[b, p, 1]
            dz = old[b, j, 2] - old[b, p, 2]
            norm = math.sqrt(dx * dx + dy * dy + dz * dz)
            scale = lengths[j] / norm if norm > 1e-9 else 1.0
            new[b, j, 0] = new[b, p, 0] + dx * scale
            new[b, j, 1] = new[b, p, 1] + dy * scale
            new[b, j, 2] = new[b, p, 2] + dz * scale
