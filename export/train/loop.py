"""One `dancer train` run, top to bottom: data, model and optimiser, the epoch loop (the updates and
their loss), the validation NLL, and after each epoch the closed-loop check, the checkpoints and
the metrics. The command's options and what they mean: export/train/cli.py.

Determinism: same seed, same thread count, same device -> the same run, bit for bit on CPU, and
--resume continues it exactly (the learning rate is a function of the epoch, the torch RNG state
is checkpointed), but for --free-run-minutes' carried-on free runs, which start afresh on a
resume. Under torchrun --batch-size stays the global batch, split evenly over ranks, so a run
gives the same updates at any world size up to float rounding; rank 0 alone writes files.
"""

from __future__ import annotations

import copy
import math
import os
import random
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from engine import normalise
from engine.contract import FEATURE_NAMES, FPS, MANIFEST_NAME, POSE_DIM
from engine.errors import UsageError
from export.train import closed_loop, distributed, free_run_stages
from export.train.autocondition import (AutoconditionedRollout, closed_loop_loss, gen_frames_at, gen_mask, held_spread_loss,
                                  parse_auto_condition)
from export.train.checkpoint import load_init, load_resume, log_init_range, run_facts, save_checkpoint, widen_inputs
from export.data.dataset import Dataset, Norms, SequenceDataset, fit_norms, load_dataset, with_features_of
from export.model import MDRNN, PRESETS, MDRNNConfig, count_parameters, mdn_nll_sum
from export.train.pose_noise import add_pose_noise, drift_step_scale
from export.train.free_run_loss import BLOCK_FRAMES, BODY_WEIGHT, FreeRunPool, FreeRunScore, free_run_terms, pool_sounds
from export.train.recovery import RECOVERY_FRACTION, add_recovery
from export.train.metrics import plot_learning_curve, read_metrics, write_metrics
from export.train.plan import PROBE_UPDATES, OverallProgress, Plan, Timings, make_plan, plan_lines

GRAD_CLIP_NORM = 1.0  # global L2 norm; LSTM-MDN losses spike when a sigma collapses
FREE_RUN_PROBE_LEAD_S = 4.0  # seconds of unscored lead in the timed free-run rollout that measures its cost


@dataclass
class Windows:
    """The run's data: the dataset, its normalisation and the windows training and validation read."""

    dataset: Dataset
    norms: Norms
    train_set: SequenceDataset
    val_set: SequenceDataset
    val_shuffled: SequenceDataset  # the validation windows hearing another recording's features


@dataclass
class Progress:
    """Where the run stands; a checkpoint stores it and --resume reads it back."""

    epoch: int = 0
    step: int = 0
    best_val: float = math.inf
    bad_epochs: int = 0
    best_score: float = -math.inf


@dataclass
class Run:
    """The fixed objects of one run."""

    args: object
    out: Path
    cfg: MDRNNConfig
    model: MDRNN
    net: nn.Module  # the auto-conditioned rollout, DDP-wrapped under torchrun
    optimizer: torch.optim.Optimizer
    sampler: torch.utils.data.DistributedSampler
    loader: torch.utils.data.DataLoader
    windows: Windows
    rank: int
    world: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


POSE_NOISE = 0.003  # normalised units: --pose-noise's default for the residual head (export/train/cli.py says why)
# --velocity-dropout's default: half the windows see no previous pose, so the velocity model also
# predicts from the pose alone, which is how it free-runs (measured on real dance: FID_k 3x the
# recordings' instead of 100x, still beating constant velocity when told the previous pose)
VELOCITY_DROPOUT = 0.5


@dataclass
class Recipe:
    """What each update does to its batch: pose noise, drift noise and the GT/GEN cycle."""

    pose_noise: float
    walk_scale: torch.Tensor | None  # drift noise step (POSE_DIM,), None: off
    gt_frames: int
    gen_max: int
    warmup_steps: float  # updates over which GEN ramps up to gen_max
    feed: str  # what a GEN frame is fed: "mean" or "sample"
    gen_loss: str  # how GEN frames are scored: "nll", "mse" or "nll-held"
    velocity_dropout: float = 0.0  # velocity head: the fraction of windows not told the previous pose
    recovery: float = 0.0  # the fraction of windows turned into recovery demonstrations (export/train/recovery.py)
    span: torch.Tensor | None = None  # (66,) metres per normalised unit, for the recovery offsets
    free_run: float = 0.0  # the free-run loss's weight (export/train/free_run_loss.py), 0: off
    free_run_frames: int = 0
    free_run_lead: int = 0
    free_run_score: FreeRunScore | None = None
    free_run_pool: FreeRunPool | None = None  # --free-run-minutes: free runs that carry on across updates
    free_run_body: float = BODY_WEIGHT  # the body and range term's weight against the speed term


