"""export/train/cli.py through the real `dancer train` command: checkpoints, resume, failure modes, DDP."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from engine import cli
from export.data.dataset import load_dataset
from project_files import ROOT
from tiny_dataset import FAST_TRAIN_ARGS, read_metrics as _metrics, train_run as _train, write_tiny_dataset

VENV_BIN = Path(sys.executable).parent
DANCER = str(VENV_BIN / "dancer")
# Small enough for a second per epoch on one core: 4 training recordings of 60 frames, windows of
# 20 frames every 5 -> 32 sequences, 4 batches of 8.


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = write_tiny_dataset(tmp_path_factory.mktemp("tiny"), frames=60)
    load_dataset(root)  # warm the feature cache, so subprocesses only read it
    return root


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)  # what export/onnx/export.py will do


def _run_cli(*args, env_extra=None):
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache")),
               OMP_NUM_THREADS="1", **(env_extra or {}))
    return subprocess.run(list(args), capture_output=True, text=True, env=env, timeout=120)


def test_checkpoint_holds_everything_to_resume_and_export(tiny, tmp_path):
    out = tmp_path / "run"
    assert _train(tiny, out, "--epochs", "2") == 0
    ckpt = _load(out / "best.pt")
    assert ckpt["config"]["hidden"] in ([256, 128, 64], (256, 128, 64)) and ckpt["config"]["preset"] == "small"
    assert ckpt["epoch"] >= 1 and ckpt["step"] == 4 * ckpt["epoch"]
    assert len(ckpt["pose_min"]) == len(ckpt["pose_max"]) == 66 and len(ckpt["feature_norm"]) == 3
    assert ckpt["features"] == ["pulse_clarity", "flux_low", "flux_high"]
    assert ckpt["fps"] == 30 and ckpt["sample_rate"] == 44100
    assert ckpt["dataset"]["id"] == "tiny" and ckpt["dataset"]["splits"]["test"] == ["r06"]
    ds = load_dataset(tiny)
    test_rec = ds.split("test")[0]
    assert ckpt["prime"]["source"] == "r06"  # a held-out test recording
    np.testing.assert_allclose(ckpt["prime"]["poses"], test_rec.motion[:300].reshape(-1, 66), rtol=0, atol=1e-7)
    np.testing.assert_allclose(ckpt["prime"]["features"], test_rec.features[:300])
    assert ckpt["args"]["preset"] == "small" and "optimizer" in ckpt and "model" in ckpt
    rows = _metrics(out)
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert float(ckpt["best_val_nll"]) == min(float(r["val_nll"]) for r in rows)
    assert all(np.isfinite(float(r["val_nll_shuffled_audio"])) for r in rows)
    assert (out / "learning_curve.png").stat().st_size > 1000
    # Training works: the validation NLL of epoch 2 beats epoch 1's on this easy data.
    assert float(rows[1]["val_nll"]) < float(rows[0]["val_nll"])


@pytest.mark.slow
def test_same_seed_same_run_and_resume_continues_exactly(tiny, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert _train(tiny, straight, "--epochs", "3") == 0
    assert _train(tiny, split, "--epochs", "1") == 0
    assert _load(split / "last.pt")["step"] == 4
    assert _train(tiny, split, "--epochs", "3", "--resume") == 0
    a, b = _load(straight / "last.pt"), _load(split / "last.pt")
    assert a["step"] == b["step"] == 12 and a["epoch"] == b["epoch"] == 3
    for name, tensor in a["model"].items():  # bit for bit: same batches, same pose noise
        assert torch.equal(tensor, b["model"][name]), name
    assert [r["val_nll"] for r in _metrics(straight)] == [r["val_nll"] for r in _metrics(split)]


def test_non_finite_loss_stops_cleanly_and_keeps_the_last_good_checkpoint(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    assert _train(tiny, out, "--epochs", "1") == 0
    before = _load(out / "last.pt")
    capsys.readouterr()
    # Adam's first step moves every weight by ~lr: at 1e20 the next loss overflows float32.
    assert _train(tiny, out, "--epochs", "3", "--resume", "--lr", "1e20") == 1
    err = capsys.readouterr().err
    message = [line for line in err.replace("\r", "\n").splitlines() if "error" in line]
    assert len(message) == 1 and "non-finite loss" in message[0]
    after = _load(out / "last.pt")
    assert after["epoch"] == before["epoch"] and after["step"] == before["step"]
    assert all(torch.isfinite(t).all() for t in after["model"].values())
    assert len(_metrics(out)) == 1


def test_max_minutes_ends_training_gracefully(tiny, tmp_path):
    out = tmp_path / "run"
    assert _train(tiny, out, "--epochs", "50", "--max-minutes", "0.0001") == 0
    assert len(_metrics(out)) == 1 and _load(out / "best.pt")["step"] == 1


@pytest.mark.parametrize("args, expect", [
    (["--data", "{tmp}", "--out", "{tmp}/run"], "manifest.json"),
    (["--data", "{tiny}", "--out", "{tmp}/run", "--preset", "huge"], "unknown preset 'huge'"),
    (["--data", "{tiny}", "--out", "{tmp}/run", "--resume"], "last.pt"),
])
@pytest.mark.slow
def test_bad_input_exits_2_with_one_line(tiny, tmp_path, args, expect):
    args = [a.format(tmp=tmp_path, tiny=tiny) for a in args]
    proc = _run_cli(DANCER, "train", *args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dancer train: error:") and expect in lines[0], proc.stderr


@pytest.mark.slow
def test_torchrun_two_processes_match_one(tiny, tmp_path):
    """DDP with 2 ranks x 4 sequences == 1 process x 8 sequences, up to float rounding.

    Both see the same global batches (DistributedSampler's permutation, rank r taking every 2nd
    window), and DDP averages the two half-batch gradients, which equals the full batch's gradient
    except for float32 summation order (~1e-7 relative; measured 5e-8 in the NLL after 8 Adam
    steps). 1e-5 relative leaves two orders of margin, while one different batch or a missing
    gradient average moves the NLL by whole nats (1e-2 relative or more). Pose noise and recovery
    windows are off: each process draws its own.
    """
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    common = ["--data", str(tiny), *FAST_TRAIN_ARGS, "--epochs", "2", "--pose-noise", "0", "--recovery", "0"]
    assert cli.main(["train", "--out", str(single), *common]) == 0
    proc = _run_cli(sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                    "-m", "engine.cli", "train", "--out", str(ddp), *common)
    assert proc.returncode == 0, "\n".join(line for line in proc.stderr.splitlines()  # the ranks' own errors come first
                                          if "batch/s" not in line and "rec/s" not in line)[:6000]
    assert "2 process(es)" in proc.stdout
    a, b = _metrics(single), _metrics(ddp)
    assert len(a) == len(b) == 2
    for ra, rb in zip(a, b):
        for key in ("train_nll", "val_nll", "val_nll_shuffled_audio"):
            np.testing.assert_allclose(float(rb[key]), float(ra[key]), rtol=1e-5, atol=0)
    assert _load(ddp / "last.pt")["step"] == _load(single / "last.pt")["step"] == 8


def test_lr_decay_sets_each_epochs_rate_and_resume_reproduces_it(tiny, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert _train(tiny, straight, "--epochs", "3", "--lr", "1e-3", "--lr-decay", "0.5") == 0
    assert _load(straight / "last.pt")["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-3 * 0.5 ** 2)
    assert _train(tiny, split, "--epochs", "1", "--lr", "1e-3", "--lr-decay", "0.5") == 0
    assert _train(tiny, split, "--epochs", "3", "--lr", "1e-3", "--lr-decay", "0.5", "--resume") == 0
    a, b = _load(straight / "last.pt")["model"], _load(split / "last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert _train(tiny, tmp_path / "bad", "--epochs", "1", "--lr-decay", "1.5") == 2
