"""`dancer train --free-run-stages N` (export/train/free_run_stages.py): after the teacher-forced run the
model is fine-tuned in stages, each from the last one's best, with the stage's free-run settings;
RUN/final.pt is the last one, and its card reproduces the one command that made it."""

from __future__ import annotations

import argparse

import pytest

torch = pytest.importorskip("torch")

from engine import cli  # noqa: E402
from export.train.free_run_stages import FINAL_NAME, STAGES, default_stages, run_minutes, stage_args, stage_minutes  # noqa: E402
from tiny_dataset import train_run, write_tiny_dataset  # noqa: E402


def _weights(path):
    return torch.load(path, weights_only=False)["model"]


@pytest.mark.slow
def test_the_stages_run_in_turn_each_from_the_last_and_final_is_the_last(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    run = tmp_path / "run"
    assert train_run(data, run, "--epochs", "1", "--free-run-stages", "2") == 0
    log = capsys.readouterr().out
    assert "then 2 free-run stage(s), 4 epochs in all" in log and f"{run / FINAL_NAME} is the model to export" in log
    first, second = (torch.load(run / "stages" / k / "best.pt", weights_only=False) for k in ("1", "2"))
    for k, ckpt, init in ((1, first, run / "best.pt"), (2, second, run / "stages" / "1" / "best.pt")):
        a = ckpt["args"]
        assert a["init"] == str(init) and a["stage"] == k and a["stage_count"] == 2
        assert a["free_run"] == 100.0 and a["stride"] == 60 and a["free_run_stages"] == 0
        kept = {key: v for key, v in STAGES[k - 1].items() if key not in ("seq_len", "free_run_minutes")}
        assert {key: a[key] for key in kept} == kept
        assert a["seq_len"] == 20  # 120-frame recordings: too short for the stage's windows, the run's kept
        assert a["free_run_minutes"] > 0  # and the free runs drawn from the pool
        assert a["stage_of"]["free_run_stages"] == 2 and a["stage_of"]["stride"] == 5  # the command that ran it
    assert (run / FINAL_NAME).read_bytes() == (run / "stages" / "2" / "best.pt").read_bytes()
    main, one = _weights(run / "best.pt"), _weights(run / "stages" / "1" / "best.pt")
    assert any(not torch.equal(main[k], one[k]) for k in main)  # the stage trained on from the run's best

    out = tmp_path / "m.onnx"
    assert cli.main(["export", str(run / FINAL_NAME), "--out", str(out)]) == 0
    card = out.with_suffix(".md").read_text()
    reproduce = card[card.index("## Reproduce"):]
    assert "--free-run-stages 2" in reproduce and "--stride 5" in reproduce and "--init " not in reproduce
    assert f"dancer export runs/m/{FINAL_NAME} --out" in reproduce and "free-run stage 2's best" in reproduce


def test_by_default_the_stages_finish_a_residual_run_in_one_process_only():
    def ns(**kw):
        return argparse.Namespace(**{"free_run_stages": None, "free_run": 0.0, **kw})

    assert default_stages(ns(), velocity_head=False, world=1) == len(STAGES)
    assert default_stages(ns(), velocity_head=True, world=1) == 0  # the real-dance head: measured without them
    assert default_stages(ns(free_run=5.0), velocity_head=False, world=1) == 0  # the run sets its own free run
    assert default_stages(ns(), velocity_head=False, world=2) == 0  # torchrun: the free run needs one process
    assert default_stages(ns(free_run_stages=1), velocity_head=True, world=1) == 1  # asked for: given


@pytest.mark.slow
def test_epochs_0_runs_the_stages_alone_on_the_init_model(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "base", "--epochs", "1") == 0  # a model trained before, no stages
    run = tmp_path / "run"
    assert train_run(data, run, "--init", str(tmp_path / "base" / "best.pt"), "--epochs", "0",
                     "--free-run-stages", "1", "--max-minutes", "5") == 0
    stage = torch.load(run / "stages" / "1" / "best.pt", weights_only=False)
    assert stage["args"]["init"] == str(tmp_path / "base" / "best.pt") and not (run / "best.pt").exists()
    assert stage["args"]["max_minutes"] == pytest.approx(5.0)  # alone, the stage has the whole budget
    assert (run / FINAL_NAME).read_bytes() == (run / "stages" / "1" / "best.pt").read_bytes()
    capsys.readouterr()
    assert train_run(data, tmp_path / "bad", "--epochs", "0") == 2  # no model to run the stages on
    assert "--epochs must be at least 1 (0 only with --init" in capsys.readouterr().err


def test_bad_stage_counts_are_refused(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "d", frames=120)
    assert train_run(data, tmp_path / "bad", "--epochs", "1", "--free-run-stages", str(len(STAGES) + 1)) == 2
    assert f"--free-run-stages must be 0 to {len(STAGES)}" in capsys.readouterr().err


def test_max_minutes_bounds_the_whole_command_the_stages_sharing_by_epochs(tmp_path):
    n = len(STAGES)
    teacher = run_minutes(60.0, n)
    shares = [stage_minutes(60.0, k, n) for k in range(1, n + 1)]
    assert 0 < teacher < 60 and teacher + sum(shares) == pytest.approx(60.0)
    epochs = [s["epochs"] for s in STAGES]
    assert shares[0] / shares[1] == pytest.approx(epochs[0] / epochs[1])
    assert run_minutes(60.0, 0) == 60.0  # no stages: the run has it all
    assert run_minutes(None, n) == float("inf") and stage_minutes(None, 1, n) is None
    args = argparse.Namespace(out=str(tmp_path), max_minutes=60.0, free_run_stages=None, free_run=0.0, epochs=30)
    assert stage_args(args, 2, n, tmp_path / "best.pt", 1800).max_minutes == pytest.approx(shares[1])


def test_long_recordings_get_the_stages_windows_short_ones_the_pool(tmp_path):
    args = argparse.Namespace(out=str(tmp_path), max_minutes=None, free_run_stages=None, free_run=0.0, epochs=30,
                              seq_len=300)
    long = stage_args(args, 2, len(STAGES), tmp_path / "best.pt", 1800)  # 60 s recordings: 40 s windows fit
    assert long.seq_len == 1200 and long.free_run_minutes == 0 and long.free_run_lead == 900
    short = stage_args(args, 2, len(STAGES), tmp_path / "best.pt", 900)  # 30 s: they do not
    assert short.seq_len == 300 and short.free_run_minutes * 60 * 30 == pytest.approx(900 + 150)
    pool = stage_args(args, 3, len(STAGES), tmp_path / "best.pt", 1800)
    assert pool.free_run_minutes == 10.0 and pool.free_run_hear == 0.0
    assert stage_args(args, 4, len(STAGES), tmp_path / "best.pt", 1800).free_run_hear > 0