def train(args, feature_names: list[str] | None, overall: OverallProgress | None = None) -> int:
    """Run `dancer train` with checked arguments; -> exit status (0, or 1 on a non-finite loss).
    feature_names: --features as given, None for the default (the checkpoint's with --init/--resume).
    overall: the command's progress bar, when this run is one of its free-run stages; without it
    the run is the command: it times a few updates, prints the plan and its estimate, and opens the bar."""
    out = Path(args.out)
    if args.resume and not (out / "last.pt").is_file():
        raise UsageError(f"--resume: {out / 'last.pt'} does not exist")
    t_start = time.monotonic()
    rank, world, device = distributed.setup(args.device)
    if args.batch_size % world:
        raise UsageError(f"--batch-size {args.batch_size} must divide evenly over {world} processes")
    if world > 1 and (args.free_run or args.free_run_stages):  # its rollout steps the bare model, outside DDP's forward
        raise UsageError("--free-run and --free-run-stages run in one process; start dancer train without torchrun "
                         "(under torchrun the stages are off by default: run them after with --init RUN/best.pt --epochs 0)")
    log = print if rank == 0 else (lambda *a, **k: None)
    make_deterministic(args.threads, args.seed)

    resume_ckpt = load_resume(out) if args.resume else None
    init_ckpt = load_init(args.init) if args.init is not None else None
    if init_ckpt is not None:  # --features that add to the checkpoint's: new zero-weight inputs
        init_ckpt = widen_inputs(init_ckpt, feature_names)
    asked_features = feature_names
    feature_names = features_for_run(feature_names, resume_ckpt if resume_ckpt is not None else init_ckpt)
    dataset = _load_dataset_once(args.data, feature_names, rank, world)
    t_loaded = time.monotonic()  # what follows is what each free-run stage repeats before its first update
    if not dataset.split("val"):
        raise UsageError(f"{dataset.path / MANIFEST_NAME}: no recordings with split 'val'")
    windows = prepare_windows(args, dataset, feature_names, resume_ckpt, init_ckpt, log, world)
    cfg, model = network_for_run(args, feature_names, windows, resume_ckpt, init_ckpt, log, device)
    optimizer = make_optimizer(args, model)
    progress = resume_progress(resume_ckpt, model, optimizer, args.lr)
    log(f"dancer train: preset {cfg.preset}, {count_parameters(model):,} parameters, hidden {list(cfg.hidden)}, "
        f"K={cfg.mixtures}; {len(windows.train_set)} training sequences of {args.seq_len} frames "
        f"(stride {args.stride}), {len(windows.val_set)} validation; device {device}, {world} process(es), "
        f"{args.threads} thread(s) each")
    run = _assemble_run(args, out, cfg, model, optimizer, windows, rank, world, device)

    out.mkdir(parents=True, exist_ok=True)
    rows = [r for r in read_metrics(out / "metrics.csv") if r["epoch"] <= progress.epoch] if args.resume else []
    facts = run_facts(args, dataset, windows.norms, feature_names)
    recipe = make_recipe(args, windows, len(run.loader), device, log, cfg, facts["body_range"])
    stages = free_run_stages.default_stages(args, cfg.velocity, world)
    if args.epochs == 0 and not stages:
        raise UsageError("--epochs 0 runs only the free-run stages, and this run has none (the velocity head, "
                         "--free-run or torchrun): give --free-run-stages N")
    budget_s = free_run_stages.run_minutes(args.max_minutes, stages) * 60.0
    if stages:
        log(f"then {stages} free-run stage(s), {sum(s['epochs'] for s in free_run_stages.STAGES[:stages])} epochs in all, "
            f"into {out / 'stages'}, the last one's best written to {out / free_run_stages.FINAL_NAME} "
            "(export/train/free_run_stages.py; --free-run-stages 0: none)"
            + (f"; --max-minutes {args.max_minutes:g} covers them"
               + (f", {budget_s / 60:.1f} for the teacher-forced run" if args.epochs else "") if args.max_minutes else ""))
    top = overall is None
    if top:  # the command itself (not one of its stages): say what it will do, then one bar for all of it
        plan = command_plan(run, recipe, progress, facts, stages, budget_s, time.monotonic() - t_loaded, log)
        overall = OverallProgress(plan, run.is_main)
    try:
        overall.start(getattr(args, "stage", 0))
        status = epoch_loop(run, recipe, progress, rows, facts, t_start, budget_s, overall)
        overall.finish()
        if world > 1:  # together: a rank that tore its group down while rank 0 still wrote files aborted
            torch.distributed.barrier()  # ("terminate called without an active exception", 1 run in 8)
            torch.distributed.destroy_process_group()
        if status == 0 and stages:  # --epochs 0: the stages alone, on the --init model
            shortest = min(r.n_frames for r in dataset.split("train"))
            return free_run_stages.run_stages(args, stages, lambda stage: train(stage, asked_features, overall), log,
                                              shortest, args.init if args.epochs == 0 else None)
        return status
    finally:
        if top:
            overall.close()


