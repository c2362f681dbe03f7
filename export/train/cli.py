"""`dancer train`: fit the LSTM-MDN on a dataset folder. This module is the command: its options,
their checks and main(); the run itself is export/train/loop.py.

    dancer train --data DIR --preset small|paper --out RUN_DIR [--epochs N] [--patience 10]
                 [--auto-condition GT,GEN [--auto-condition-warmup EPOCHS]] ...
    dancer train --data MY_DIR --init RUN/best.pt [--init-norms checkpoint|data] [--weight-decay W] ...
                 (fine-tune: the checkpoint's weights, config and normalisation; a fresh optimiser)
    torchrun --nproc-per-node N -m engine.cli train --data DIR ...   (the same command, distributed)

Before its first update it prints its plan (export/train/plan.py): the teacher-forced run's epochs
(or its share of --max-minutes), each free-run stage's epochs, and an estimate of the whole time
from a few updates timed on this machine; one progress bar with its ETA then covers the whole
command, stages included.

Writes RUN_DIR/best.pt (lowest validation NLL), last.pt (end of the latest epoch; --resume continues
from it), metrics.csv (epoch, train_nll, val_nll, val_nll_shuffled_audio, val_gen_hand_flux_r, seconds)
and learning_curve.png (export/train/checkpoint.py, export/train/metrics.py); with the free-run stages
(the residual head's default) also RUN_DIR/stages/K/ (each a run folder like RUN_DIR) and
RUN_DIR/final.pt, the last stage's best: the model to export. NLL is nats per frame
(summed over the 66 pose coordinates, normalised units).

`val_nll_shuffled_audio` scores the validation recordings with another validation recording's
audio features: the gap to `val_nll` is what the audio is worth to the model (> 0: it listens).
The `val_gen_*` columns are the closed-loop check (export/train/closed_loop.py): after each epoch the
model dances on its own samples from a short prime of validation recordings while hearing their
features (and, as the control, another recording's); empty when the recordings are too short.

--head velocity: the mixture means as offsets from damped constant-velocity extrapolation instead of
from the input pose (export/model.py), the head for predicting real motion capture, where constant
velocity is the baseline to beat; its --pose-noise defaults to 0 (models/default.md has the table).

--auto-condition GT,GEN (Zhou et al. 2018): in every training sequence, GT frames whose input pose
is the truth alternate with GEN frames whose input pose is the model's own prediction from the
previous frame, so the model learns to recover from its own errors and must use the audio to know
where the dance goes (export/train/autocondition.py). --auto-condition-warmup E ramps GEN from 0 to its
value linearly over the first E epochs' worth of updates.

--recovery P (export/train/recovery.py; default 0.5 with the residual head, 0 with the velocity head): in
that fraction of the windows the body is knocked off its pose at a random frame and the window
shows it returning, so the model sees poses a little off the dance and how they come back.
Measured against the same recipe without it (40 minutes on the six-dancer set): every music
coupling at 0.69-0.85x the dataset's r instead of 0.27-0.88x, at the same speeds, FID_k 1.8-3.0x
instead of 1.5-1.9x (models/default.md, "Why the bare model falls").

--free-run W (export/train/free_run_loss.py; default 0, off): each update the model also dances alone,
fed its own draws put back on the skeleton as the engine's bone lock does, for --free-run-lead
frames unscored and then --free-run-frames scored: per second and body part its speed against the
dancer's over the same music, and how far its body measures and coordinates leave the training
ranges. The gradient runs back through the drawn poses (the reparameterised mixture draw) and the
recurrent state. With --free-run-minutes M (default 10) the free runs carry on across updates, each
of a batch's worth of dancers through a training recording, for up to M minutes of its own dancing;
with 0 each starts from a true moment of its window. --free-run-hear P (default 0.375) sends that
fraction of the restarted dancers on to another training song, silence or white noise (only
their body and place are scored where no dancer danced to what they hear; --free-run-still S also
keeps their speed at S times the dancer's or more, so silence is not danced standing still). Only in one process
(not under torchrun). Fine-tuning the previous default with it made the shipped model's bare
10-minute runs stable (models/default.md, "A bare model that keeps dancing").

--free-run-stages N (export/train/free_run_stages.py; default all 4 for the residual head, none with
--head velocity, with --free-run or under torchrun): once the run ends, it is fine-tuned with the
free-run loss in stages that reach ever further into the model's own dance (8.7 s from 10 s
windows, 35 s from 40 s windows, carried on for minutes, then hearing other sounds too; the chain
that made the shipped model), into OUT/stages/1..N; OUT/final.pt is the last
stage's best, the model to export. --max-minutes then bounds the whole command.

Under torchrun (WORLD_SIZE > 1) the same loop runs DistributedDataParallel (gloo on CPU, nccl on
CUDA); --batch-size stays the *global* batch, split evenly over ranks, so a run gives the same
updates at any world size up to float rounding. Rank 0 alone writes files.

The defaults are the recipe chosen by measuring free-running generation (models/default.md has the
table of every experiment): batch 8 sequences of 300 frames (10 s) every 20 frames, Adam at 1e-3
decayed by 0.9 per epoch, pose noise 0.003, recovery demonstrations in half the windows, the small
preset's residual standardised head. On the synthetic dataset (47 training recordings of 1800
frames) an epoch is 3525 windows, 1.06 M frames, ~70 s at one thread on a 2-core Xeon (AVX-512,
AMX), so 30 epochs are ~35 minutes. Measured against it, at the same 14-minute budget: 100-frame
sequences gave 4x the FID_k of the free runs (x120 vs
x31 the recordings') and weaker couplings; pose noise 0.01 (i.i.d.) 4x the resets per minute; drift
noise (--pose-noise-walk 0.3) 3x; heading augmentation (--yaw-augment) 2x; auto-conditioning fed
samples and scored by the NLL widened every sigma (free runs in range 0.64 -> 0.01 after an epoch);
auto-conditioning 5,10 with the MSE GEN loss, fine-tuning a trained model, no better (9 resets a
minute against 8). Pose noise 0.003 (normalised units) is a tenth of the synthetic data's per-frame
change (std 0.03): enough that the model cannot copy exact history, small enough that it can still
beat constant-velocity extrapolation. (0.02-0.05 made every sigma wider than the per-frame change:
val NLL -54 against constant velocity's -209.)
"""

