"""Motions for the BVH tests: a dancer whose bones all move independently, travelling and turning;
the BVH forward kinematics of engine/bvh.py's channels (an independent check of the solve); and
bvhio's and Blender's world positions mapped back to the contract's frame."""

from __future__ import annotations

import numpy as np

from engine.bvh import AXES, UNITS_PER_M
from engine.contract import FPS, JOINTS
from engine.rotations import matrices_zxy
from engine.skeleton import INDEX, PARENTS, REST_POSE_WORLD_M, joint_bone_lengths, project_to_bones

TURN_PERIOD_S = 20.0  # one full turn of the facing every 20 s
TRAVEL_RADIUS_M = 1.5  # the root walks a circle this big


def wild_motion(n: int, seed: int = 0, lengths=None, wobble_m: float = 0.06) -> np.ndarray:
    """(n, 22, 3) metres, Z up: every joint drifting smoothly on its own by up to ~3 wobble_m (so the
    angles between the bones at the root and the neck change too), put back on the skeleton
    `lengths` (22,) (the rest pose's by default), at hip height, without travel."""
    rng = np.random.default_rng(seed)
    lengths = joint_bone_lengths(REST_POSE_WORLD_M) if lengths is None else lengths
    t = np.arange(n) / FPS
    phases = rng.uniform(0, 2 * np.pi, (3, 22, 3))
    freqs = rng.uniform(0.2, 1.5, (3, 22, 3))
    wobble = sum(wobble_m * np.sin(2 * np.pi * freqs[i] * t[:, None, None] + phases[i]) for i in range(3))
    m = project_to_bones(REST_POSE_WORLD_M[None] + wobble, lengths)
    return m - m[:, INDEX["root"]][:, None] + REST_POSE_WORLD_M[INDEX["root"]]


def yaw_matrices(angles_rad: np.ndarray) -> np.ndarray:
    """(n,) angles about the contract's Z (up) axis -> (n, 3, 3)."""
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(-1, 3, 3)


def travel_and_turn(m: np.ndarray) -> np.ndarray:
    """m (n, 22, 3) turned about its root by a yaw that makes a full turn every TURN_PERIOD_S and
    carried round a circle of TRAVEL_RADIUS_M: the root travels and the facing turns."""
    t = np.arange(len(m)) / FPS
    yaw = 2 * np.pi * t / TURN_PERIOD_S
    root = m[:, INDEX["root"]][:, None]
    turned = np.einsum("tij,tkj->tki", yaw_matrices(yaw), m - root) + root
    path = TRAVEL_RADIUS_M * np.stack([np.cos(yaw) - 1, np.sin(yaw), 0 * yaw], -1)
    return turned + path[:, None]


def facing_deg(m: np.ndarray) -> np.ndarray:
    """The direction the hips face, (n,) degrees about Z (0: +Y), from the left-right hip axis."""
    side = m[:, INDEX["r_hip"]] - m[:, INDEX["l_hip"]]
    return np.degrees(np.arctan2(-side[:, 0], side[:, 1])) + 90.0


def bvh_positions(values: np.ndarray, layout) -> np.ndarray:
    """Forward kinematics of BVH channel values (T, C) on layout -> (T, 22, 3) metres, contract axes."""
    sk = layout.skeleton
    n, k_joints = len(values), len(sk.names)
    local = matrices_zxy(values[:, 3:].reshape(n, k_joints, 3))
    world, pos = np.empty((n, k_joints, 3, 3)), np.empty((n, k_joints, 3))
    for k, p in enumerate(sk.parents):
        if p < 0:
            world[:, k], pos[:, k] = local[:, k], values[:, :3]
        else:
            world[:, k] = world[:, p] @ local[:, k]
            pos[:, k] = pos[:, p] + world[:, p] @ layout.offsets[k]
    return to_contract(pos[:, [sk.names.index(j) for j in JOINTS]], layout.units, layout.up)


def to_contract(file_positions: np.ndarray, units: str = "cm", up: str = "y") -> np.ndarray:
    """Positions (..., 3) in a BVH's units and axes -> metres in the contract's axes."""
    return file_positions / UNITS_PER_M[units] @ AXES[up]


def blender_to_file_axes(blender: np.ndarray) -> np.ndarray:
    """Blender's world (X, Y, Z) after its default BVH import (Y up, -Z forward) -> the file's axes:
    the importer maps file (x, y, z) to (x, -z, y)."""
    return np.stack([blender[..., 0], blender[..., 2], -blender[..., 1]], axis=-1)


def error_mm(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(RMS, max) of the joint distances between two (T, 22, 3) metre motions, in millimetres."""
    d = np.linalg.norm(np.asarray(a, float) - np.asarray(b, float), axis=-1) * 1000
    return float(np.sqrt((d ** 2).mean())), float(d.max())


def bone_errors_m(positions: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """|bone length of positions (22, 3) - lengths (22,)| per bone (21,), metres."""
    return np.array([abs(np.linalg.norm(positions[j] - positions[p]) - lengths[j]) for j, p in enumerate(PARENTS) if p >= 0])
