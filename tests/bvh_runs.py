"""What the BVH system tests share: a 60 s song, `dancer generate` to .bvh and .npy, bvhio's and
Blender's reading of a BVH (the Blender script: tests/blender/read_bvh.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np

from bvh_motions import blender_to_file_axes, to_contract
from cli_helpers import DANCER, ENV, ROOT, free_port
from engine.contract import JOINTS
from peers import need_module, need_program

SONG_S = 60.0
BLENDER_TIMEOUT_S = 300


def write_song(path, seconds: float = SONG_S, seed: int = 0) -> np.ndarray:
    """The package's house_120 stimulus as a file (its format from the suffix): -> the samples."""
    import soundfile

    from engine.contract import SAMPLE_RATE
    from engine.music import make_stimulus
    audio = make_stimulus("house_120", seconds=seconds, seed=seed)
    soundfile.write(str(path), audio, SAMPLE_RATE)
    return audio


def dancer(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(DANCER + [str(a) for a in args], env=ENV, capture_output=True, text=True, timeout=timeout)


def generate_dance(folder, model_path) -> np.ndarray:
    """A SONG_S dance of model_path to folder/song.wav, generated twice from the same seed: as
    folder/dance.bvh (the song beside it as dance.wav) and folder/dance.npy. -> the song's samples."""
    song = write_song(folder / "song.wav")
    for name in ("dance.bvh", "dance.npy"):
        proc = dancer("generate", "--model", model_path, "--audio", folder / "song.wav", "--out", folder / name)
        assert proc.returncode == 0, proc.stderr
    return song


def bvhio_positions(path) -> tuple[np.ndarray, object]:
    """bvhio's world positions of the contract joints of a Y-up cm BVH -> ((T, 22, 3) metres, contract axes,
    bvhio's BvhContainer)."""
    bvhio = need_module("bvhio", "pip install -e '.[dev]'")
    container = bvhio.readAsBvh(str(path))
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    out = np.empty((container.FrameCount, len(JOINTS), 3))
    for f in range(container.FrameCount):
        root.loadPose(f)
        for i, name in enumerate(JOINTS):
            out[f, i] = tuple(joints[name].PositionWorld)
    return to_contract(out), container


def blender_read(bvh_path, tmp_path) -> dict:
    """Blender's own importer on a Y-up cm BVH: the script's JSON, plus "joints" (T, 22, 3) and
    "rest" (22, 3) metres in the contract's axes (the contract joints' bones)."""
    blender = need_program("blender", "blender")
    out = tmp_path / (bvh_path.stem + ".blender.json")
    proc = subprocess.run([blender, "-b", "--factory-startup", "--python", str(ROOT / "tests/blender/read_bvh.py"),
                           "--", str(bvh_path), str(out)], capture_output=True, text=True, timeout=BLENDER_TIMEOUT_S)
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    data = json.loads(out.read_text())
    idx = [data["names"].index(n) for n in JOINTS]
    data["joints"] = to_contract(blender_to_file_axes(np.array(data["heads"])[:, idx]))
    data["rest"] = to_contract(blender_to_file_axes(np.array([data["rest_heads"][n] for n in JOINTS])))
    return data


def record_take(model_path, folder, audio, until_frames: int, sig=signal.SIGKILL):
    """`dancer run --audio AUDIO --record folder/take.bvh`, sent sig once the file counts until_frames
    frames (and 0.4 s more, between count updates). -> (take path, stderr, return code)."""
    take = folder / "take.bvh"
    proc = subprocess.Popen(DANCER + ["run", "--model", str(model_path), "--audio", str(audio),
                                      "--osc-out", f"127.0.0.1:{free_port()}", "--osc-in", f"127.0.0.1:{free_port()}",
                                      "--sigma-temperature", "1e-4", "--record", str(take)],
                            env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            text = take.read_text() if take.exists() else ""
            if "Frames:" in text and int(text.split("Frames:")[1].split()[0]) >= until_frames:
                break
            time.sleep(0.1)
        time.sleep(0.4)
        proc.send_signal(sig)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    return take, proc.stderr.read(), proc.returncode