from __future__ import annotations

import argparse
import math
import sys

import torch

from engine.errors import UsageError
from export.train.autocondition import parse_auto_condition
from export.model import PRESETS
from export.train.free_run_loss import BLOCK_FRAMES, BODY_WEIGHT, HEAR_OTHER, WARMUP_FRAMES
from export.train.free_run_stages import FINAL_NAME, STAGES, TEACHER_SHARE
from export.train.recovery import RECOVERY_FRACTION
from export.train.loop import train


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (manifest.json, motion/, audio/)")
    parser.add_argument("--preset", default="small", help=f"model size: {', '.join(PRESETS)} (default small)")
    parser.add_argument("--head", choices=("residual", "velocity"), default="residual",
                        help="how the mixture means are expressed: offsets from the input pose (default) or from "
                             "constant-velocity extrapolation (export/model.py); with --init/--resume the "
                             "checkpoint's")
    parser.add_argument("--velocity-dropout", type=float, default=None, metavar="P",
                        help="velocity head: the fraction of training windows not told the previous pose, so the "
                             "model also predicts without it; above 0 the model free-runs that way (default 0.5)")
    parser.add_argument("--features", default=None, metavar="NAME,NAME,...",
                        help="the audio features the model hears, in order (default pulse_clarity,flux_low,"
                             "flux_high, or with --init/--resume the checkpoint's; the beat: add beat_sin,"
                             "beat_cos); written into the model's metadata")
    parser.add_argument("--out", required=True, help="run folder for checkpoints, metrics and plots")
    parser.add_argument("--epochs", type=int, default=30,
                        help="most epochs of the teacher-forced run (default 30; --patience may stop it sooner); "
                             "the free-run stages that follow have their own epochs (--free-run-stages; the plan "
                             "printed at the start lists them); 0 with --init: only the free-run stages, on that model")
    parser.add_argument("--patience", type=int, default=10,
                        help="stop after this many epochs without a better validation NLL (the paper's 10)")
    parser.add_argument("--batch-size", type=int, default=8, help="global batch of sequences (default 8)")
    parser.add_argument("--seq-len", type=int, default=300,
                        help="frames per training sequence (default 300: 10 s; 100 gave a free run 4x further from "
                             "the recordings' FID_k)")
    parser.add_argument("--stride", type=int, default=20, help="frames between window starts (default 20; 1 = paper)")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    parser.add_argument("--lr-decay", type=float, default=0.9,
                        help="multiply the learning rate by this each epoch (default 0.9; 1: constant): "
                             "the millimetre precision a 30 Hz next-pose model needs comes in fewer epochs")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda (default auto)")
    parser.add_argument("--seed", type=int, default=0, help="seed for weights, shuffling and noise")
    parser.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    parser.add_argument("--init", default=None, metavar="CHECKPOINT",
                        help="fine-tune: start from this checkpoint's weights (RUN/best.pt, or a model such as "
                             "models/default.onnx), with its model config "
                             "and normalisation; fresh optimiser, epochs and early stopping")
    parser.add_argument("--init-norms", choices=("checkpoint", "data"), default="checkpoint",
                        help="with --init: keep the checkpoint's pose/feature normalisation (default: a pose then "
                             "means the same input to the pretrained weights) or refit it on this training split")
    parser.add_argument("--dropout", type=float, default=0.0, metavar="P",
                        help="fraction of each LSTM layer's outputs zeroed in training (default 0: none); "
                             "regularises a fine-tune on a few recordings (docs/datasets.md)")
    parser.add_argument("--weight-decay", type=float, default=0.0,
                        help="AdamW decoupled weight decay (default 0: plain Adam); regularises a fine-tune on a "
                             "few recordings")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads per process (default 1)")
    parser.add_argument("--pose-noise", type=float, default=None,
                        help="std of Gaussian noise on input poses, normalised units (default 0.003; 0 with the "
                             "velocity head)")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="wall-clock budget of the whole command, the free-run stages included: the "
                             f"teacher-forced run gets {TEACHER_SHARE * 100:.0f}%% of it when stages follow, the stages the rest "
                             "by their epochs, and each ends gracefully when its share is spent (default: none)")
    parser.add_argument("--auto-condition", default=None, metavar="GT,GEN",
                        help="auto-conditioning: alternate GT true-input frames with GEN frames fed the model's "
                             "own prediction, e.g. 5,5 (default off)")
    parser.add_argument("--pose-noise-walk", type=float, default=0.0, metavar="S",
                        help="drift noise on input poses: an OU walk (1 s memory) whose per-frame step is S x each "
                             "coordinate's per-frame change; targets stay clean (default 0: off)")
    parser.add_argument("--recovery", type=float, default=None, metavar="P",
                        help="the fraction of training windows in which the body is knocked off its pose at a random "
                             f"frame and shown returning (export/train/recovery.py), so the model learns to come back "
                             f"(default {RECOVERY_FRACTION:g}; 0 with the velocity head, where it is unmeasured)")
    _add_free_run_arguments(parser)
    parser.add_argument("--select", choices=("nll", "free-run"), default="nll",
                        help="which epoch becomes best.pt: the lowest validation NLL (default) or the best "
                             "free-run score of the closed-loop check")
    parser.add_argument("--yaw-augment", action=argparse.BooleanOptionalAction, default=False,
                        help="rotate every training window about the vertical by a random angle, and fit the pose "
                             "range over every heading (export/data/augment.py)")
    parser.add_argument("--auto-condition-feed", choices=("mean", "sample"), default="mean",
                        help="what a GEN frame is fed: the most likely component's mean plus pose noise "
                             "(default), or a draw from the mixture as generation feeds back")
    parser.add_argument("--auto-condition-loss", choices=("nll", "mse", "nll-held"), default="nll",
                        help="how GEN frames are scored: the mixture NLL like every frame (default), the squared "
                             "error of the mixture mean in units of the per-frame change (spreads learned on GT frames "
                             "only), or the NLL with the spreads held (means and weights learn, sigma does not)")
    parser.add_argument("--auto-condition-warmup", type=float, default=0.0, metavar="EPOCHS",
                        help="ramp GEN linearly from 0 to its value over this many epochs of updates (default 0)")


