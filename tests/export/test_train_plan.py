"""`dancer train` says what it will do (export/train/plan.py): the plan of the teacher-forced run and
each free-run stage with its epochs, printed with an estimate of the whole time before the first
update; the stages announced are the stages run; timing the updates leaves the run unchanged."""

from __future__ import annotations

import argparse
import csv
import math
import re

import pytest

torch = pytest.importorskip("torch")

from engine import cli  # noqa: E402
from export.train import loop as train_loop  # noqa: E402
from export.data.dataset import SequenceDataset, fit_norms, load_dataset  # noqa: E402
from export.train.free_run_stages import STAGES  # noqa: E402
from export.train.plan import OverallProgress, Timings, make_plan, windows_in  # noqa: E402
from tiny_dataset import train_run, write_tiny_dataset  # noqa: E402

PHASE_LINE = re.compile(r"^  (teacher-forced|free-run stage (\d+) of (\d+)): "
                        r"(\d+) epoch\(s\) of (\d+) updates, .*; ~(.+)$")
TOTAL_LINE = re.compile(r"^  in all ~(.+?) on this machine: an estimate")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = write_tiny_dataset(tmp_path_factory.mktemp("tiny"), frames=120)
    load_dataset(root)  # the feature cache, once
    return root


def _phases(log: str) -> dict[str, tuple[int, int]]:
    """The printed plan -> {phase name: (epochs, updates per epoch)}."""
    found = {}
    for line in log.splitlines():
        m = PHASE_LINE.match(line)
        if m:
            found[m.group(1)] = (int(m.group(4)), int(m.group(5)))
    return found


def _epochs_run(folder) -> int:
    with (folder / "metrics.csv").open() as f:
        return len(list(csv.DictReader(f)))


@pytest.mark.slow
def test_the_plan_comes_before_the_first_update_and_names_the_stages_that_then_run(tiny, tmp_path, capsys,
                                                                                monkeypatch):
    seen_before_first_epoch = []
    real_epoch = train_loop.train_epoch

    def first_epoch_sees_the_plan(*a, **k):
        if not seen_before_first_epoch:
            seen_before_first_epoch.append(capsys.readouterr().out)
        return real_epoch(*a, **k)

    monkeypatch.setattr(train_loop, "train_epoch", first_epoch_sees_the_plan)
    run = tmp_path / "run"
    assert train_run(tiny, run, "--epochs", "1", "--free-run-stages", "2") == 0
    before = seen_before_first_epoch[0]
    assert any(TOTAL_LINE.match(line) for line in before.splitlines()), before  # the estimate, before any update
    phases = _phases(before)
    assert list(phases) == ["teacher-forced", "free-run stage 1 of 2", "free-run stage 2 of 2"]
    assert phases["teacher-forced"][0] == 1 == _epochs_run(run)
    for k in (1, 2):  # each announced stage ran, with the epochs announced
        assert phases[f"free-run stage {k} of 2"][0] == STAGES[k - 1]["epochs"] == _epochs_run(run / "stages" / str(k))
    assert not (run / "stages" / "3").exists()
    # the announced updates per epoch are the run's: 4 training recordings of 120 frames, windows of 20 every 5
    train = load_dataset(tiny).split("train")
    assert phases["teacher-forced"][1] == len(SequenceDataset(train, 20, 5, fit_norms(train))) // 8


def test_timing_the_updates_first_leaves_the_run_unchanged(tiny, tmp_path, monkeypatch):
    assert train_run(tiny, tmp_path / "probed", "--epochs", "1") == 0
    monkeypatch.setattr(train_loop, "probe_timings", lambda *a, **k: Timings(1.0, 20, 0.0, 0.0, 0.0, 0.0))
    assert train_run(tiny, tmp_path / "bare", "--epochs", "1") == 0
    a = torch.load(tmp_path / "probed" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "bare" / "last.pt", weights_only=True)["model"]
    for name in a:  # bit for bit: the probe ran on a copy and put every random stream back
        assert torch.equal(a[name], b[name]), name


