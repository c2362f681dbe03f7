"""`dancer generate` (offline, same step as the live engine) and `dancer demo`, as processes."""

from __future__ import annotations

import socket
import subprocess

import numpy as np
import pytest
import soundfile as sf

from engine.generate import generate
from engine.model import DancerModel
from cli_helpers import DANCER, ENV  # noqa: E402



def test_generate_writes_motion_and_features_equal_to_the_engine_path(random_model_path, tmp_path):
    sr = 48_000  # not 44.1 kHz: the features resample
    t = np.arange(int(2.5 * sr)) / sr
    audio = 0.3 * np.sin(2 * np.pi * 200 * t) * (np.sin(2 * np.pi * 2 * t) > 0.8)
    wav = tmp_path / "song.wav"
    sf.write(wav, audio, sr, subtype="FLOAT")
    out = tmp_path / "dance.npy"
    run = subprocess.run(DANCER + ["generate", "--model", str(random_model_path), "--audio", str(wav), "--out", str(out),
                                   "--seed", "5", "--sigma-temperature", "0.001"], env=ENV, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    motion = np.load(out)
    feats = np.load(tmp_path / "dance.features.npy")
    assert motion.shape == (75, 22, 3) and motion.dtype == np.float32 and feats.shape == (75, 3)
    assert np.isfinite(motion).all()
    want, want_feats = generate(DancerModel(random_model_path), sf.read(wav)[0], sr, seed=5, sigma_temperature=0.001)
    np.testing.assert_array_equal(motion, want)
    np.testing.assert_array_equal(feats, want_feats)
    bad = subprocess.run(DANCER + ["generate", "--model", str(random_model_path), "--audio", str(tmp_path / "no.wav"),
                                   "--out", str(out)], env=ENV, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_demo_dances_live_then_draws_the_pictures(random_model_path, tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.0)
    out = tmp_path / "demo-out"
    run = subprocess.run(DANCER + ["demo", "--model", str(random_model_path), "--seconds", "2", "--out", str(out),
                                   "--osc-out", f"127.0.0.1:{rx.getsockname()[1]}"], env=ENV, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    received = 0
    try:
        while True:
            if rx.recv(65536).startswith(b"#bundle"):
                received += 1
    except BlockingIOError:
        pass
    rx.close()
    assert 58 <= received <= 61  # 2 s at 30 Hz, live
    motion = np.load(out / "motion.npy")
    assert motion.shape == (received, 22, 3)
    from PIL import Image
    with Image.open(out / "dance.gif") as gif:
        # an animation (PIL merges identical consecutive frames, and the random model at sigma
        # temperature 1 often repeats its last good pose, so only "more than one frame" is certain)
        assert gif.n_frames >= 2
    with Image.open(out / "trajectories.png") as png:
        assert png.size[0] > 200
    last = run.stdout.strip().splitlines()[-1]
    assert "trajectories.png" in last and "dance.gif" in last and "oscdump" in last