def _add_free_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The free-run loss's options (export/train/free_run_loss.py)."""
    parser.add_argument("--free-run", type=float, default=0.0, metavar="W",
                        help="weight of the free-run loss: each update the model also dances alone, fed its own "
                             "draws on the skeleton, scored on its per-second part speeds against the dancer's and "
                             "its body shape and place against the training ranges (export/train/free_run_loss.py; "
                             "default 0: off; the shipped model's fine-tune: 100)")
    parser.add_argument("--free-run-body", type=float, default=BODY_WEIGHT, metavar="B",
                        help="the free-run loss's body and range term per metre of excess, against its speed term "
                             f"(default {BODY_WEIGHT:g})")
    parser.add_argument("--free-run-rhythm", type=float, default=0.0, metavar="R",
                        help="the free-run loss's rhythm term: R times one minus the correlation of the free run's "
                             "part speeds with the dancer's, frame by frame, so the dance's pulses must fall where "
                             "the dancer's do, on the beat (default 0: off; the free-run stages keep it)")
    parser.add_argument("--free-run-phase", type=float, default=0.0, metavar="Q",
                        help="the free-run loss's phase term: Q times one minus the correlation of the free run's "
                             "beat-synchronous speed profile (part speeds averaged by the phase of the beat it hears, "
                             "beat_sin / beat_cos) with the dancer's, so its pulses come back at the dancer's phase "
                             "every beat (default 0: off; needs a model that hears the beat)")
    parser.add_argument("--free-run-still", type=float, default=0.0, metavar="S",
                        help="a pool dancer that hears silence or noise keeps each second's mean joint speed at "
                             "least S times the dancer's own over those frames (a hinge: nothing above it; "
                             "default 0: off, those dancers are scored on their body alone)")
    parser.add_argument("--free-run-frames", type=int, default=150, metavar="N",
                        help="scored length of that free run in frames (default 150, 5 s)")
    parser.add_argument("--free-run-lead", type=int, default=60, metavar="N",
                        help="frames the free run dances unscored first, so the scored part starts from its own "
                             "drifted state (default 60, 2 s)")
    parser.add_argument("--free-run-minutes", type=float, default=10.0, metavar="M",
                        help="the free runs carry on across updates, each dancer through its training recording "
                             "(looped) for up to M minutes of its own dancing before it restarts at a true moment "
                             "(default 10; 0: each update starts from a true moment of its window)")
    parser.add_argument("--free-run-stages", type=int, default=None, metavar="N",
                        help="after the run, fine-tune it with the free-run loss in N stages that reach ever further "
                             "into the model's own dance, into OUT/stages/1..N, the last one's best written to "
                             f"OUT/{FINAL_NAME}, the model to export (export/train/free_run_stages.py; default: all "
                             f"{len(STAGES)} for the residual head, none with --head velocity, with --free-run or "
                             "under torchrun; 0: none)")
    parser.add_argument("--free-run-hear", type=float, default=HEAR_OTHER, metavar="P",
                        help="with --free-run-minutes: the fraction of restarted pool dancers that go on to another "
                             "training song, silence or white noise instead of their own music, so the bare model "
                             f"also stays up on what it was not danced to (default {HEAR_OTHER:g})")
    parser.add_argument("--free-run-switch", type=float, default=0.0, metavar="P",
                        help="with --free-run-minutes: each update, each pool dancer on a training song goes on to "
                             "another training song with probability P, in mid-dance (its state kept), so the free "
                             "runs meet tempo changes and learn to follow them (default 0: only restarts change songs)")


