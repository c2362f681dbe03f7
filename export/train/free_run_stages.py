"""The closed-loop finish of `dancer train` (--free-run-stages N): once the teacher-forced run ends,
the model is fine-tuned with the free-run loss (export/train/free_run_loss.py) in stages that reach ever
further into its own dance, each starting from the last one's best checkpoint:

1. two epochs of free runs 8.7 s long from a true moment of each 10 s training window (140 frames
   unscored, 120 scored);
2. two epochs of free runs 35 s long from 40 s windows (900 unscored, 150 scored);
3. two epochs of free runs carried on across updates for up to 10 minutes (the pool,
   `--free-run-minutes 10`);
4. one more, with 3 in 8 of the restarted dancers sent on to another training song, silence or
   white noise (`--free-run-hear`); a second epoch there slowed the dance to 0.75-0.81x the
   dancers' speed (e37, e38), though its validation NLL would choose it.

Why stages: a model trained on one horizon falls just past it (measured on the six-dancer set,
models/default.md: from 10 s free runs the bare model fell at ~40 s, from 40 s ones at ~2.5 min;
the pool alone, straight from the teacher-forced model, kept it up at half the dancers' speed);
the pool that hears only the training songs left it falling in silence. These are the settings
of the chain that made the shipped model (e33, e34, e35, e38), which ran before the bounce was a
part of the speed term in its first three stages.

Layout: the teacher-forced run is RUN/ as always (best.pt: its lowest validation NLL); stage k is
the run folder RUN/stages/k; RUN/final.pt is the last stage's best.pt, the model to export. Each
stage's checkpoint records, under `stage_of`, the options of the run that started it, so its card
reproduces that one command.
"""

from __future__ import annotations

import argparse
import copy
import math
import shutil
from pathlib import Path

from engine.contract import FPS
from export.run_files import FINAL_NAME
from export.train.free_run_loss import HEAR_OTHER

TEACHER_SHARE = 0.58  # of --max-minutes: the shipped model's chain ran 80 minutes teacher-forced, 57 in the stages
STAGE_WEIGHT = 100.0  # --free-run of every stage
STAGE_STRIDE = 60  # frames between training windows in the stages (the teacher-forced run's default: 30)


def _restarting(lead: int, frames: int) -> float:
    """--free-run-minutes for a pool whose dancers restart at a true moment every update."""
    return (lead + frames) / (60 * FPS)


# Each stage's options: e33, e34, e35 and e38 of models/default.md, the chain that made the shipped
# model. Stages 1 and 2 draw their free runs from the training windows (--free-run-minutes 0),
# stage 2 from windows of 40 s; where a training recording is too short for a stage's windows the
# stage keeps the run's --seq-len and draws its free runs from the pool instead, restarted at a true
# moment every update (`_restarting`). Tried as the only form (e39): the dance slowed to 0.66x in
# its last stage.
STAGES: tuple[dict, ...] = (
    {"seq_len": 300, "free_run_minutes": 0.0, "free_run_lead": 140, "free_run_frames": 120, "free_run_hear": 0.0,
     "lr": 2e-4, "epochs": 2},
    {"seq_len": 1200, "free_run_minutes": 0.0, "free_run_lead": 900, "free_run_frames": 150, "free_run_hear": 0.0,
     "lr": 1e-4, "epochs": 2},
    {"seq_len": 300, "free_run_minutes": 10.0, "free_run_lead": 60, "free_run_frames": 150, "free_run_hear": 0.0,
     "lr": 1e-4, "epochs": 2},
    {"seq_len": 300, "free_run_minutes": 10.0, "free_run_lead": 60, "free_run_frames": 150, "free_run_hear": HEAR_OTHER,
     "lr": 1e-4, "epochs": 1},
)


def default_stages(args: argparse.Namespace, velocity_head: bool, world: int) -> int:
    """--free-run-stages when it is not given: all of them for a residual-head run that does not
    set its own --free-run, in one process; none for the velocity head (its real-dance recipe was
    measured without them), for a run with its own --free-run, or under torchrun (the free run
    steps the bare model outside DDP)."""
    if args.free_run_stages is not None:
        return args.free_run_stages
    return 0 if velocity_head or args.free_run > 0 or world > 1 else len(STAGES)


def run_minutes(max_minutes: float | None, n: int) -> float:
    """The teacher-forced run's share of --max-minutes when n stages follow it (inf without a limit):
    --max-minutes bounds the whole command, and the measured chain spent TEACHER_SHARE of its time
    teacher-forced; the stages share the rest by their epochs (stage_minutes)."""
    if max_minutes is None:
        return math.inf
    return max_minutes * (TEACHER_SHARE if n else 1.0)


def stage_minutes(max_minutes: float | None, k: int, n: int, alone: bool = False) -> float | None:
    """Stage k of n's share of --max-minutes, by its epochs (alone: no teacher-forced run before
    them, --epochs 0); None without a limit."""
    if max_minutes is None:
        return None
    epochs = [s["epochs"] for s in STAGES[:n]]
    return max_minutes * (1.0 if alone else 1.0 - TEACHER_SHARE) * epochs[k - 1] / sum(epochs)


def stage_args(args: argparse.Namespace, k: int, n: int, init: Path, shortest_frames: int) -> argparse.Namespace:
    """The options of stage k of n (1-based), fine-tuning `init`, for the run started with `args`;
    shortest_frames: the shortest training recording's length."""
    out = copy.copy(args)
    for key, value in STAGES[k - 1].items():
        setattr(out, key, value)
    if out.seq_len >= shortest_frames:  # a recording too short for the stage's windows
        out.seq_len = args.seq_len
        if out.free_run_minutes == 0:
            out.free_run_minutes = _restarting(out.free_run_lead, out.free_run_frames)
    out.free_run, out.stride = STAGE_WEIGHT, STAGE_STRIDE
    out.init, out.init_norms, out.resume = str(init), "checkpoint", False
    out.max_minutes = stage_minutes(args.max_minutes, k, n, alone=args.epochs == 0)
    out.free_run_stages = 0
    out.out = str(Path(args.out) / "stages" / str(k))
    out.stage_of = dict(vars(args))
    out.stage, out.stage_count = k, n
    return out


def run_stages(args: argparse.Namespace, n: int, train_one, log, shortest_frames: int,
               start: Path | None = None) -> int:
    """Stages 1..n after the teacher-forced run in args.out; train_one(stage_args) -> exit status.
    shortest_frames: the shortest training recording's length (stage_args). start: what stage 1
    fine-tunes (default RUN/best.pt, the run's; any --init checkpoint or model).
    -> the first non-zero status, else 0 with RUN/final.pt written."""
    run = Path(args.out)
    init = Path(start) if start is not None else run / "best.pt"
    for k in range(1, n + 1):
        log(f"dancer train: free-run stage {k} of {n} into {run / 'stages' / str(k)} (from {init})")
        status = train_one(stage_args(args, k, n, init, shortest_frames))
        if status:
            return status
        init = run / "stages" / str(k) / "best.pt"
    shutil.copyfile(init, run / FINAL_NAME)
    log(f"dancer train: {run / FINAL_NAME} is the model to export (stage {n}'s best.pt): "
        f"dancer export {run / FINAL_NAME} --out models/NAME.onnx")
    return 0