def test_help_says_what_epochs_and_max_minutes_bound(capsys):
    assert cli.main(["train", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    epochs = text[text.index("--epochs EPOCHS "):text.index("--patience PATIENCE ", text.index("--epochs EPOCHS "))]
    assert "teacher-forced run" in epochs and "free-run stages" in epochs and "own epochs" in epochs
    minutes = text[text.index("--max-minutes MAX_MINUTES "):][:400]
    assert "whole command" in minutes and "stages included" in minutes


def _args(**kw):
    base = dict(out="run", epochs=30, patience=10, seq_len=300, batch_size=8, max_minutes=None, free_run_stages=None,
                free_run=0.0)
    return argparse.Namespace(**{**base, **kw})


def test_the_estimate_adds_the_phases_and_scales_with_the_free_run_and_the_budget():
    timings = Timings(update_s=0.2, seq_len=300, free_run_lead_s=0.004, free_run_scored_s=0.01, free_run_fixed_s=0.1,
                      epoch_end_s=3.0, startup_s=2.0)
    counts = [1800] * 10
    plan = make_plan(_args(), len(STAGES), 30, 100, counts, timings, math.inf)
    teacher, *stages = plan.phases
    assert teacher.estimate_s == pytest.approx(30 * (100 * 0.2 + 3.0))
    assert plan.total_s == pytest.approx(sum(p.estimate_s for p in plan.phases))
    assert [p.epochs for p in stages] == [s["epochs"] for s in STAGES]
    one, two = stages[0], stages[1]  # stage 2's 40 s windows and 35 s free runs cost more per update
    assert two.update_s > one.update_s
    assert one.update_s == pytest.approx(0.2 + 0.1 + 0.004 * STAGES[0]["free_run_lead"]
                                         + 0.01 * STAGES[0]["free_run_frames"])
    assert one.estimate_s == pytest.approx(2.0 + one.epochs * (one.updates_per_epoch * one.update_s + 3.0))
    assert two.updates_per_epoch == windows_in(counts, STAGES[1]["seq_len"], 60) // 8
    bounded = make_plan(_args(max_minutes=10.0), len(STAGES), 30, 100, counts, timings, 0.58 * 600)
    assert bounded.total_s <= 600 + 1e-6 and bounded.phases[0].estimate_s == pytest.approx(0.58 * 600)
    alone = make_plan(_args(epochs=0), 1, 0, 100, counts, timings, math.inf)
    assert [p.name for p in alone.phases] == ["free-run stage 1 of 1"]


def test_windows_in_counts_what_the_sequence_dataset_holds(tiny):
    train = load_dataset(tiny).split("train")
    for seq_len, stride in ((20, 5), (30, 60), (119, 1)):
        assert windows_in([r.n_frames for r in train], seq_len, stride) == len(
            SequenceDataset(train, seq_len, stride, fit_norms(train)))


def test_the_overall_bar_ends_at_the_whole_estimate_when_phases_end_early():
    timings = Timings(update_s=1.0, seq_len=300, free_run_lead_s=0.0, free_run_scored_s=0.0, free_run_fixed_s=0.0,
                      epoch_end_s=0.0)
    plan = make_plan(_args(epochs=3), 2, 3, 10, [1800] * 4, timings, math.inf)
    bar = OverallProgress(plan, enabled=False)
    bar.start(0)
    bar.update_done(1, 3, 0.0)  # patience ended the teacher-forced run after one update
    assert bar.done_s == pytest.approx(1.0)
    bar.finish()
    assert bar.done_s == pytest.approx(plan.phases[0].estimate_s)
    for k in (1, 2):
        bar.start(k)
        for _ in range(10_000):  # more updates than planned: the bar stops at the phase's end
            bar.update_done(1, 2, 0.0)
        assert bar.done_s == pytest.approx(sum(p.estimate_s for p in plan.phases[:k + 1]))
        bar.finish()
    assert bar.done_s == pytest.approx(plan.total_s)
    bar.close()
