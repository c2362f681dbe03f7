"""The dataset importer (export/data/readers.py) reads the BVH dancer writes: a converted dance is a
dataset recording again (root-centred, as the importer's contract says)."""

from __future__ import annotations

from bvh_motions import error_mm, travel_and_turn, wild_motion
from engine.bvh import write_bvh
from engine.skeleton import REST_POSE_WORLD_M, joint_bone_lengths, root_centre
from export.data.readers import load_motion


def test_the_importer_reads_our_bvh_back(tmp_path):
    motion = travel_and_turn(wild_motion(90, seed=11))
    write_bvh(tmp_path / "x.bvh", motion, joint_bone_lengths(REST_POSE_WORLD_M))
    rms, worst = error_mm(load_motion(tmp_path / "x.bvh"), root_centre(motion))
    assert worst < 0.01  # float32 and the file's decimals
