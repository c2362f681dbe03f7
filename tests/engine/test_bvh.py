"""engine/bvh.py and engine/rotations.py: the BVH hierarchy, the per-frame rotation solve, the file
format, checked by our own forward kinematics and by bvhio reading the real files."""

from __future__ import annotations

import os

import numpy as np
import pytest

from bvh_motions import (bvh_positions, error_mm, facing_deg, to_contract, travel_and_turn, wild_motion,
                         yaw_matrices)
from engine.bvh import (AXES, FRAMES_FIELD_WIDTH, BvhAppender, bvh_bytes, check_motion, frame_values, make_layout,
                        write_bvh)
from engine.contract import FRAME_PERIOD_S, JOINTS
from engine.errors import UsageError
from engine.rotations import LINKS, euler_zxy_degrees, matrices_zxy, pose_from_directions, t_pose_directions
from engine.skeleton import INDEX, PARENTS, REST_POSE_WORLD_M, joint_bone_lengths
from peers import need_module

LENGTHS = joint_bone_lengths(REST_POSE_WORLD_M)


def read_bvhio(path, n_frames: int | None = None):
    """bvhio's world positions of the contract joints: -> ((T, 22, 3) in file units, the container)."""
    bvhio = need_module("bvhio", "pip install -e '.[dev]'")
    container = bvhio.readAsBvh(str(path))
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    n = container.FrameCount if n_frames is None else n_frames
    out = np.empty((n, len(JOINTS), 3))
    for f in range(n):
        root.loadPose(f)
        for i, name in enumerate(JOINTS):
            out[f, i] = tuple(joints[name].PositionWorld)
    return out, container


@pytest.mark.parametrize("up", ["y", "z"])
@pytest.mark.parametrize("units", ["cm", "m", "mm"])
def test_the_channels_put_every_joint_back_where_it_was(up, units):
    # every bone moving on its own, travelling and turning: one rotation per bone reproduces it
    m = travel_and_turn(wild_motion(300))
    layout = make_layout(LENGTHS, units, up)
    values = frame_values(m, layout)
    assert values.shape == (300, layout.n_channels) and np.isfinite(values).all()
    rms, worst = error_mm(bvh_positions(values, layout), m)
    assert worst < 1e-6


def test_bvhio_reads_the_positions_names_channels_frame_time_and_bone_lengths(tmp_path):
    m = travel_and_turn(wild_motion(240, seed=1))
    path = write_bvh(tmp_path / "m.bvh", m, LENGTHS)
    read, container = read_bvhio(path)
    rms, worst = error_mm(to_contract(read), m)
    assert rms < 0.01 and worst < 0.02  # the file's decimals: micrometres
    assert container.FrameCount == 240 and abs(container.FrameTime - FRAME_PERIOD_S) < 1e-6
    text = open(path).read()
    assert "ROOT root" in text and all(f"JOINT {n}" in text for n in JOINTS if n != "root")
    assert text.count("CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation") == 1
    assert text.count("CHANNELS 3 Zrotation Xrotation Yrotation") == len(JOINTS) - 1 + len(LINKS)
    assert text.count("End Site") == 5  # head, hands, toes
    # bone lengths of the file's rest pose (bvhio's, at no frame) are the skeleton's
    bvhio = need_module("bvhio", "")
    rest = bvhio.readAsHierarchy(str(path), loadKeyFrames=False)
    at = {j.Name: np.array(tuple(j.PositionWorld)) for j, _, _ in rest.layout()}
    for j, p in enumerate(PARENTS):
        if p >= 0:
            assert abs(np.linalg.norm(at[JOINTS[j]] - at[JOINTS[p]]) / 100 - LENGTHS[j]) < 1e-6  # 1 um: the file's decimals


def test_the_rest_pose_is_a_t_pose_with_no_rotation():
    rest = pose_from_directions(t_pose_directions(), LENGTHS) + REST_POSE_WORLD_M[INDEX["root"]]
    values = frame_values(rest[None], make_layout(LENGTHS))
    assert np.abs(values[:, 3:]).max() < 1e-9  # every angle zero in the rest pose
    assert np.allclose(rest[INDEX["l_hand"], 2], rest[INDEX["l_shoulder"], 2])  # arms out level


def test_turning_the_whole_body_turns_only_the_root():
    # the spine, head and hands take their twist from the body, not from the world: a dancer that
    # spins on the spot has the same joint angles, and only the root's rotation changes
    m = wild_motion(200, seed=2)
    root = m[:, INDEX["root"]][:, None]
    spun = np.einsum("tij,tkj->tki", yaw_matrices(np.linspace(0, 6 * np.pi, 200)), m - root) + root
    layout = make_layout(LENGTHS)
    a, b = frame_values(m, layout), frame_values(spun, layout)
    assert np.abs(a[:, 6:] - b[:, 6:]).max() < 1e-6
    assert np.abs(a[:, 3:6] - b[:, 3:6]).max() > 10  # the root did turn


