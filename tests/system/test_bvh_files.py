"""`dancer generate --out X.bvh`, `dancer convert` and `dancer run --record X.bvh` as processes:
the files they write read back by bvhio (and soundfile for the WAV beside), bad input refused."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import soundfile

from bvh_motions import error_mm, facing_deg, travel_and_turn, wild_motion
from bvh_motions import bone_errors_m
from bvh_runs import bvhio_positions, dancer, generate_dance, record_take, write_song
from engine.contract import FPS, SAMPLE_RATE
from engine.model import DancerModel
from engine.skeleton import INDEX, REST_POSE_WORLD_M, joint_bone_lengths

pytestmark = pytest.mark.slow  # every test here, or the fixture they share, takes 5 s or more on 2 cores


@pytest.fixture(scope="module")
def generated(tmp_path_factory, random_model_path):
    """A 60 s dance generated twice from the same seed, as .bvh (with the song beside) and as .npy."""
    out = tmp_path_factory.mktemp("generated")
    song = generate_dance(out, random_model_path)
    return out, song, DancerModel(str(random_model_path)).bone_lengths


def test_generated_bvh_reads_back_as_the_dance_with_its_song(generated):
    out, song, lengths = generated
    motion = np.load(out / "dance.npy")
    read, container = bvhio_positions(out / "dance.bvh")
    assert container.FrameCount == len(motion) == int(len(song) * FPS // SAMPLE_RATE)
    rms, worst = error_mm(read, motion)
    assert rms < 1.0 and worst < 2.0
    print(f"bvhio round trip over {len(motion)} frames: RMS {rms:.5f} mm, max {worst:.5f} mm")
    assert bone_errors_m(read[0], lengths).max() < 1e-4  # the model's skeleton, within 0.1 mm
    wav, rate = soundfile.read(out / "dance.wav")
    assert rate == SAMPLE_RATE and np.array_equal(wav, soundfile.read(out / "song.wav")[0])  # from sample 0
    assert (out / "dance.features.npy").exists()


def test_convert_keeps_the_travel_the_facing_and_writes_the_song_from_frame_0(tmp_path):
    motion = travel_and_turn(wild_motion(20 * FPS, seed=8))
    np.save(tmp_path / "travel.npy", motion.astype(np.float32))
    song = write_song(tmp_path / "song.flac", seconds=20.0)
    proc = dancer("convert", tmp_path / "travel.npy", "--out", tmp_path / "travel.bvh", "--audio", tmp_path / "song.flac")
    assert proc.returncode == 0, proc.stderr
    read, container = bvhio_positions(tmp_path / "travel.bvh")
    rms, worst = error_mm(read, motion.astype(np.float32))
    assert rms < 1.0 and worst < 2.0
    root = read[:, INDEX["root"]]
    assert np.ptp(root[:, 0]) > 2.5 and np.ptp(root[:, 1]) > 2.5  # round a 1.5 m circle
    turned = np.degrees(np.unwrap(np.radians(facing_deg(read))))
    assert turned[-1] - turned[0] > 300
    assert bone_errors_m(read[0], joint_bone_lengths(REST_POSE_WORLD_M)).max() < 1e-4
    wav, rate = soundfile.read(tmp_path / "travel.wav")
    assert rate == SAMPLE_RATE and len(wav) == len(song)
    assert np.abs(wav - song).max() <= 1.0 / 32768 + 1e-9  # the FLAC's samples, as 16-bit PCM from sample 0


def _bad_npy(folder, kind: str):
    path = folder / f"{kind}.npy"
    if kind == "wrong_shape":
        np.save(path, np.zeros((30, 21, 3), np.float32))
    elif kind == "nan_frames":
        m = wild_motion(30).astype(np.float32)
        m[12, 4] = np.nan
        np.save(path, m)
    elif kind == "not_an_array":
        path.write_text("x,y,z\n")
    return path


@pytest.mark.parametrize("kind, problem", [
    ("wrong_shape", "got shape (30, 21, 3)"), ("nan_frames", "hold NaN"), ("not_an_array", "not a readable"),
    ("missing", "no such file"), ("unwritable", "cannot write")])
def test_convert_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, kind, problem):
    src = tmp_path / "in"
    src.mkdir()
    if kind == "unwritable":
        motion = src / "ok.npy"
        np.save(motion, wild_motion(30).astype(np.float32))
        out = tmp_path / "no_such_folder" / "x.bvh"
        named = str(out)
    else:
        motion = _bad_npy(src, kind) if kind != "missing" else src / "missing.npy"
        out = tmp_path / "x.bvh"
        named = str(motion)
    before = set(os.listdir(tmp_path)) | set(os.listdir(src))
    proc = dancer("convert", motion, "--out", out)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dancer convert: error: ") and named in lines[0] and problem in lines[0]
    assert set(os.listdir(tmp_path)) | set(os.listdir(src)) == before  # nothing half-written


def test_generate_to_an_unwritable_bvh_fails_before_stepping(tmp_path, random_model_path):
    write_song(tmp_path / "song.wav", seconds=2.0)
    out = tmp_path / "missing" / "dance.bvh"
    proc = dancer("generate", "--model", random_model_path, "--audio", tmp_path / "song.wav", "--out", out)
    assert proc.returncode == 2 and str(out) in proc.stderr and "cannot write" in proc.stderr
    assert sorted(os.listdir(tmp_path)) == ["song.wav"]


def test_a_recording_killed_with_sigkill_reads_back_whole(random_model_path, tmp_path):
    # nothing can be flushed at SIGKILL: the file holds the frames of its last count update (at most
    # a second behind), whole, and the WAV beside it the audio up to its last update
    take, stderr, _ = record_take(random_model_path, tmp_path, "noise", 45, signal.SIGKILL)
    read, container = bvhio_positions(take)
    frame_lines = take.read_text().split("Frame Time:")[1].splitlines()[1:]
    assert container.FrameCount >= 45 and len(frame_lines) == container.FrameCount, stderr
    assert all(len(line.split()) == 3 + 3 * 26 for line in frame_lines)
    assert np.isfinite(read).all() and np.abs(np.diff(read, axis=0)).max() > 0
    wav, rate = soundfile.read(tmp_path / "take.wav")
    assert rate == SAMPLE_RATE and abs(len(wav) / rate - container.FrameCount / FPS) <= 1.0 + 1 / FPS
    assert len(np.load(tmp_path / "take.features.npy")) >= 45 - FPS
    print(f"SIGKILL: {container.FrameCount} whole frames read back, WAV {len(wav) / rate:.2f} s")


def test_a_recording_stopped_with_sigterm_has_the_heard_audio_from_frame_0(random_model_path, tmp_path):
    write_song(tmp_path / "song.wav", seconds=6.0)
    song = soundfile.read(tmp_path / "song.wav", dtype="int16")[0]  # what the engine hears, as in the file
    take, stderr, rc = record_take(random_model_path, tmp_path, tmp_path / "song.wav", 60, signal.SIGTERM)
    assert rc == 0, stderr
    stop = [line for line in stderr.splitlines() if line.startswith("event=stop")][-1]
    frames = int(stop.split("frame=")[1].split()[0])
    read, container = bvhio_positions(take)
    assert container.FrameCount == frames
    wav = np.frombuffer((tmp_path / "take.wav").read_bytes()[44:], "<i2")
    assert np.array_equal(wav, song[:len(wav)])  # the song from its first sample: frame 0 is t = 0
    # the audio heard up to the last frame: frame k reads the song up to k / FPS s
    assert abs(len(wav) - round((frames - 1) * SAMPLE_RATE / FPS)) <= SAMPLE_RATE // FPS