def _check_args(args: argparse.Namespace) -> None:
    if args.preset not in PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose from {', '.join(PRESETS)}")
    for name in ("batch_size", "seq_len", "stride", "threads"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be at least 1")
    if args.epochs < 0 or (args.epochs == 0 and (args.init is None or args.free_run_stages == 0)):
        raise UsageError("--epochs must be at least 1 (0 only with --init and the free-run stages: the stages alone)")
    if args.patience < 1:
        raise UsageError("--patience must be at least 1")
    if not (args.lr > 0 and math.isfinite(args.lr)):
        raise UsageError("--lr must be a positive number")
    if not (0 < args.lr_decay <= 1):
        raise UsageError("--lr-decay must be in (0, 1]")
    if args.recovery is not None and not 0 <= args.recovery <= 1:
        raise UsageError("--recovery must be a fraction from 0 to 1")
    if not (args.free_run >= 0 and math.isfinite(args.free_run)):
        raise UsageError("--free-run must be a non-negative weight")
    if not (args.free_run_body >= 0 and math.isfinite(args.free_run_body)):
        raise UsageError("--free-run-body must be a non-negative weight")
    if not (args.free_run_rhythm >= 0 and math.isfinite(args.free_run_rhythm)):
        raise UsageError("--free-run-rhythm must be a non-negative weight")
    if not (args.free_run_phase >= 0 and math.isfinite(args.free_run_phase)):
        raise UsageError("--free-run-phase must be a non-negative weight")
    if not 0 <= args.free_run_still < 1:
        raise UsageError("--free-run-still must be a fraction from 0 up to 1")
    if not (args.free_run_minutes >= 0 and math.isfinite(args.free_run_minutes)):
        raise UsageError("--free-run-minutes must be a non-negative number")
    if args.free_run_stages is not None and not 0 <= args.free_run_stages <= len(STAGES):
        raise UsageError(f"--free-run-stages must be 0 to {len(STAGES)}")
    if not 0 <= args.free_run_hear <= 1:
        raise UsageError("--free-run-hear must be a fraction from 0 to 1")
    if not 0 <= args.free_run_switch <= 1:
        raise UsageError("--free-run-switch must be a fraction from 0 to 1")
    longest = math.inf if args.free_run_minutes > 0 else args.seq_len - WARMUP_FRAMES - 1 - args.free_run_lead
    if args.free_run and not (args.free_run_lead >= 0 and BLOCK_FRAMES <= args.free_run_frames <= longest):
        raise UsageError(f"--free-run-frames must be at least {BLOCK_FRAMES}" if longest == math.inf else
                         f"--free-run-frames must be {BLOCK_FRAMES} to {longest} (--seq-len minus --free-run-lead minus "
                         f"{WARMUP_FRAMES + 1} true warm-up frames)")
    if args.velocity_dropout is not None and not 0 <= args.velocity_dropout < 1:
        raise UsageError("--velocity-dropout must be in [0, 1)")
    if args.pose_noise is not None and not (args.pose_noise >= 0 and math.isfinite(args.pose_noise)):
        raise UsageError("--pose-noise must be a non-negative number")
    if not (args.pose_noise_walk >= 0 and math.isfinite(args.pose_noise_walk)):
        raise UsageError("--pose-noise-walk must be a non-negative number")
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise UsageError("--max-minutes must be positive")
    parse_auto_condition(args.auto_condition)
    if not (args.auto_condition_warmup >= 0 and math.isfinite(args.auto_condition_warmup)):
        raise UsageError("--auto-condition-warmup must be a non-negative number of epochs")
    if not 0 <= args.dropout < 1:
        raise UsageError(f"--dropout {args.dropout}: must be in [0, 1)")
    if not (args.weight_decay >= 0 and math.isfinite(args.weight_decay)):
        raise UsageError("--weight-decay must be a non-negative number")
    if args.init is not None and args.resume:
        raise UsageError("--init starts a new run from a checkpoint, --resume continues this one: give one")


def _feature_names(text: str) -> list[str]:
    """--features a,b,c -> the names, checked against the ones the engine computes (engine.features)."""
    from engine.features import feature_columns
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    try:
        feature_columns(names)
    except ValueError as exc:
        raise UsageError(f"--features {text}: {exc}") from None
    if len(set(names)) != len(names):
        raise UsageError(f"--features {text}: a feature is named twice")
    return names


def main(args: argparse.Namespace) -> int:
    # Run in-process (tests, notebooks), the global torch settings below must not leak out.
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    try:
        _check_args(args)
        text = getattr(args, "features", None)
        return train(args, _feature_names(text) if text is not None else None)
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)


if __name__ == "__main__":  # torchrun --nproc-per-node N export/train/cli.py --data ... (same arguments)
    _parser = argparse.ArgumentParser(prog="dancer train")
    add_arguments(_parser)
    try:
        sys.exit(main(_parser.parse_args()))
    except UsageError as exc:
        print(f"dancer train: error: {exc}", file=sys.stderr)
        sys.exit(2)
