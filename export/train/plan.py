"""What `dancer train` will do, said before it starts, and one progress bar for the whole command.

The plan has one phase per part of the command: the teacher-forced run (its --epochs, or the share
of --max-minutes that bounds it) and each free-run stage of export/train/free_run_stages.py (its epochs,
window and free-run length, its share of --max-minutes). Its time is an estimate from updates timed
on this machine before the run (export/train/loop.py's `probe_timings`, on a copy of the model, the
random streams put back): a teacher-forced update, free-run rollouts (their unscored and scored frames) and the end
of an epoch (validation, the closed-loop check, the checkpoints and the learning curve), scaled to
each phase's windows and free runs; each stage's start-up is taken to be the run's own (from its
loaded data to its first update). Early stopping (--patience) can end a phase sooner.

`OverallProgress` is one tqdm bar over the whole command, teacher-forced epochs and stages
together. Its unit is the estimate's seconds: each update moves it by its phase's estimated update
time, so its remaining time (ETA) is the estimate corrected by the pace the run actually keeps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from engine.contract import FPS
from export.train.free_run_stages import STAGE_STRIDE, stage_args

PROBE_UPDATES = 3  # timed teacher-forced updates (after one untimed, which warms caches and the optimiser state)


@dataclass
class Timings:
    """Seconds measured on this machine (export/train/loop.py, probe_timings)."""

    update_s: float  # one update of the run as configured (its windows of seq_len frames, its batch)
    seq_len: int  # the frames per window that update_s was measured with
    free_run_lead_s: float  # one unscored (no-gradient) frame of a free-run rollout, the whole batch
    free_run_scored_s: float  # one scored frame of it, with its share of the backward pass
    free_run_fixed_s: float  # a free-run update's cost besides its frames (scoring, the pass's start)
    epoch_end_s: float  # the end of an epoch: validation NLLs, the closed-loop check, checkpoints, learning curve
    startup_s: float = 0.0  # a run's start from its loaded data to its first update (each stage repeats it)


@dataclass
class Phase:
    """One part of the command: the teacher-forced run (stage 0) or free-run stage k."""

    stage: int
    name: str
    epochs: int
    updates_per_epoch: int
    update_s: float
    epoch_end_s: float
    budget_s: float = math.inf  # its share of --max-minutes, in seconds
    detail: str = ""
    startup_s: float = 0.0  # before its first update (a stage's data, model and recipe)

    @property
    def estimate_s(self) -> float:
        """Estimated seconds: its start-up and every epoch, or the budget when that is shorter."""
        epochs_s = self.epochs * (self.updates_per_epoch * self.update_s + self.epoch_end_s)
        return min(self.startup_s + epochs_s, self.budget_s)


@dataclass
class Plan:
    phases: list[Phase] = field(default_factory=list)

    @property
    def total_s(self) -> float:
        return sum(p.estimate_s for p in self.phases)

    def phase(self, stage: int) -> Phase | None:
        return next((p for p in self.phases if p.stage == stage), None)


def windows_in(frame_counts: list[int], seq_len: int, stride: int) -> int:
    """Training windows of seq_len frames every stride frames (export/data/dataset.py's SequenceDataset)."""
    return sum(len(range(0, n - seq_len, stride)) for n in frame_counts)


def teacher_phase(args, epochs_left: int, updates_per_epoch: int, timings: Timings, budget_s: float) -> Phase | None:
    """The teacher-forced run's phase; None with --epochs 0 (the stages alone)."""
    if epochs_left <= 0 and args.epochs == 0:
        return None
    bound = (f"--epochs {args.epochs}" + (f", from epoch {args.epochs - epochs_left + 1} (--resume)"
                                          if epochs_left != args.epochs else "")
             + (f", --patience {args.patience} may stop it sooner" if epochs_left > 1 else ""))
    if math.isfinite(budget_s):
        bound += f"; at most {budget_s / 60:.1f} min of --max-minutes {args.max_minutes:g}"
    return Phase(0, "teacher-forced", max(epochs_left, 0), updates_per_epoch, timings.update_s, timings.epoch_end_s,
                 budget_s, f"windows of {args.seq_len} frames, batch {args.batch_size} ({bound})")


def stage_phase(args, k: int, n: int, frame_counts: list[int], timings: Timings) -> Phase:
    """Free-run stage k of n's phase, from the options stage_args gives it (shortest recording: frame_counts)."""
    s = stage_args(args, k, n, "best.pt", min(frame_counts))
    updates = windows_in(frame_counts, s.seq_len, STAGE_STRIDE) // s.batch_size
    rollout = s.free_run_lead + s.free_run_frames
    update_s = (timings.update_s * s.seq_len / timings.seq_len + timings.free_run_fixed_s
                + timings.free_run_lead_s * s.free_run_lead + timings.free_run_scored_s * s.free_run_frames)
    source = "carried on across updates" if s.free_run_minutes * 60 * FPS > rollout else "from a true moment"
    heard = f", {s.free_run_hear:g} of restarts hearing other sounds" if s.free_run_hear else ""
    budget_s = s.max_minutes * 60.0 if s.max_minutes is not None else math.inf
    bound = f"; at most {budget_s / 60:.1f} min" if math.isfinite(budget_s) else ""
    return Phase(k, f"free-run stage {k} of {n}", s.epochs, updates, update_s, timings.epoch_end_s, budget_s,
                 f"windows of {s.seq_len} frames, free runs of {s.free_run_lead}+{s.free_run_frames} frames "
                 f"{source}{heard}{bound}", timings.startup_s)


def make_plan(args, n_stages: int, epochs_left: int, updates_per_epoch: int, frame_counts: list[int],
              timings: Timings, budget_s: float) -> Plan:
    """The whole command's phases. frame_counts: the training recordings' lengths in frames."""
    teacher = teacher_phase(args, epochs_left, updates_per_epoch, timings, budget_s)
    stages = [stage_phase(args, k, n_stages, frame_counts, timings) for k in range(1, n_stages + 1)]
    return Plan(([teacher] if teacher is not None else []) + stages)


def duration(seconds: float) -> str:
    """'42 s', '12 min', '1 h 05 min'."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes} min" if minutes < 60 else f"{minutes // 60} h {minutes % 60:02d} min"


def plan_lines(plan: Plan) -> list[str]:
    """The plan as the lines `dancer train` prints before its first update."""
    lines = ["dancer train: the plan (--epochs bounds the teacher-forced run, each stage has its own epochs; "
             "--max-minutes bounds the whole command):"]
    for p in plan.phases:
        lines.append(f"  {p.name}: {p.epochs} epoch(s) of {p.updates_per_epoch} updates, {p.detail}; "
                     f"~{duration(p.estimate_s)}")
    lines.append(f"  in all ~{duration(plan.total_s)} on this machine: an estimate, from updates timed before the "
                 "first one (on a copy of the model)")
    return lines


class OverallProgress:
    """One bar over the whole command. Its unit is estimated seconds (see the module docstring);
    a phase that ends early (patience, budget) jumps the bar to the phase's end."""

    BAR_FORMAT = "{desc} {percentage:3.0f}%|{bar}| {elapsed}<{remaining}{postfix}"

    def __init__(self, plan: Plan, enabled: bool = True):
        from tqdm import tqdm

        self.plan = plan
        self.ends, end = {}, 0.0
        for p in plan.phases:
            end += p.estimate_s
            self.ends[p.stage] = end
        self.bar = tqdm(total=max(plan.total_s, 1e-9), bar_format=self.BAR_FORMAT, disable=not enabled,
                        dynamic_ncols=True, mininterval=1.0, desc="dancer train")
        self.current: Phase | None = None
        self.done_s = 0.0  # estimated seconds of work done (the bar's position, kept when the bar is disabled)

    def start(self, stage: int) -> None:
        """The phase of the teacher-forced run (0) or stage k begins (its start-up is done)."""
        self.current = self.plan.phase(stage)
        self._advance(self.current.startup_s if self.current else 0.0)

    def _advance(self, seconds: float) -> None:
        if self.current is None:
            return
        step = min(seconds, self.ends[self.current.stage] - self.done_s)
        if step > 0:
            self.done_s += step
            self.bar.update(step)

    def update_done(self, epoch: int, epochs: int, nll: float) -> None:
        """One update of the current phase is done."""
        if self.current is not None:
            self.bar.set_description_str(f"{self.current.name}, epoch {epoch}/{epochs}", refresh=False)
            self.bar.set_postfix_str(f"nll {nll:.2f}", refresh=False)
        self._advance(self.current.update_s if self.current else 0.0)

    def epoch_done(self) -> None:
        self._advance(self.current.epoch_end_s if self.current else 0.0)

    def finish(self) -> None:
        """The current phase is over: the bar to its end."""
        if self.current is not None:
            self._advance(math.inf)
            self.bar.refresh()
        self.current = None

    def close(self) -> None:
        self.bar.close()
