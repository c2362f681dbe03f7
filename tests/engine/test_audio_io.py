"""Audio files in and out, and the `dancer features` command through the real CLI."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from engine.audio_io import load_audio, write_wav
from engine.errors import UsageError
from project_files import ROOT

DANCER = str(ROOT / ".venv" / "bin" / "dancer")


def test_wav_round_trip_keeps_shape_rate_and_values(tmp_path):
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (4800, 2))
    write_wav(tmp_path / "a.wav", x, 48_000)
    a, sr = load_audio(tmp_path / "a.wav")
    assert sr == 48_000 and a.shape == (4800, 2) and a.dtype == np.float64
    assert np.max(np.abs(a - x)) <= 1 / 32768 + 1e-12  # PCM_16 quantisation
    write_wav(tmp_path / "m.wav", x[:, 0], 44_100, subtype="FLOAT")
    m, _ = load_audio(tmp_path / "m.wav")
    assert m.shape == (4800,) and np.max(np.abs(m - x[:, 0])) < 1e-7


@pytest.mark.parametrize("kind", ["missing", "text", "empty", "zero_frames"])
def test_unusable_files_raise_a_usage_error_naming_the_file(tmp_path, kind):
    path = tmp_path / f"{kind}.wav"
    if kind == "text":
        path.write_text("not audio at all\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "zero_frames":
        write_wav(path, np.zeros(1), 44_100)
        import soundfile

        soundfile.write(path, np.zeros((0, 1)), 44_100)
    with pytest.raises(UsageError) as err:
        load_audio(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def run_cli(*args):
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache")))
    return subprocess.run([DANCER, "features", *map(str, args)], capture_output=True, text=True, env=env, timeout=120)


def test_cli_writes_npy_and_csv(tmp_path):
    x = 0.3 * np.sin(2 * np.pi * 440 * np.arange(3 * 44_100) / 44_100)
    write_wav(tmp_path / "s.wav", x, 44_100)
    r = run_cli(tmp_path / "s.wav", "--out", tmp_path / "f.npy")
    assert r.returncode == 0, r.stderr
    f = np.load(tmp_path / "f.npy")
    assert f.shape == (3 * 44_100 // 1470, 3) and f.dtype == np.float64
    r = run_cli(tmp_path / "s.wav", "--out", tmp_path / "f.csv")
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "f.csv").read_text().splitlines()
    assert lines[0] == "pulse_clarity,flux_low,flux_high"
    np.testing.assert_allclose(np.loadtxt(tmp_path / "f.csv", delimiter=",", skiprows=1), f, rtol=1e-15)


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path):
    (tmp_path / "text.wav").write_text("hello\n")
    (tmp_path / "empty.wav").write_bytes(b"")
    write_wav(tmp_path / "ok.wav", np.zeros(2000), 44_100)
    cases = [
        (tmp_path / "text.wav", tmp_path / "o.npy"),
        (tmp_path / "empty.wav", tmp_path / "o.npy"),
        (tmp_path / "missing.wav", tmp_path / "o.npy"),
        (tmp_path / "ok.wav", tmp_path / "o.txt"),
    ]
    for audio, out in cases:
        r = run_cli(audio, "--out", out)
        assert r.returncode == 2, (audio, out, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("dancer features: error:"), r.stderr
        assert not os.path.exists(out)


@pytest.mark.slow
def test_cli_beat_writes_five_features_equal_to_extract(tmp_path):
    from engine.features import extract

    t = np.arange(6 * 48_000) / 48_000
    x = np.where((t % 0.5) < 0.005, 0.5 * np.sin(2 * np.pi * 2000 * t), 0.0)  # 120 BPM clicks at 48 kHz
    write_wav(tmp_path / "c.wav", x, 48_000, subtype="FLOAT")
    r = run_cli(tmp_path / "c.wav", "--out", tmp_path / "f.npy", "--beat")
    assert r.returncode == 0, r.stderr
    f = np.load(tmp_path / "f.npy")
    assert f.shape[1] == 5 and "x 5 features" in r.stdout
    assert np.array_equal(f, extract(load_audio(tmp_path / "c.wav")[0], 48_000, beat=True))
    r = run_cli(tmp_path / "c.wav", "--out", tmp_path / "f.csv", "--beat")
    assert (tmp_path / "f.csv").read_text().splitlines()[0] == "pulse_clarity,flux_low,flux_high,beat_sin,beat_cos"
    r = run_cli(tmp_path / "c.wav", "--out", tmp_path / "all.csv", "--beat", "--all")
    assert r.returncode == 0, r.stderr
    header = (tmp_path / "all.csv").read_text().splitlines()[0].split(",")
    assert {"beat_phase", "beat_bpm", "beat_confidence"} <= set(header)
    bpm = np.loadtxt(tmp_path / "all.csv", delimiter=",", skiprows=1)[-30:, header.index("beat_bpm")]
    assert np.all(np.abs(bpm / 120.0 - 1) <= 0.02)
