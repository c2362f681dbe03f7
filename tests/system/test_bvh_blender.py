"""Blender's own BVH importer (Debian's blender, headless) reads what dancer writes: the joints'
positions, the frame rate, the length, the skeleton, a travelling and turning root, a recording
cut off by SIGKILL. Locally a missing blender skips these tests; with CI=true it fails them
(tests/peers.py)."""

from __future__ import annotations

import signal
import subprocess

import numpy as np
import pytest

from bvh_motions import bone_errors_m, error_mm, facing_deg, travel_and_turn, wild_motion
from bvh_runs import blender_read, bvhio_positions, dancer, generate_dance, record_take
from engine.contract import FPS, SAMPLE_RATE
from engine.model import DancerModel
from engine.skeleton import INDEX

pytestmark = pytest.mark.slow  # every test here, or the fixture they share, takes 5 s or more on 2 cores

FPS_TOLERANCE = 1e-3  # Blender keeps 1 / Frame Time: 30.00003 for "0.0333333"


def test_blender_reads_a_60_s_generated_dance_frame_for_frame(tmp_path, random_model_path):
    song = generate_dance(tmp_path, random_model_path)
    motion = np.load(tmp_path / "dance.npy")
    seen = blender_read(tmp_path / "dance.bvh", tmp_path)
    assert abs(seen["fps"] - FPS) < FPS_TOLERANCE
    assert seen["action_range"] == [1.0, float(len(motion))] and len(motion) == int(len(song) * FPS // SAMPLE_RATE)
    rms, worst = error_mm(seen["joints"], motion)
    print(f"Blender round trip over {len(motion)} frames: RMS {rms:.5f} mm, max {worst:.5f} mm; "
          f"bone lengths off by at most {bone_errors_m(seen['rest'], DancerModel(str(random_model_path)).bone_lengths).max() * 1e3:.6f} mm")
    assert rms < 1.0 and worst < 2.0
    assert bone_errors_m(seen["rest"], DancerModel(str(random_model_path)).bone_lengths).max() < 1e-4


def test_blender_keeps_the_roots_travel_and_facing(tmp_path):
    motion = travel_and_turn(wild_motion(20 * FPS, seed=9)).astype(np.float32)
    np.save(tmp_path / "travel.npy", motion)
    assert dancer("convert", tmp_path / "travel.npy", "--out", tmp_path / "travel.bvh").returncode == 0
    seen = blender_read(tmp_path / "travel.bvh", tmp_path)
    rms, worst = error_mm(seen["joints"], motion)
    assert rms < 1.0 and worst < 2.0
    root = seen["joints"][:, INDEX["root"]]
    assert np.abs(root - motion[:, INDEX["root"]]).max() < 1e-4 and np.ptp(root[:, 0]) > 2.5
    assert np.abs(np.unwrap(np.radians(facing_deg(seen["joints"]))) - np.unwrap(np.radians(facing_deg(motion)))).max() < 1e-3


def test_blender_reads_a_recording_cut_off_by_sigkill(tmp_path, random_model_path):
    take, stderr, _ = record_take(random_model_path, tmp_path, "noise", 45, signal.SIGKILL)
    read, container = bvhio_positions(take)
    seen = blender_read(take, tmp_path)
    assert seen["action_range"] == [1.0, float(container.FrameCount)], stderr
    assert error_mm(seen["joints"], read)[1] < 0.01


def test_the_readme_picture_script_renders_the_imported_armature(tmp_path):
    # scripts/bvh_picture.py made docs/img/blender-bvh.png; run it on a short dance
    import matplotlib.image

    from bvh_runs import BLENDER_TIMEOUT_S
    from cli_helpers import ROOT
    from peers import need_program
    blender = need_program("blender", "blender")
    np.save(tmp_path / "m.npy", wild_motion(30, seed=10).astype(np.float32))
    assert dancer("convert", tmp_path / "m.npy", "--out", tmp_path / "m.bvh").returncode == 0
    png = tmp_path / "m.png"
    proc = subprocess.run([blender, "-b", "--factory-startup", "--python", str(ROOT / "scripts/bvh_picture.py"), "--",
                           str(tmp_path / "m.bvh"), str(png), "10"], capture_output=True, text=True, timeout=BLENDER_TIMEOUT_S)
    assert proc.returncode == 0 and png.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    image = matplotlib.image.imread(str(png))
    assert image.shape[:2] == (540, 720) and image[..., :3].std() > 0.05  # a figure on a backdrop, not blank
    assert "rendered frame 10 of 1..30 at 30.000 fps" in proc.stdout
