"""The recipe on real dance: the Bandai Namco BVH (63 s, one dancer; read from beside the repository,
skipped where it is absent) cut by time into six 10.5 s recordings with synthetic songs, four to
train, one to validate, one held out. Real motion capture at 30 Hz is smooth, so constant-velocity
extrapolation is the baseline to beat (docs/datasets.md): the velocity head must beat it on the
held-out part; the residual head, trained the same way, does not (measured: -182 against -229
nats/frame), which is what makes this test able to fail. Free-running, the velocity model is not
told its previous pose (--velocity-dropout's default), and must dance near the recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from engine import cli
from engine.audio_io import write_wav
from engine.contract import SAMPLE_RATE
from engine.music import make_stimulus
from export.data.readers import load_motion
from motion_files import BANDAI

PIECE_FRAMES = 315  # 10.5 s at 30 fps
SONGS = ("house_120", "funk_100", "breakbeat_140", "slow_75", "house_120", "funk_100")
SPLITS = ("train", "train", "train", "train", "val", "test")

pytestmark = pytest.mark.skipif(not BANDAI.is_file(), reason="the Bandai BVH is not beside the repository")


@pytest.fixture(scope="module")
def bandai_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("bandai")
    motion = load_motion(BANDAI, layout="bandai")
    for i, (song, split) in enumerate(zip(SONGS, SPLITS)):
        np.save(root / f"b{i}.npy", motion[i * PIECE_FRAMES:(i + 1) * PIECE_FRAMES])
        write_wav(root / f"s{i}.wav", make_stimulus(song, seconds=PIECE_FRAMES / 30, seed=i), SAMPLE_RATE)
        assert cli.main(["dataset", "add", str(root / "ds"), str(root / f"b{i}.npy"), "--audio",
                         str(root / f"s{i}.wav"), "--split", split, "--stimulus", song, "--dancer", "bandai"]) == 0
    return root


@pytest.mark.slow
def test_velocity_head_beats_constant_velocity_on_held_out_real_dance(bandai_set):
    run, model, report = bandai_set / "run", bandai_set / "vel.onnx", bandai_set / "report"
    assert cli.main(["train", "--data", str(bandai_set / "ds"), "--out", str(run), "--seq-len", "100",
                     "--stride", "5", "--epochs", "6", "--head", "velocity"]) == 0
    assert cli.main(["export", str(run / "best.pt"), "--out", str(model), "--no-card"]) == 0
    assert cli.main(["evaluate", "--model", str(model), "--data", str(bandai_set / "ds"), "--out", str(report),
                     "--seeds", "1", "--stability-seconds", "0", "--seconds", "10"]) == 0
    result = json.loads((report / "report.json").read_text())
    nll = result["conditions"]["own"]["follow"]["nll"]["mean"]
    cv = result["baselines"]["constant_velocity"]["nll"]["mean"]
    assert nll < cv - 5, (nll, cv)
    # and it dances: no collapsed frame, and its motion near the recordings' (free-running told its
    # previous pose, the same model was at 100-230x; without --velocity-dropout's blind runs, measured)
    assert result["headline"]["own"]["collapsed_fraction"] <= 0.01
    assert result["headline"]["own"]["fid_k_ratio"] < 20