def command_plan(run: Run, recipe: Recipe, progress: Progress, facts: dict, stages: int, budget_s: float,
                 startup_s: float, log) -> Plan:
    """Time a few updates (probe_timings), then print the plan of the whole command with its estimate.
    startup_s: the seconds this run took from its loaded data to here (each stage's start-up)."""
    timings = replace(probe_timings(run, recipe, progress, facts, with_free_run=stages > 0), startup_s=startup_s)
    frame_counts = [r.n_frames for r in run.windows.dataset.split("train")]
    plan = make_plan(run.args, stages, run.args.epochs - progress.epoch, len(run.loader), frame_counts, timings,
                     budget_s)
    for line in plan_lines(plan):
        log(line)
    return plan


def _random_states() -> tuple:
    """Every random stream a training update may draw from (put back after probe_timings)."""
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None
    return torch.get_rng_state(), cuda, np.random.get_state(), random.getstate()


def _restore_random_states(states: tuple) -> None:
    cpu, cuda, np_state, py_state = states
    torch.set_rng_state(cpu)
    if cuda is not None:
        torch.cuda.set_rng_state_all(cuda)
    np.random.set_state(np_state)
    random.setstate(py_state)


def _timed(fn, repeats: int) -> float:
    """Seconds per call of fn, after one untimed call."""
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def probe_timings(run: Run, recipe: Recipe, progress: Progress, facts: dict, with_free_run: bool) -> Timings:
    """Time this run's update, a free-run rollout (with_free_run) and an epoch's end on a copy of the
    model and optimiser, the random streams put back after: the run that follows is the run it
    would have been without the probe, update for update."""
    states = _random_states()
    try:
        model = copy.deepcopy(run.model)
        probe = replace(run, model=model, net=AutoconditionedRollout(model), optimizer=make_optimizer(run.args, model))
        probe_recipe = replace(recipe, free_run_pool=copy.deepcopy(recipe.free_run_pool))
        x, y = (t.to(run.device) for t in next(iter(run.loader)))

        def one_update():
            update(probe, probe_recipe, progress.step, x, y)
            probe.optimizer.step()

        update_s = _timed(one_update, PROBE_UPDATES)
        lead_s, scored_s, fixed_s = _free_run_cost_s(probe, facts) if with_free_run else (0.0, 0.0, 0.0)
        epoch_end_s = _timed(lambda: _epoch_end_work(probe), 1)
        return Timings(update_s, run.args.seq_len, lead_s, scored_s, fixed_s, epoch_end_s)
    finally:
        _restore_random_states(states)