def test_twist_is_smooth_frame_to_frame():
    # a smooth motion gives smooth rotations: no joint turns by more than a few degrees between
    # frames (an unstable twist reference would flip the hands or the head half a turn)
    layout = make_layout(LENGTHS)
    motion = wild_motion(600, seed=3, wobble_m=0.01)  # bones turn up to ~12 degrees a frame
    rot = matrices_zxy(frame_values(motion, layout)[:, 3:].reshape(600, -1, 3))
    step = np.einsum("tkij,tkij->tk", rot[1:], rot[:-1])  # trace(R1^T R0) = 1 + 2 cos(angle)
    angle = np.degrees(np.arccos(np.clip((step - 1) / 2, -1, 1)))
    assert angle.max() < 20  # (reference frames from bend planes flipped 175 degrees here)


def test_facing_and_travel_are_the_roots():
    m = travel_and_turn(wild_motion(600, seed=4))
    layout = make_layout(LENGTHS)
    back = bvh_positions(frame_values(m, layout), layout)
    assert np.allclose(back[:, INDEX["root"]], m[:, INDEX["root"]], atol=1e-9)
    turn = np.unwrap(np.radians(facing_deg(back)))
    assert np.degrees(turn[-1] - turn[0]) > 300  # 20 s of a 20 s turn: (almost) the full circle


def test_zero_length_bones_give_finite_angles_and_exact_positions():
    lengths = LENGTHS.copy()
    for name in ("t10", "l_toe", "r_hand", "l_hip"):
        lengths[INDEX[name]] = 0.0
    m = wild_motion(120, seed=5, lengths=lengths)
    layout = make_layout(lengths)
    values = frame_values(m, layout)
    assert np.isfinite(values).all()
    assert error_mm(bvh_positions(values, layout), m)[1] < 1e-6
    text = bvh_bytes(m, layout).decode()
    assert "nan" not in text.lower()


def test_euler_zxy_round_trip_including_gimbal_lock():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-180, 180, (500, 3))
    angles[:50, 1] = 90.0  # x at +-90 degrees: z and y turn about the same axis
    angles[50:100, 1] = -90.0
    rot = matrices_zxy(angles)
    assert np.abs(matrices_zxy(euler_zxy_degrees(rot)) - rot).max() < 1e-9


@pytest.mark.parametrize("bad, problem", [
    (np.zeros((10, 21, 3)), "shape"), (np.zeros((0, 22, 3)), "no frames"), (np.zeros(5), "shape")])
def test_unusable_motions_are_one_line_errors_naming_the_file(bad, problem):
    with pytest.raises(UsageError, match=f"take.npy: .*{problem}"):
        check_motion(bad, "take.npy")


def test_nan_frames_are_refused_and_nothing_is_written(tmp_path):
    m = wild_motion(30)
    m[7, 3, 1] = np.nan
    out = tmp_path / "x.bvh"
    with pytest.raises(UsageError, match=r"x.bvh: 1 frame\(s\) hold NaN.*frame 7"):
        write_bvh(out, m, LENGTHS)
    assert os.listdir(tmp_path) == []


def test_an_unwritable_folder_is_a_usage_error_and_leaves_nothing(tmp_path):
    with pytest.raises(UsageError, match="no_such_dir/x.bvh: cannot write"):
        write_bvh(tmp_path / "no_such_dir" / "x.bvh", wild_motion(10), LENGTHS)
    assert os.listdir(tmp_path) == []


def test_the_appender_is_readable_at_every_flush_and_counts_only_whole_frames(tmp_path):
    m = wild_motion(90, seed=6)
    path = tmp_path / "live.bvh"
    rec = BvhAppender(path, LENGTHS)
    for i in range(45):
        rec.append(m[i].reshape(-1))
    rec.flush()
    for i in range(45, 60):  # appended, not flushed: a crash now loses them, not the file
        rec.append(m[i].reshape(-1))
    read, container = read_bvhio(path)
    assert container.FrameCount == 45
    assert error_mm(to_contract(read), m[:45])[1] < 0.02
    frame_lines = open(path).read().split("Frame Time:")[1].splitlines()[1:]
    assert len(frame_lines) == 45  # whole lines only: what Blender reads to the end of the file
    rec.close()
    read, container = read_bvhio(path)
    assert container.FrameCount == 60 and error_mm(to_contract(read), m[:60])[1] < 0.02
    assert f"Frames: {60:<{FRAMES_FIELD_WIDTH}d}\n" in open(path).read()


def test_units_scale_the_offsets_and_the_root_only():
    m = wild_motion(20, seed=7)
    cm, mm = frame_values(m, make_layout(LENGTHS, "cm")), frame_values(m, make_layout(LENGTHS, "mm"))
    assert np.allclose(mm[:, :3], cm[:, :3] * 10) and np.allclose(mm[:, 3:], cm[:, 3:])
    assert np.allclose(make_layout(LENGTHS, "mm").offsets, make_layout(LENGTHS, "cm").offsets * 10)


def test_y_up_is_the_contract_turned_not_mirrored():
    layout = make_layout(LENGTHS, "m", "y")
    r = frame_values(REST_POSE_WORLD_M[None], layout)[0, :3]
    assert np.allclose(r, [0, REST_POSE_WORLD_M[INDEX["root"], 2], 0])  # height on Y
    # the left hip (contract -X) is on the file's +X, the toes (contract +Y) point to +Z
    assert layout.offsets[layout.skeleton.names.index("l_hip")][0] > 0
    toe = layout.skeleton.names.index("l_toe")
    assert layout.offsets[toe][2] > 0
    assert np.isclose(np.linalg.det(AXES["y"]), 1.0)  # a rotation: the left side stays the left side