def _free_run_cost_s(probe: Run, facts: dict) -> tuple[float, float, float]:
    """A free-run rollout's cost with its backward pass, for the run's batch of dancers
    (export/train/free_run_loss.py's pool) -> (seconds per unscored lead frame (no gradient), per scored
    frame, per update besides the frames), each rollout timed twice: one second scored, then
    FREE_RUN_PROBE_LEAD_S more unscored before it, then two seconds scored."""
    w = probe.windows
    span = normalise.pose_span(w.norms.pose_min, w.norms.pose_max)
    score = FreeRunScore(span, w.norms.pose_min, facts["body_range"]["lo"], facts["body_range"]["hi"], probe.device)
    pool = FreeRunPool([w.norms.frames(r.motion, r.features) for r in w.dataset.split("train")],
                       probe.args.batch_size // probe.world, 1.0, probe.device)

    def rollout(lead: int, frames: int):
        probe.optimizer.zero_grad(set_to_none=True)
        speed, body = pool.terms(probe.model, score, frames, lead)
        (speed + body).backward()

    lead = round(FREE_RUN_PROBE_LEAD_S * FPS)
    base_s = _timed(lambda: rollout(0, BLOCK_FRAMES), 2)
    lead_s = max(_timed(lambda: rollout(lead, BLOCK_FRAMES), 2) - base_s, 0.0) / lead
    scored_s = max(_timed(lambda: rollout(0, 2 * BLOCK_FRAMES), 2) - base_s, 0.0) / BLOCK_FRAMES
    return lead_s, scored_s, max(base_s - scored_s * BLOCK_FRAMES, 0.0)


def _epoch_end_work(probe: Run) -> None:
    """What end_epoch does: both validation NLLs, the closed-loop check and (into a scratch folder)
    the two checkpoints and the learning curve."""
    import tempfile

    w, a = probe.windows, probe.args
    for data in (w.val_set, w.val_shuffled):
        validation_nll(probe.model, data, a.batch_size, probe.rank, probe.world, probe.device)
    if not probe.is_main:
        return
    closed_loop.epoch_check(probe.model, w.dataset.split("val"), w.norms, probe.device,
                            closed_loop.hand_flux_lag_s(w.dataset.manifest))
    row = {"epoch": 1, "train_nll": 0.0, "val_nll": 0.0, "val_nll_shuffled_audio": 0.0}
    with tempfile.TemporaryDirectory() as scratch:
        for name in ("best.pt", "last.pt"):
            save_checkpoint({"model": probe.model.state_dict(), "optimizer": probe.optimizer.state_dict()},
                            Path(scratch) / name)
        plot_learning_curve([row], Path(scratch) / "learning_curve.png")


def features_for_run(asked: list[str] | None, source: dict | None) -> list[str]:
    """The features this run's network hears: a checkpoint's own (a network's input width is fixed),
    --features where given and it agrees, else the paper's three. UsageError when they disagree."""
    own = list(source.get("features", FEATURE_NAMES)) if source is not None else None
    if own is not None and asked is not None and asked != own:
        raise UsageError(f"--features {','.join(asked)}: the checkpoint was trained on {','.join(own)}")
    return own or asked or list(FEATURE_NAMES)


def make_deterministic(threads: int, seed: int) -> None:
    """The global torch and numpy settings that make a run reproducible (main() restores torch's)."""
    torch.set_num_threads(threads)
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(seed)
    np.random.seed(seed)


def _load_dataset_once(path, feature_names: list[str], rank: int, world: int) -> Dataset:
    """The dataset folder with its features; under torchrun rank 0 fills the feature cache first and
    the others then read it."""
    if world > 1 and rank != 0:
        torch.distributed.barrier()
    dataset = load_dataset(path, progress=rank == 0, features=feature_names)
    if world > 1 and rank == 0:
        torch.distributed.barrier()
    return dataset


def prepare_windows(args, dataset: Dataset, feature_names: list[str], resume_ckpt: dict | None,
                    init_ckpt: dict | None, log, world: int) -> Windows:
    """The normalisation (fitted on the training split, or a resumed or fine-tuned checkpoint's) and
    the training and validation windows; UsageError when the recordings cannot give them."""
    train, val = dataset.split("train"), dataset.split("val")
    norms = fit_norms(train, feature_names, yaw_augment=args.yaw_augment)
    kept = resume_ckpt if resume_ckpt is not None else init_ckpt if args.init_norms == "checkpoint" else None
    if kept is not None:  # the stored normalisation: a resumed or fine-tuned run scales as the weights expect
        norms.pose_min = np.asarray(kept["pose_min"])
        norms.pose_max = np.asarray(kept["pose_max"])
        fitted = {e["name"]: e for e in norms.feature_norm}
        kept_names = {e["name"] for e in kept["feature_norm"]}  # a widened --init: fit the new features'
        norms.feature_norm = list(kept["feature_norm"]) + [fitted[n] for n in feature_names if n not in kept_names]
    if init_ckpt is not None:
        log_init_range(log, train, norms, args.init)
    # Every validation recording is scored (a window no longer than the shortest), so early stopping
    # averages over all of them, not over the one or two long enough for --seq-len.
    val_len = min(args.seq_len, min(r.n_frames for r in val) - 1)
    log(f"dancer train: validation: {len(val)} recording(s), windows of {val_len} frames")
    if len(val) < 2:
        log(f"dancer train: warning: one validation recording ({val[0].id}): early stopping follows its noise; "
            "give two (dancer dataset add --split val)")
    train_set = SequenceDataset(train, args.seq_len, args.stride, norms, yaw_augment=args.yaw_augment)
    val_set = SequenceDataset(val, val_len, val_len, norms)  # each validation frame once
    val_shuffled = SequenceDataset(with_features_of(val, val), val_len, val_len, norms)
    if len(train_set) < world or len(val_set) == 0:
        raise UsageError(f"recordings are too short for --seq-len {args.seq_len}: "
                         f"{len(train_set)} training and {len(val_set)} validation windows")
    return Windows(dataset, norms, train_set, val_set, val_shuffled)


def network_for_run(args, feature_names: list[str], windows: Windows, resume_ckpt: dict | None, init_ckpt: dict | None,
                log, device: torch.device) -> tuple[MDRNNConfig, MDRNN]:
    """The network: the preset's (input width following the feature list) with the training set's
    fixed scales, or a resumed or fine-tuned checkpoint's config (and, for --init, its weights)."""
    out = Path(args.out)
    source = resume_ckpt if resume_ckpt is not None else init_ckpt
    cfg = MDRNNConfig(**source["config"]) if source is not None else PRESETS[args.preset]
    if source is None:  # the input width follows the feature list (POSE_DIM pose values + F features)
        cfg = MDRNNConfig(**{**asdict(cfg), "n_inputs": POSE_DIM + len(feature_names),
                             "velocity": args.head == "velocity"})
    cfg = MDRNNConfig(**{**asdict(cfg), "dropout": float(args.dropout),  # training settings: this run's
                         "velocity_dropout": velocity_dropout_for(args, cfg, source is not None)})
    if resume_ckpt is not None and cfg.preset != args.preset:
        raise UsageError(f"--resume: {out / 'last.pt'} holds preset {cfg.preset!r}, not {args.preset!r}")
    model = MDRNN(cfg)
    if init_ckpt is not None:  # weights and input/output scales: the pretrained function, unchanged
        model.load_state_dict(init_ckpt["model"])
        log(f"dancer train: fine-tuning {args.init} (preset {cfg.preset}, epoch {init_ckpt.get('epoch')}, "
            f"{args.init_norms} normalisation)")
        if init_ckpt.get("widened_from") and cfg.standardise:  # the new inputs' z-scores, from the training split
            old = POSE_DIM + len(init_ckpt["widened_from"])
            x = np.concatenate([windows.norms.frames(r.motion, r.features)[:-1, old:] for r in windows.dataset.split("train")])
            with torch.no_grad():
                model.in_mean[old:] = torch.as_tensor(x.mean(0), dtype=torch.float32)
                model.in_std[old:] = torch.as_tensor(x.std(0), dtype=torch.float32).clamp_min(1e-3)
            log(f"dancer train: {args.init} widened to hear {', '.join(feature_names[len(init_ckpt['widened_from']):])} "
                "(zero input weights: the pretrained function to start)")
    if source is None:  # fixed training-set scales (resume, init: they come with the state dict)
        frames = [windows.norms.frames(r.motion, r.features) for r in windows.dataset.split("train")]
        model.set_scales(np.concatenate([f[:-1] for f in frames]), np.concatenate([f[1:, :POSE_DIM] for f in frames]))
    return cfg, model.to(device)


def make_optimizer(args, model: MDRNN) -> torch.optim.Optimizer:
    """Adam, or AdamW with --weight-decay > 0."""
    if args.weight_decay > 0:
        return torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    return torch.optim.Adam(model.parameters(), lr=args.lr)


def resume_progress(resume_ckpt: dict | None, model: MDRNN, optimizer: torch.optim.Optimizer,
                    lr: float) -> Progress:
    """A fresh run's Progress, or a resumed one's with its weights, optimiser and RNG state restored."""
    if resume_ckpt is None:
        return Progress()
    model.load_state_dict(resume_ckpt["model"])
    optimizer.load_state_dict(resume_ckpt["optimizer"])
    for group in optimizer.param_groups:
        group["lr"] = lr  # --lr on a resumed run sets the new rate
    progress = Progress(resume_ckpt["epoch"], resume_ckpt["step"], resume_ckpt["best_val_nll"],
                        resume_ckpt.get("bad_epochs", 0), resume_ckpt.get("best_select_score", -math.inf))
    torch.set_rng_state(resume_ckpt["rng"]["torch"])
    return progress


def _assemble_run(args, out: Path, cfg: MDRNNConfig, model: MDRNN, optimizer, windows: Windows, rank: int,
                  world: int, device: torch.device) -> Run:
    """The DDP wrapper and the batch loader around the model and the training windows."""
    # DDP wraps the rollout, not the model: an auto-conditioned update calls the model many times.
    net = AutoconditionedRollout(model)
    if world > 1:
        net = nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    # The same permutation at any world size (DistributedSampler with one replica when alone):
    # rank r's batch i holds global batch i's windows r, r + world, ..., so updates do not depend on it.
    sampler = torch.utils.data.DistributedSampler(windows.train_set, num_replicas=world, rank=rank, shuffle=True,
                                                  seed=args.seed, drop_last=True)
    loader = torch.utils.data.DataLoader(windows.train_set, batch_size=args.batch_size // world, sampler=sampler,
                                         drop_last=True, num_workers=0)
    if len(loader) == 0:
        raise UsageError(f"--batch-size {args.batch_size} is larger than the {len(windows.train_set)} "
                         "training sequences")
    return Run(args, out, cfg, model, net, optimizer, sampler, loader, windows, rank, world, device)


def velocity_dropout_for(args, cfg: MDRNNConfig, from_checkpoint: bool) -> float:
    """--velocity-dropout, or its default: a resumed or fine-tuned checkpoint's own value (how it
    free-runs), else VELOCITY_DROPOUT for the velocity head; always 0 for the other heads."""
    if not cfg.velocity:
        return 0.0
    if args.velocity_dropout is not None:
        return float(args.velocity_dropout)
    return float(cfg.velocity_dropout) if from_checkpoint else VELOCITY_DROPOUT


def default_pose_noise(cfg: MDRNNConfig) -> float:
    """--pose-noise when it is not given: none for the velocity head (measured on real dance: 0.003
    cost 31 nats/frame, -222 against -253, and lost to constant velocity; on the synthetic set, on
    the blind windows alone, it made the free run slower, FID_k 3.3x against 1.8x after 4 epochs),
    POSE_NOISE otherwise."""
    return 0.0 if cfg.velocity else POSE_NOISE


def default_recovery(cfg: MDRNNConfig) -> float:
    """--recovery when it is not given: RECOVERY_FRACTION for the residual head (measured: every
    coupling at 0.69-0.85x the dataset's r instead of 0.27-0.88x, models/default.md), none for the
    velocity head (its real-dance recipe was measured without it)."""
    return 0.0 if cfg.velocity else RECOVERY_FRACTION


def make_recipe(args, windows: Windows, batches_per_epoch: int, device: torch.device, log,
                cfg: MDRNNConfig, body_range: dict) -> Recipe:
    """The per-update settings from the options (and the training data, for the drift noise's step)."""
    gt_frames, gen_max = parse_auto_condition(args.auto_condition) or (args.seq_len, 0)
    warmup_steps = args.auto_condition_warmup * batches_per_epoch
    walk_scale = drift_step_scale(args.pose_noise_walk, windows.dataset.split("train"), windows.norms, device)
    if gen_max:
        log(f"auto-conditioning: {gt_frames} true-input frames, then {gen_max} fed the model's own prediction"
            + (f", ramped over {args.auto_condition_warmup:g} epochs" if warmup_steps > 0 else ""))
    pose_noise = default_pose_noise(cfg) if args.pose_noise is None else args.pose_noise
    log(f"pose noise {pose_noise:g}" + (" (this head's default)" if args.pose_noise is None else ""))
    recovery = default_recovery(cfg) if args.recovery is None else args.recovery
    log(f"recovery demonstrations in {recovery:g} of the windows" + (" (this head's default)" if args.recovery is None else ""))
    span = normalise.pose_span(windows.norms.pose_min, windows.norms.pose_max)
    score = pool = None
    if args.free_run > 0:  # body_range: the run's facts' (run_facts), the training split's
        names = list(windows.dataset.feature_names)
        phase = getattr(args, "free_run_phase", 0.0)
        if phase > 0 and not {"beat_sin", "beat_cos"} <= set(names):
            raise UsageError(f"--free-run-phase needs a model that hears the beat (beat_sin, beat_cos); its features: {', '.join(names)}")
        beat_columns = (names.index("beat_sin"), names.index("beat_cos")) if phase > 0 else None
        score = FreeRunScore(span, windows.norms.pose_min, body_range["lo"], body_range["hi"], device,
                             getattr(args, "free_run_rhythm", 0.0), getattr(args, "free_run_still", 0.0),
                             phase, beat_columns)
        minutes = args.free_run_minutes
        log(f"free-run loss: weight {args.free_run:g} (body {args.free_run_body:g}" + (f", rhythm {score.rhythm:g}" if score.rhythm else "")
            + (f", phase {score.phase:g}" if score.phase else "")
            + (f", silence and noise kept at >= {score.still:g}x the dancer's speed" if score.still else "") + f"), {args.free_run_frames} frames scored after {args.free_run_lead} "
            "unscored, " + _free_run_source(minutes, args.free_run_lead + args.free_run_frames, args.free_run_hear)
            + (f", each dancer switched to another song in mid-dance with probability {args.free_run_switch:g} an update"
               if minutes > 0 and getattr(args, "free_run_switch", 0.0) > 0 else ""))
        if minutes > 0:
            # the sounds cost a feature extraction at start-up: only for a pool that will hear them
            sounds = pool_sounds(windows.norms.feature_norm, windows.dataset.feature_names) if args.free_run_hear else []
            pool = FreeRunPool([windows.norms.frames(r.motion, r.features) for r in windows.dataset.split("train")],
                               args.batch_size, minutes, device, sounds, args.free_run_hear,
                               getattr(args, "free_run_switch", 0.0))
    return Recipe(pose_noise, walk_scale, gt_frames, gen_max, warmup_steps, args.auto_condition_feed,
                  args.auto_condition_loss, cfg.velocity_dropout, recovery,
                  torch.as_tensor(span, dtype=torch.float32, device=device), args.free_run,
                  args.free_run_frames, args.free_run_lead, score, pool, args.free_run_body)


def _free_run_source(minutes: float, frames_per_update: int, hear: float) -> str:
    """Where the free runs start, in words, for the log."""
    if minutes <= 0:
        return "from a true moment of each window"
    heard = f", {hear:g} of the restarts then hearing another song, silence or noise" if hear > 0 else ""
    if minutes * 60 * FPS <= frames_per_update:
        return "from a true moment of a training recording every update" + heard
    return f"carried on across updates for up to {minutes:g} min" + heard


# --- the loop ------------------------------------------------------------------------------------

def epoch_loop(run: Run, recipe: Recipe, progress: Progress, rows: list[dict], facts: dict, t_start: float,
               budget_s: float, overall: OverallProgress) -> int:
    """Epochs until --epochs, --patience or budget_s seconds since t_start end the run; -> exit status.
    overall: the command's progress bar, moved on after each update and each epoch's end."""
    args = run.args
    status, out_of_time = 0, False
    while progress.epoch < args.epochs and progress.bad_epochs < args.patience and not out_of_time:
        t_epoch = time.monotonic()
        status, out_of_time, loss_sum, frame_sum = train_epoch(run, recipe, progress, t_start, budget_s, overall)
        if status:
            break
        progress.epoch += 1
        status = end_epoch(run, progress, rows, facts, loss_sum / max(frame_sum, 1.0), t_epoch)
        if status:
            break
        overall.epoch_done()
    if run.is_main and status == 0 and args.epochs > 0:
        why = ("time budget spent" if out_of_time else
               f"no improvement for {args.patience} epochs" if progress.bad_epochs >= args.patience else "epochs done")
        print(f"dancer train: {why} after epoch {progress.epoch}; best val NLL {progress.best_val:.3f}; best.pt is "
              "the epoch with the "
              + ("lowest validation NLL" if args.select == "nll" else "best free-run score (in range x speed match)")
              + f" -> {run.out / 'best.pt'}")
    return status


def train_epoch(run: Run, recipe: Recipe, progress: Progress, t_start: float, budget_s: float,
                overall: OverallProgress) -> tuple[int, bool, float, float]:
    """One pass over the training windows -> (status, out of time, summed NLL, summed frames), the
    sums over every rank. Status 1: a non-finite loss or gradient (nothing is stepped for it). Out
    of time: budget_s seconds since t_start are spent (the epoch ends after this update)."""
    args = run.args
    run.sampler.set_epoch(progress.epoch)
    for group in run.optimizer.param_groups:  # a function of the epoch alone, so --resume reproduces it
        group["lr"] = args.lr * args.lr_decay ** progress.epoch
    loss_sum, frame_sum = 0.0, 0.0
    for x, y in run.loader:
        g_loss, g_frames, g_bad = update(run, recipe, progress.step, x.to(run.device), y.to(run.device))
        if not math.isfinite(g_loss) or g_bad:
            print(f"dancer train: error: non-finite loss at epoch {progress.epoch + 1}, step {progress.step + 1} "
                  f"(try a lower --lr); kept the last good checkpoint in {run.out}", file=sys.stderr)
            return 1, False, loss_sum, frame_sum
        run.optimizer.step()
        progress.step += 1
        loss_sum, frame_sum = loss_sum + g_loss, frame_sum + g_frames
        overall.update_done(progress.epoch + 1, args.epochs, g_loss / g_frames)
        if time.monotonic() - t_start > budget_s:
            return 0, True, loss_sum, frame_sum
    return 0, False, loss_sum, frame_sum


def update(run: Run, recipe: Recipe, step: int, x: torch.Tensor, y: torch.Tensor) -> tuple[float, float, float]:
    """The gradient of one batch, clipped (the caller steps the optimiser) -> (summed NLL, frames,
    1.0 if the gradient is not finite), summed over every rank so that all stop together.
    x (B, T, POSE_DIM + F) inputs, y (B, T, POSE_DIM) next poses, normalised."""
    clean = x
    x, y = add_recovery(x, y, recipe.recovery, recipe.span)
    x, noise = add_pose_noise(x, recipe.pose_noise, recipe.walk_scale, run.device)
    gen_now = gen_frames_at(step, recipe.gen_max, recipe.warmup_steps)
    blind = torch.rand(x.shape[0], device=run.device) < recipe.velocity_dropout if recipe.velocity_dropout else None
    pi, mu, sigma = run.net(x, recipe.gt_frames, gen_now, noise, recipe.feed, blind)
    gen = gen_mask(y.shape[1], recipe.gt_frames, gen_now, run.device) if gen_now else None
    # nll-held's value is the NLL of every frame (only its gradient differs): one pass gives both
    held = recipe.gen_loss == "nll-held" and gen_now
    s, n = held_spread_loss(pi, mu, sigma, y, gen) if held else mdn_nll_sum(pi, mu, sigma, y)
    loss = s
    if recipe.gen_loss == "mse" and gen_now:
        scale = run.model.out_scale if run.cfg.standardise else torch.ones(y.shape[-1], device=run.device)
        loss, n = closed_loop_loss(pi, mu, sigma, y, gen, scale)
        s = s.detach()  # the logged train NLL stays the NLL of every frame
    run.optimizer.zero_grad(set_to_none=True)
    loss = loss / n
    if recipe.free_run > 0:  # the model's own rollout, scored on speed and shape (export/train/free_run_loss.py)
        if recipe.free_run_pool is not None:
            speed, body = recipe.free_run_pool.terms(run.model, recipe.free_run_score, recipe.free_run_frames,
                                                     recipe.free_run_lead)
        else:
            speed, body = free_run_terms(run.model, clean, recipe.free_run_score, recipe.free_run_frames,
                                         recipe.free_run_lead)
        loss = loss + recipe.free_run * (speed + recipe.free_run_body * body)
    loss.backward()
    grad_norm = nn.utils.clip_grad_norm_(run.model.parameters(), GRAD_CLIP_NORM)
    return tuple(distributed.all_sum([s.item(), float(n), float(not torch.isfinite(grad_norm))], run.world,
                                     run.device))


def end_epoch(run: Run, progress: Progress, rows: list[dict], facts: dict, train_nll: float, t_epoch: float) -> int:
    """Validate, run the closed-loop check, and (rank 0) write the checkpoints, metrics.csv and the
    learning curve; -> 1 on a non-finite validation NLL, else 0."""
    args, w = run.args, run.windows
    val_nll = validation_nll(run.model, w.val_set, args.batch_size, run.rank, run.world, run.device)
    val_shuf = validation_nll(run.model, w.val_shuffled, args.batch_size, run.rank, run.world, run.device)
    # Rank 0 alone: it writes the metrics, and the check is one small batch.
    lag_s = closed_loop.hand_flux_lag_s(w.dataset.manifest)
    check = (closed_loop.epoch_check(run.model, w.dataset.split("val"), w.norms, run.device, lag_s) if run.is_main
             else dict.fromkeys(("val_gen_hand_flux_r", "val_gen_hand_flux_r_shuffled_audio", "val_gen_in_range",
                                 "val_gen_speed_ratio")))
    if not math.isfinite(val_nll):
        print(f"dancer train: error: non-finite validation NLL at epoch {progress.epoch}; "
              f"kept the last good checkpoint in {run.out}", file=sys.stderr)
        return 1
    improved = val_nll < progress.best_val
    progress.best_val, progress.bad_epochs = (val_nll, 0) if improved else (progress.best_val, progress.bad_epochs + 1)
    score = closed_loop.select_score(args.select, val_nll, check["val_gen_in_range"], check["val_gen_speed_ratio"])
    selected = score > progress.best_score
    progress.best_score = score if selected else progress.best_score
    row = {"epoch": progress.epoch, "train_nll": train_nll, "val_nll": val_nll, "val_nll_shuffled_audio": val_shuf,
           **check, "seconds": time.monotonic() - t_epoch}
    rows.append(row)
    if run.is_main:
        write_epoch(run, progress, rows, facts, val_nll, selected)
    return 0


def write_epoch(run: Run, progress: Progress, rows: list[dict], facts: dict, val_nll: float, selected: bool) -> None:
    """best.pt (when this epoch is selected), last.pt, metrics.csv, learning_curve.png and the epoch's line."""
    from tqdm import tqdm

    ckpt = {"config": asdict(run.cfg), "model": run.model.state_dict(), "optimizer": run.optimizer.state_dict(),
            "epoch": progress.epoch, "step": progress.step, "best_val_nll": progress.best_val, "val_nll": val_nll,
            "best_select_score": progress.best_score, "select": run.args.select,
            "bad_epochs": progress.bad_epochs, "rng": {"torch": torch.get_rng_state()}, **facts}
    if selected:
        save_checkpoint(ckpt, run.out / "best.pt")
    save_checkpoint(ckpt, run.out / "last.pt")
    write_metrics(rows, run.out / "metrics.csv")
    plot_learning_curve(rows, run.out / "learning_curve.png")
    r = rows[-1]
    gen_r, gen_r_shuf = r["val_gen_hand_flux_r"], r["val_gen_hand_flux_r_shuffled_audio"]
    in_range, speed_ratio = r["val_gen_in_range"], r["val_gen_speed_ratio"]
    tqdm.write(f"epoch {r['epoch']}: train {r['train_nll']:.3f}  val {val_nll:.3f}  "
               f"shuffled audio {r['val_nll_shuffled_audio']:.3f} (gap {r['val_nll_shuffled_audio'] - val_nll:+.3f})"
               + (f"  free-run hand~flux r {gen_r:+.2f} (shuffled {gen_r_shuf:+.2f})" if gen_r is not None else "")
               + (f"  free-run in range {in_range:.2f}, speed x{speed_ratio:.2f}" if in_range is not None else "")
               + f"  {r['seconds']:.0f} s{'  *best' if selected else ''}")


@torch.no_grad()
def validation_nll(model: nn.Module, data: SequenceDataset, batch: int, rank: int, world: int,
                   device: torch.device) -> float:
    """Mean NLL per frame over `data`, each rank scoring every world-th window, summed exactly."""
    model.eval()
    total, frames = 0.0, 0
    idx = list(range(rank, len(data), world))
    for i in range(0, len(idx), batch):
        items = [data[j] for j in idx[i:i + batch]]
        x = torch.stack([a for a, _ in items]).to(device)
        y = torch.stack([b for _, b in items]).to(device)
        pi, mu, sigma, _ = model(x)
        s, n = mdn_nll_sum(pi, mu, sigma, y)
        total, frames = total + float(s), frames + n
    model.train()
    total, frames = distributed.all_sum([total, float(frames)], world, device)
    return total / max(frames, 1.0)
