"""`dancer train`: fit the LSTM-MDN on a dataset folder. Reads top to bottom: config, data, model,
optimiser, loop, evaluation, checkpoint.

    dancer train --data DIR --preset small|paper --out RUN_DIR [--epochs N] [--patience 10]
                 [--auto-condition GT,GEN [--auto-condition-warmup EPOCHS]] ...
    dancer train --data MY_DIR --init RUN/best.pt [--init-norms checkpoint|data] [--weight-decay W] ...
                 (fine-tune: the checkpoint's weights, config and normalisation; a fresh optimiser)
    torchrun --nproc-per-node N -m engine.cli train --data DIR ...   (the same command, distributed)

Writes RUN_DIR/best.pt (lowest validation NLL), last.pt (end of the latest epoch; --resume continues
from it), metrics.csv (epoch, train_nll, val_nll, val_nll_shuffled_audio, val_gen_hand_flux_r, seconds)
and learning_curve.png. NLL is nats per frame (summed over the 66 pose coordinates, normalised units).

`val_nll_shuffled_audio` scores the validation recordings with another validation recording's
audio features: the gap to `val_nll` is what the audio is worth to the model (> 0: it listens).
`val_gen_hand_flux_r` lets the model dance on its own: for the first GEN_CHECK_RECORDINGS validation
recordings it is primed with GEN_CHECK_PRIME_FRAMES true frames, then runs GEN_CHECK_FRAMES frames on
its own samples while hearing the recording's features, GEN_CHECK_SAMPLES times each, and the
column is the mean Pearson r of the generated hand speed with the high-band flux `lag` earlier
(export.measures.coupling_r; the lag is the dataset manifest's hand_speed~flux_high coupling lag,
else HAND_FLUX_LAG_S). `val_gen_hand_flux_r_shuffled_audio` is the same with another validation
recording's features heard and correlated: the control, since a free run that merely continues
its prime's energy trend can correlate with the true music without hearing it. Both are empty
when the validation recordings are too short. The synthetic data's own r is ~0.94 over whole
recordings; a model that ignores the audio scores about the same with either audio.

--auto-condition GT,GEN (Zhou et al. 2018): in every training sequence, GT frames whose input pose
is the truth alternate with GEN frames whose input pose is the model's own prediction from the
previous frame, so the model learns to recover from its own errors and must use the audio to know
where the dance goes. See `rollout`. --auto-condition-warmup E ramps GEN from 0 to its value
linearly over the first E epochs' worth of updates.

Under torchrun (WORLD_SIZE > 1) the same loop runs DistributedDataParallel (gloo on CPU, nccl on
CUDA); --batch-size stays the *global* batch, split evenly over ranks, so a run gives the same
updates at any world size up to float rounding. Rank 0 alone writes files.

The defaults are the recipe chosen by measuring free-running generation (models/default.md has the
table of every experiment): batch 8 sequences of 300 frames (10 s) every 20 frames, Adam at 1e-3
decayed by 0.9 per epoch, pose noise 0.003, the small preset's residual standardised head. On the
synthetic dataset (47 training recordings of 1800 frames) an epoch is 3525 windows, 1.06 M frames,
~70 s at one thread on a 2-core Xeon (AVX-512, AMX), so 30 epochs are ~35 minutes. Measured against
it, at the same 14-minute budget: 100-frame sequences gave 4x the FID_k of the free runs (x120 vs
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
import csv
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from engine import normalise
from engine.errors import UsageError
from engine.plausibility import fit_body_range
from export import measures
from export.dataset import FPS, SequenceDataset, fit_norms, load_dataset, with_features_of
from export.model import MDRNN, PRESETS, MDRNNConfig, count_parameters, mdn_nll_sum

SAMPLE_RATE = 44_100  # Hz, the features' core rate (engine.features.SAMPLE_RATE)
PRIME_FRAMES = 300  # frames of a held-out recording stored as the model's prime (10 s at 30 Hz)
GRAD_CLIP_NORM = 1.0  # global L2 norm; LSTM-MDN losses spike when a sigma collapses
METRIC_FIELDS = ("epoch", "train_nll", "val_nll", "val_nll_shuffled_audio", "val_gen_hand_flux_r",
                 "val_gen_hand_flux_r_shuffled_audio", "val_gen_in_range", "val_gen_speed_ratio", "seconds")
GEN_CHECK_RECORDINGS = 2  # validation recordings danced freely after each epoch (one batch, ~1 s)
GEN_CHECK_PRIME_FRAMES = 60  # 2 s of true frames before free running
GEN_CHECK_FRAMES = 300  # 10 s of free running: long enough for several flux swings at 1 s smoothing
GEN_CHECK_SAMPLES = 8  # free runs per recording, one batch: one 10 s run's r varies by ~±0.4 between draws
GEN_CHECK_SEED = 0  # its own generator: the check never moves the training RNG stream
CLOSED_LOOP_CHECK_FRAMES = 900  # 30 s of the bare model on its own samples: does it stay in range?
HAND_FLUX_LAG_S = 0.3  # a dancer's reaction lag, the synthetic data's (manifest couplings) when absent


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (manifest.json, motion/, audio/)")
    parser.add_argument("--preset", default="small", help=f"model size: {', '.join(PRESETS)} (default small)")
    parser.add_argument("--features", default=",".join(normalise.FEATURE_NAMES), metavar="NAME,NAME,...",
                        help="the audio features the model hears, in order (default pulse_clarity,flux_low,"
                             "flux_high; the beat: add beat_sin,beat_cos); written into the model's metadata")
    parser.add_argument("--out", required=True, help="run folder for checkpoints, metrics and plots")
    parser.add_argument("--epochs", type=int, default=30, help="most epochs to run (default 30)")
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
    parser.add_argument("--weight-decay", type=float, default=0.0,
                        help="AdamW decoupled weight decay (default 0: plain Adam); regularises a fine-tune on a "
                             "few recordings")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads per process (default 1)")
    parser.add_argument("--pose-noise", type=float, default=0.003,
                        help="std of Gaussian noise on input poses, normalised units (default 0.003)")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="wall-clock budget; training ends gracefully when it is spent")
    parser.add_argument("--auto-condition", default=None, metavar="GT,GEN",
                        help="auto-conditioning: alternate GT true-input frames with GEN frames fed the model's "
                             "own prediction, e.g. 5,5 (default off)")
    parser.add_argument("--pose-noise-walk", type=float, default=0.0, metavar="S",
                        help="drift noise on input poses: an OU walk (1 s memory) whose per-frame step is S x each "
                             "coordinate's per-frame change; targets stay clean (default 0: off)")
    parser.add_argument("--select", choices=("nll", "free-run"), default="nll",
                        help="which epoch becomes best.pt: the lowest validation NLL (default) or the best "
                             "free-run score of the closed-loop check")
    parser.add_argument("--yaw-augment", action=argparse.BooleanOptionalAction, default=False,
                        help="rotate every training window about the vertical by a random angle, and fit the pose "
                             "range over every heading (export/augment.py)")
    parser.add_argument("--auto-condition-feed", choices=("mean", "sample"), default="mean",
                        help="what a GEN frame is fed: the most likely component's mean plus pose noise "
                             "(default), or a draw from the mixture as generation feeds back")
    parser.add_argument("--auto-condition-loss", choices=("nll", "mse"), default="nll",
                        help="how GEN frames are scored: the mixture NLL like every frame (default), or the squared "
                             "error of the mixture mean in units of the per-frame change (spreads learned on GT frames only)")
    parser.add_argument("--auto-condition-warmup", type=float, default=0.0, metavar="EPOCHS",
                        help="ramp GEN linearly from 0 to its value over this many epochs of updates (default 0)")


# --- distributed -------------------------------------------------------------------------------

def _dist_setup(device_arg: str) -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device_arg not in ("auto", "cpu", "cuda"):
        raise UsageError(f"--device {device_arg!r}: choose auto, cpu or cuda")
    if device_arg == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: no CUDA device is available")
    use_cuda = device_arg == "cuda" or (device_arg == "auto" and torch.cuda.is_available())
    device = torch.device("cuda", local_rank) if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(device)
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
    return rank, world, device


def _all_sum(values: list[float], world: int, device: torch.device) -> list[float]:
    if world == 1:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=device)
    torch.distributed.all_reduce(t)
    return t.tolist()


# --- auto-conditioning -------------------------------------------------------------------------

def mode_mean(pi_logits: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """The mean of the most likely component: pi_logits (B, K), mu (B, K, D) -> (B, D)."""
    k = pi_logits.argmax(dim=-1)
    return mu[torch.arange(mu.shape[0], device=mu.device), k]


def mixture_sample(pi_logits: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """One draw of the mixture, as the engine's sampler makes it at temperature 1:
    pi_logits (B, K), mu (B, K, D), sigma (B, K, D) -> (B, D). Uses torch's global generator."""
    k = torch.multinomial(torch.softmax(pi_logits, dim=-1), 1)[:, 0]
    rows = torch.arange(mu.shape[0], device=mu.device)
    return mu[rows, k] + sigma[rows, k] * torch.randn_like(mu[:, 0])


def rollout(model: MDRNN, x: torch.Tensor, gt_frames: int, gen_frames: int,
            noise: torch.Tensor | None = None, feed: str = "mean"):
    """Auto-conditioned forward: x (B, T, 69) -> pi_logits (B, T, K), mu (B, T, K, 66), sigma (B, T, K, 66).

    Frames cycle GT, GEN: frame t is a GEN frame when t mod (gt + gen) >= gt (frame 0 is always GT).
    A GT frame's input is x[:, t] as given (the true pose, plus its pose noise); a GEN frame's pose
    is the model's own prediction for it made at frame t - 1, plus `noise[:, t]` (B, T, 66), the
    same pose noise a GT frame gets; its features stay x[:, t, 66:], the audio the model hears.
    The outputs score the true next pose at every frame, GT and GEN alike, as in plain training.

    The prediction fed back is the mean of the most likely component, not a sample: it is the
    mixture's best single guess (what Zhou et al. feed, from a regression net), it draws no random
    numbers (so the RNG stream, and with GEN = 0 the whole run, is the plain run's bit for bit), and
    sampling noise enters anyway through the pose noise added to it. It is detached: the gradient
    reaches the recurrent state through the LSTM as usual, but the loss cannot push predictions
    towards poses that are merely easy to continue from (the scheduled-sampling choice, Bengio et
    al. 2015). GT stretches run as one nn.LSTM call each; only GEN frames step (small preset, batch
    32 x 300 frames, 5,5: 1.7x the plain update's time).
    With gen_frames == 0 this is exactly `model(x)`.
    """
    if gen_frames == 0:
        pi, mu, sigma, _ = model(x)
        return pi, mu, sigma
    pis, mus, sigmas = [], [], []
    state = None
    n_frames = x.shape[1]
    t = 0
    while t < n_frames:
        end = min(t + gt_frames, n_frames)
        pi, mu, sigma, state = model(x[:, t:end], state)
        pis.append(pi), mus.append(mu), sigmas.append(sigma)
        last_pi, last_mu, last_sigma = pi[:, -1], mu[:, -1], sigma[:, -1]
        t = min(end + gen_frames, n_frames)
        for u in range(end, t):  # the GEN stretch
            if feed == "sample":  # what generation feeds back: a draw, sampling noise included
                pose = mixture_sample(last_pi, last_mu, last_sigma).detach()
            else:
                pose = mode_mean(last_pi, last_mu).detach()
            if noise is not None and feed != "sample":
                pose = pose + noise[:, u]
            last_pi, last_mu, last_sigma, state = model.step(torch.cat([pose, x[:, u, pose.shape[-1]:]], dim=-1), state)
            pis.append(last_pi.unsqueeze(1)), mus.append(last_mu.unsqueeze(1)), sigmas.append(last_sigma.unsqueeze(1))
    return torch.cat(pis, dim=1), torch.cat(mus, dim=1), torch.cat(sigmas, dim=1)


WALK_TAU_FRAMES = 30.0  # frames: the drift noise's memory (1 s), a free run's error accumulates over ~that


def drift_noise(shape, step_scale: torch.Tensor, tau_frames: float = WALK_TAU_FRAMES, device=None) -> torch.Tensor:
    """Drift noise (B, T, D) for `--pose-noise-walk`: per window and coordinate, an
    Ornstein-Uhlenbeck walk d_t = a d_{t-1} + step_scale * N(0, 1), a = exp(-1 / tau_frames), started
    from its stationary spread. It is what sampling errors add up to when a model is fed its own
    poses: slow, correlated, growing over tens of frames, unlike i.i.d. noise, which an LSTM can
    average away. Added to the input poses with the targets left clean, it teaches the mean to steer
    a drifted pose back (the model cannot copy its input; it must know where the dance should be).
    step_scale (D,) normalised units per frame (train.py: --pose-noise-walk x the per-frame change)."""
    b, t = shape
    a = math.exp(-1.0 / tau_frames)
    steps = torch.randn(b, t, step_scale.shape[0], device=device) * step_scale
    out = torch.empty_like(steps)
    out[:, 0] = steps[:, 0] / math.sqrt(1.0 - a * a)  # stationary start
    for i in range(1, t):
        out[:, i] = a * out[:, i - 1] + steps[:, i]
    return out


def select_score(select: str, val_nll: float, in_range: float | None, speed_ratio: float | None) -> float:
    """Which epoch becomes best.pt (higher is better). "nll": the lowest validation NLL. "free-run":
    the closed-loop check, in_range x min(speed ratio, 1 / speed ratio), so a frozen or jittering
    model that stays in range by barely moving scores low; NLL breaks ties (it is -inf without the
    check, when no validation recording is long enough, and then NLL alone decides). Not the
    default: longer teacher-forced training lowered the validation NLL while this check got worse
    (in range 0.53 at epoch 12, 0.19 at epoch 32 of the default recipe), yet `dancer evaluate`
    under the engine's rules found the epoch-32 model resetting less (6.2 against 7.9 a minute) and
    closer by FID_k (29x against 31x): 16 bare 30 s runs are too few to choose an epoch by."""
    if select == "nll" or in_range is None or speed_ratio is None or not speed_ratio > 0:
        return -val_nll if select == "nll" else -1e9 - val_nll
    return in_range * min(speed_ratio, 1.0 / speed_ratio) - 1e-6 * val_nll


def gen_mask(n_frames: int, gt_frames: int, gen_frames: int, device=None) -> torch.Tensor:
    """(n_frames,) bool: which frames of `rollout`'s cycle are GEN frames (fed the model's own pose)."""
    t = torch.arange(n_frames, device=device)
    return (t % (gt_frames + gen_frames)) >= gt_frames if gen_frames else torch.zeros(n_frames, dtype=torch.bool, device=device)


def closed_loop_loss(pi_logits, mu, sigma, target, gen: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, int]:
    """(summed loss, frames) for --auto-condition-loss mse: the mixture NLL on GT frames, and on GEN
    frames (`gen` (T,) bool) half the squared error of the mixture's mean in units of `scale` (66,),
    each coordinate's per-frame change (Zhou et al.'s regression loss). Why not the NLL there too:
    from its own drifted pose the true next pose is far, and the NLL answers by widening every sigma,
    which sampling then feeds back as noise (measured: in-range fraction of 30 s free runs 0.64 ->
    0.01 after one epoch of NLL-scored sampled feedback). The spreads are learned from true history
    only; the means also learn to steer back.
    pi_logits (B, T, K), mu (B, T, K, D), sigma (B, T, K, D), target (B, T, D)."""
    nll_sum, n_gt = mdn_nll_sum(pi_logits[:, ~gen], mu[:, ~gen], sigma[:, ~gen], target[:, ~gen])
    if not bool(gen.any()):
        return nll_sum, n_gt
    w = torch.softmax(pi_logits[:, gen], dim=-1).unsqueeze(-1)
    mean = (w * mu[:, gen]).sum(-2)
    mse_sum = 0.5 * (((mean - target[:, gen]) / scale) ** 2).sum()
    return nll_sum + mse_sum, n_gt + int(gen.sum()) * target.shape[0]


class Rollout(nn.Module):
    """`rollout` as one module call, so DistributedDataParallel sees one forward per update."""

    def __init__(self, model: MDRNN):
        super().__init__()
        self.model = model

    def forward(self, x, gt_frames: int, gen_frames: int, noise=None, feed: str = "mean"):
        return rollout(self.model, x, gt_frames, gen_frames, noise, feed)


def parse_auto_condition(text: str | None) -> tuple[int, int] | None:
    """'GT,GEN' -> (gt >= 1, gen >= 0); None -> None (off). UsageError for anything else."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        gt, gen = (int(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        gt = gen = None
    if gt is None or gt < 1 or gen < 0:
        raise UsageError(f"--auto-condition {text!r}: give GT,GEN frame counts, GT >= 1 and GEN >= 0 (e.g. 5,5)")
    return gt, gen


def gen_frames_at(step: int, gen_frames: int, warmup_steps: float) -> int:
    """GEN length for update `step` (0-based): linear from 0 to gen_frames over warmup_steps updates."""
    if warmup_steps <= 0:
        return gen_frames
    return int(math.floor(gen_frames * min(1.0, step / warmup_steps) + 0.5))


# --- evaluation --------------------------------------------------------------------------------

def _hand_flux_lag_s(manifest: dict) -> float:
    for c in manifest.get("couplings") or []:
        if isinstance(c, dict) and c.get("measure") == "hand_speed" and c.get("feature") == "flux_high":
            return float(c.get("lag_s", HAND_FLUX_LAG_S))
    return HAND_FLUX_LAG_S


def free_run_start(recording, span: int) -> int:
    """First frame of a free run's span-frame segment of `recording` (prime included): at
    measures.VALID_FROM_FRAME where it fits (features before it cover silence), else at the end."""
    return min(measures.VALID_FROM_FRAME, recording.n_frames - span)


@torch.no_grad()
def free_run(model: MDRNN, recordings, norms, device: torch.device, prime_frames: int = GEN_CHECK_PRIME_FRAMES,
             gen_frames: int = GEN_CHECK_FRAMES, seed: int = GEN_CHECK_SEED):
    """Prime on true frames, then dance on the model's own samples while hearing the true features.

    recordings: each at least prime_frames + gen_frames long. The segment starts at
    measures.VALID_FROM_FRAME where it fits (features before it cover silence), else at the end.
    Returns (motion (N, gen_frames, 22, 3) metres, features (N, gen_frames, 3) raw, valid_from)
    with valid_from the first generated frame whose features are valid for every recording.
    """
    was_training = model.training
    model.eval()
    span = prime_frames + gen_frames
    starts = [free_run_start(r, span) for r in recordings]
    frames = torch.stack([torch.from_numpy(norms.frames(r.motion[s:s + span], r.features[s:s + span]))
                          for r, s in zip(recordings, starts)]).to(device)
    gen = torch.Generator(device=device).manual_seed(seed)
    pi, mu, sigma, state = model(frames[:, :prime_frames])
    pi, mu, sigma = pi[:, -1], mu[:, -1], sigma[:, -1]
    rows = torch.arange(len(recordings), device=device)
    poses = []
    for t in range(prime_frames, span):
        k = torch.multinomial(torch.softmax(pi, dim=-1), 1, generator=gen)[:, 0]
        pose = mu[rows, k] + sigma[rows, k] * torch.randn(mu.shape[0], mu.shape[-1], generator=gen, device=device)
        poses.append(pose)
        pi, mu, sigma, state = model.step(torch.cat([pose, frames[:, t, pose.shape[-1]:]], dim=-1), state)
    model.train(was_training)
    units = torch.stack(poses, dim=1).cpu().numpy()
    motion = normalise.unit_to_pose(units, norms.pose_min, norms.pose_max).reshape(len(recordings), gen_frames, 22, 3)
    feats = np.stack([r.features[s + prime_frames:s + span] for r, s in zip(recordings, starts)])
    valid_from = max(0, max(measures.VALID_FROM_FRAME - (s + prime_frames) for s in starts))
    return motion, feats, valid_from


def gen_hand_flux_r(model: MDRNN, recordings, norms, device: torch.device, lag_s: float = HAND_FLUX_LAG_S,
                    prime_frames: int = GEN_CHECK_PRIME_FRAMES, gen_frames: int = GEN_CHECK_FRAMES,
                    n_recordings: int = GEN_CHECK_RECORDINGS, samples: int = GEN_CHECK_SAMPLES,
                    shuffled: bool = False) -> float | None:
    """Mean r(generated hand speed, heard high-band flux lag_s earlier) over `samples` free runs of
    each of the first `n_recordings` long enough; None if none is. `shuffled`: each hears (and is
    correlated with) the next validation recording's features instead of its own."""
    long_enough = [r for r in recordings if r.n_frames >= prime_frames + gen_frames]
    recs = long_enough[:n_recordings]
    if not recs:
        return None
    if shuffled:
        recs = with_features_of(recs, long_enough)
    motion, feats, valid_from = free_run(model, [r for r in recs for _ in range(samples)], norms, device,
                                         prime_frames, gen_frames)
    rs = [measures.coupling_r(m, f, "hand_speed", "flux_high", fps=FPS, lag_s=lag_s, valid_from=valid_from)
          for m, f in zip(motion, feats)]
    return float(np.mean(rs))


def closed_loop_check(model: MDRNN, recordings, norms, device: torch.device,
                      gen_frames: int = CLOSED_LOOP_CHECK_FRAMES, n_recordings: int = GEN_CHECK_RECORDINGS,
                      samples: int = GEN_CHECK_SAMPLES) -> tuple[float | None, float | None]:
    """The bare model danced freely for gen_frames on each of the first n_recordings validation
    recordings long enough, `samples` draws each (no reset rule) -> (in_range, speed_ratio):
    the fraction of generated frames within the engine's divergence margin (engine.loop.good_rows),
    and the median over runs of (mean joint speed of the generated frames up to the first one out
    of range) / (the recording's own mean joint speed over the same span). (None, None) when no
    recording is long enough."""
    from engine.loop import good_rows, margin_units

    long_enough = [r for r in recordings if r.n_frames >= GEN_CHECK_PRIME_FRAMES + gen_frames]
    recs = long_enough[:n_recordings]
    if not recs:
        return None, None
    runs = [r for r in recs for _ in range(samples)]
    motion, _, _ = free_run(model, runs, norms, device, GEN_CHECK_PRIME_FRAMES, gen_frames)
    units = normalise.pose_to_unit(motion.reshape(-1, 66), norms.pose_min, norms.pose_max)
    margin = margin_units(norms.pose_min, norms.pose_max)
    inside = good_rows(units, margin, np.zeros(len(units), bool)).reshape(len(runs), gen_frames)
    ratios = []
    for m, r, ok in zip(motion, runs, inside):
        n = int(np.argmin(ok)) if not ok.all() else len(ok)
        if n < 2:
            ratios.append(0.0)
            continue
        start = free_run_start(r, GEN_CHECK_PRIME_FRAMES + gen_frames) + GEN_CHECK_PRIME_FRAMES
        true = r.motion[start:start + n]
        speed = lambda x: float(np.linalg.norm(np.diff(x, axis=0), axis=-1).mean())  # noqa: E731
        ratios.append(speed(m[:n]) / max(speed(true), 1e-9))
    return float(inside.mean()), float(np.median(ratios))


@torch.no_grad()
def evaluate(model: nn.Module, data: SequenceDataset, batch: int, rank: int, world: int,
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
    total, frames = _all_sum([total, float(frames)], world, device)
    return total / max(frames, 1.0)


# --- files -------------------------------------------------------------------------------------

def _save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)  # a crash mid-write never leaves a broken checkpoint under the real name


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(epochs, [r["train_nll"] for r in rows], "o-", label="train")
    ax.plot(epochs, [r["val_nll"] for r in rows], "o-", label="validation")
    ax.plot(epochs, [r["val_nll_shuffled_audio"] for r in rows], "o--", label="validation, shuffled audio")
    ax.set_xlabel("epoch")
    ax.set_ylabel("NLL per frame (nats)")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    ax2 = None
    for key, style, label in (("val_gen_hand_flux_r", "s:", "free-run r(hand speed, flux_high)"),
                              ("val_gen_hand_flux_r_shuffled_audio", "x:", "same, shuffled audio")):
        gen = [(r["epoch"], r[key]) for r in rows if r.get(key) is not None]
        if gen:  # the free-running check on its own scale, -1..1
            ax2 = ax2 or ax.twinx()
            ax2.plot(*zip(*gen), style, label=label)
    if ax2 is not None:
        ax2.set_ylim(-1, 1)
        ax2.set_ylabel("Pearson r")
        ax2.legend(loc="upper right")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def _read_metrics(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: (int(v) if k == "epoch" else None if v in (None, "") else float(v)) for k, v in row.items()}
                for row in csv.DictReader(f)]


def _write_metrics(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_FIELDS, restval="")
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)


def _load_init(path: str) -> dict:
    """A checkpoint for --init (best.pt / last.pt of `dancer train`, or an exported .onnx); UsageError when unusable."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--init: {p} does not exist (a RUN_DIR/best.pt of dancer train, or a model .onnx)")
    if p.suffix.lower() == ".onnx":  # e.g. the shipped models/default.onnx: weights rebuilt and checked
        from export.onnx_import import checkpoint_from_onnx

        return checkpoint_from_onnx(p)
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a file that is not a checkpoint
        raise UsageError(f"--init: {p} is not a readable checkpoint ({type(exc).__name__})") from None
    missing = [k for k in ("config", "model", "pose_min", "pose_max", "feature_norm") if k not in ckpt]
    if missing:
        raise UsageError(f"--init: {p} lacks {', '.join(missing)} (not a dancer train checkpoint)")
    return ckpt


def _log_range(log, train, norms, source: str) -> None:
    """Say how much of the new training data lies outside the kept pose range (units outside 0..1)."""
    poses = np.concatenate([r.motion.reshape(-1, 66) for r in train])
    units = normalise.pose_to_unit(poses, norms.pose_min, norms.pose_max)
    outside = float(np.mean((units < 0) | (units > 1)))
    log(f"dancer train: {100 * outside:.1f} % of the training coordinates lie outside {source}'s pose range"
        + (" (the engine resets a dancer that leaves it by more than its margin: consider --init-norms data)"
           if outside > 0.01 else ""))


def _prime(dataset, test, val) -> dict:
    """The first PRIME_FRAMES frames of a held-out recording: poses (300, 66) metres, raw features (300, 3)."""
    source = (test or val)[0]
    n = min(PRIME_FRAMES, source.n_frames)
    return {"source": source.id,
            "poses": source.motion[:n].reshape(n, 66).astype(np.float64).tolist(),
            "features": source.features[:n].astype(np.float64).tolist()}


# --- the command -------------------------------------------------------------------------------

def _check_args(args: argparse.Namespace) -> None:
    if args.preset not in PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose from {', '.join(PRESETS)}")
    for name in ("epochs", "batch_size", "seq_len", "stride", "threads"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be at least 1")
    if args.patience < 1:
        raise UsageError("--patience must be at least 1")
    if not (args.lr > 0 and math.isfinite(args.lr)):
        raise UsageError("--lr must be a positive number")
    if not (0 < args.lr_decay <= 1):
        raise UsageError("--lr-decay must be in (0, 1]")
    if not (args.pose_noise >= 0 and math.isfinite(args.pose_noise)):
        raise UsageError("--pose-noise must be a non-negative number")
    if not (args.pose_noise_walk >= 0 and math.isfinite(args.pose_noise_walk)):
        raise UsageError("--pose-noise-walk must be a non-negative number")
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise UsageError("--max-minutes must be positive")
    parse_auto_condition(args.auto_condition)
    if not (args.auto_condition_warmup >= 0 and math.isfinite(args.auto_condition_warmup)):
        raise UsageError("--auto-condition-warmup must be a non-negative number of epochs")
    if not (args.weight_decay >= 0 and math.isfinite(args.weight_decay)):
        raise UsageError("--weight-decay must be a non-negative number")
    if args.init is not None and args.resume:
        raise UsageError("--init starts a new run from a checkpoint, --resume continues this one: give one")


def main(args: argparse.Namespace) -> int:
    # Run in-process (tests, notebooks), the global torch settings below must not leak out.
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    try:
        return _train(args)
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)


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


def _train(args: argparse.Namespace) -> int:
    _check_args(args)
    feature_names = _feature_names(getattr(args, "features", ",".join(normalise.FEATURE_NAMES)))
    out = Path(args.out)
    if args.resume and not (out / "last.pt").is_file():
        raise UsageError(f"--resume: {out / 'last.pt'} does not exist")
    t_start = time.monotonic()
    rank, world, device = _dist_setup(args.device)
    if args.batch_size % world:
        raise UsageError(f"--batch-size {args.batch_size} must divide evenly over {world} processes")
    is_main = rank == 0
    log = print if is_main else (lambda *a, **k: None)

    # Determinism: same seed, same thread count, same device -> the same run, bit for bit on CPU.
    torch.set_num_threads(args.threads)
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)

    # --- data
    if world > 1 and not is_main:
        torch.distributed.barrier()  # rank 0 fills the feature cache first; the others then read it
    dataset = load_dataset(args.data, progress=is_main, features=feature_names)
    if world > 1 and is_main:
        torch.distributed.barrier()
    train, val, test = dataset.split("train"), dataset.split("val"), dataset.split("test")
    if not val:
        raise UsageError(f"{dataset.path / 'manifest.json'}: no recordings with split 'val'")
    resume_ckpt = torch.load(out / "last.pt", map_location="cpu", weights_only=True) if args.resume else None
    init_ckpt = _load_init(args.init) if args.init is not None else None
    norms = fit_norms(train, feature_names, yaw_augment=args.yaw_augment)
    kept = resume_ckpt if resume_ckpt is not None else init_ckpt if args.init_norms == "checkpoint" else None
    if kept is not None:  # the stored normalisation: a resumed or fine-tuned run scales as the weights expect
        norms.pose_min = np.asarray(kept["pose_min"])
        norms.pose_max = np.asarray(kept["pose_max"])
        norms.feature_norm = kept["feature_norm"]
    if init_ckpt is not None:
        _log_range(log, train, norms, args.init)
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

    # --- model and optimiser
    source = resume_ckpt if resume_ckpt is not None else init_ckpt
    cfg = MDRNNConfig(**source["config"]) if source is not None else PRESETS[args.preset]
    if source is not None and list(source.get("features", normalise.FEATURE_NAMES)) != feature_names:
        raise UsageError(f"--features {','.join(feature_names)}: the checkpoint was trained on "
                         f"{','.join(source.get('features', normalise.FEATURE_NAMES))}")
    if source is None:  # the input width follows the feature list (66 pose values + F features)
        cfg = MDRNNConfig(**{**asdict(cfg), "n_inputs": 66 + len(feature_names)})
    if resume_ckpt is not None and cfg.preset != args.preset:
        raise UsageError(f"--resume: {out / 'last.pt'} holds preset {cfg.preset!r}, not {args.preset!r}")
    model = MDRNN(cfg)
    if init_ckpt is not None:  # weights and input/output scales: the pretrained function, unchanged
        model.load_state_dict(init_ckpt["model"])
        log(f"dancer train: fine-tuning {args.init} (preset {cfg.preset}, epoch {init_ckpt.get('epoch')}, "
            f"{args.init_norms} normalisation)")
    if source is None:  # fixed training-set scales (resume, init: they come with the state dict)
        frames = [norms.frames(r.motion, r.features) for r in train]
        model.set_scales(np.concatenate([f[:-1] for f in frames]), np.concatenate([f[1:, :66] for f in frames]))
    model = model.to(device)
    optimizer = (torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
                 if args.weight_decay > 0 else torch.optim.Adam(model.parameters(), lr=args.lr))
    epoch, step, best_val, bad_epochs, best_score = 0, 0, math.inf, 0, -math.inf
    if resume_ckpt is not None:
        model.load_state_dict(resume_ckpt["model"])
        optimizer.load_state_dict(resume_ckpt["optimizer"])
        for group in optimizer.param_groups:
            group["lr"] = args.lr  # --lr on a resumed run sets the new rate
        epoch, step = resume_ckpt["epoch"], resume_ckpt["step"]
        best_val, bad_epochs = resume_ckpt["best_val_nll"], resume_ckpt.get("bad_epochs", 0)
        best_score = resume_ckpt.get("best_select_score", -math.inf)
        torch.set_rng_state(resume_ckpt["rng"]["torch"])
    log(f"dancer train: preset {cfg.preset}, {count_parameters(model):,} parameters, hidden {list(cfg.hidden)}, "
        f"K={cfg.mixtures}; {len(train_set)} training sequences of {args.seq_len} frames (stride {args.stride}), "
        f"{len(val_set)} validation; device {device}, {world} process(es), {args.threads} thread(s) each")
    # DDP wraps the rollout, not the model: an auto-conditioned update calls the model many times.
    net = Rollout(model)
    ddp = (nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
           if world > 1 else net)
    # The same permutation at any world size (DistributedSampler with one replica when alone):
    # rank r's batch i holds global batch i's windows r, r + world, ..., so updates do not depend on it.
    sampler = torch.utils.data.DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True,
                                                  seed=args.seed, drop_last=True)
    loader = torch.utils.data.DataLoader(train_set, batch_size=args.batch_size // world, sampler=sampler,
                                         drop_last=True, num_workers=0)
    if len(loader) == 0:
        raise UsageError(f"--batch-size {args.batch_size} is larger than the {len(train_set)} training sequences")

    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.csv"
    rows = [r for r in _read_metrics(metrics_path) if r["epoch"] <= epoch] if args.resume else []
    static = {"fps": FPS, "sample_rate": SAMPLE_RATE, "features": list(feature_names),
              "pose_min": [float(v) for v in norms.pose_min], "pose_max": [float(v) for v in norms.pose_max],
              "feature_norm": norms.feature_norm,
              "dataset": {"id": dataset.id, "path": str(dataset.path.resolve()), "splits": dataset.splits()},
              "prime": _prime(dataset, test, val), "args": dict(vars(args)),
              # the body shapes training holds: the engine's plausibility rule (engine.plausibility)
              "body_range": fit_body_range(np.concatenate([r.motion.reshape(-1, 66) for r in train]))}
    budget_s = args.max_minutes * 60.0 if args.max_minutes is not None else math.inf
    walk_scale = None
    if args.pose_noise_walk > 0:  # the drift noise's step: S x each coordinate's per-frame change (units)
        step_std = np.concatenate([np.diff(norms.frames(r.motion, r.features)[:, :66], axis=0) for r in train]).std(0)
        walk_scale = torch.as_tensor(args.pose_noise_walk * np.maximum(step_std, 1e-4), dtype=torch.float32,
                                     device=device)
    gt_frames, gen_max = parse_auto_condition(args.auto_condition) or (args.seq_len, 0)
    warmup_steps = args.auto_condition_warmup * len(loader)
    hand_flux_lag_s = _hand_flux_lag_s(dataset.manifest)
    if gen_max:
        log(f"auto-conditioning: {gt_frames} true-input frames, then {gen_max} fed the model's own prediction"
            + (f", ramped over {args.auto_condition_warmup:g} epochs" if warmup_steps > 0 else ""))

    from tqdm import tqdm

    status = 0
    out_of_time = False
    while epoch < args.epochs and bad_epochs < args.patience and not out_of_time:
        t_epoch = time.monotonic()
        sampler.set_epoch(epoch)
        for group in optimizer.param_groups:  # a function of the epoch alone, so --resume reproduces it
            group["lr"] = args.lr * args.lr_decay ** epoch
        loss_sum, frame_sum = 0.0, 0.0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{args.epochs}", unit="batch", disable=not is_main,
                   leave=False, dynamic_ncols=True)
        for x, y in bar:
            x, y = x.to(device), y.to(device)
            noise = None
            if args.pose_noise > 0:  # lean less on exact history, more on the audio (docs/audio-matters.md)
                noise = args.pose_noise * torch.randn_like(x[..., :66])
            if args.pose_noise_walk > 0:  # the drift a free run accumulates, which the model must undo
                walk = drift_noise(x.shape[:-1], walk_scale, WALK_TAU_FRAMES, device)
                noise = walk if noise is None else noise + walk
            if noise is not None:
                x = torch.cat([x[..., :66] + noise, x[..., 66:]], dim=-1)
            gen_now = gen_frames_at(step, gen_max, warmup_steps)
            pi, mu, sigma = ddp(x, gt_frames, gen_now, noise, args.auto_condition_feed)
            s, n = mdn_nll_sum(pi, mu, sigma, y)
            loss = s
            if args.auto_condition_loss == "mse" and gen_now:
                scale = model.out_scale if cfg.standardise else torch.ones(y.shape[-1], device=device)
                loss, n = closed_loop_loss(pi, mu, sigma, y, gen_mask(y.shape[1], gt_frames, gen_now, device), scale)
                s = s.detach()  # the logged train NLL stays the NLL of every frame
            optimizer.zero_grad(set_to_none=True)
            (loss / n).backward()
            grad_norm = nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP_NORM)
            # Every rank sees the same global numbers, so all stop together on a non-finite loss.
            g_loss, g_frames, g_bad = _all_sum([s.item(), float(n), float(not torch.isfinite(grad_norm))],
                                               world, device)
            if not math.isfinite(g_loss) or g_bad:
                bar.close()
                print(f"dancer train: error: non-finite loss at epoch {epoch + 1}, step {step + 1} "
                      f"(try a lower --lr); kept the last good checkpoint in {out}", file=sys.stderr)
                status = 1
                break
            optimizer.step()
            step += 1
            loss_sum, frame_sum = loss_sum + g_loss, frame_sum + g_frames
            if is_main:
                bar.set_postfix(nll=f"{g_loss / g_frames:.2f}", refresh=False)
            if time.monotonic() - t_start > budget_s:
                out_of_time = True
                break
        bar.close()
        if status:
            break
        epoch += 1
        val_nll = evaluate(model, val_set, args.batch_size, rank, world, device)
        val_shuf = evaluate(model, val_shuffled, args.batch_size, rank, world, device)
        # Rank 0 alone: it writes the metrics, and the check is one small batch.
        gen_r, gen_r_shuf = ((gen_hand_flux_r(model, val, norms, device, hand_flux_lag_s, GEN_CHECK_PRIME_FRAMES,
                                              GEN_CHECK_FRAMES, shuffled=shuf) for shuf in (False, True))
                             if is_main else (None, None))
        in_range, speed_ratio = (closed_loop_check(model, val, norms, device) if is_main else (None, None))
        train_nll = loss_sum / max(frame_sum, 1.0)
        if not math.isfinite(val_nll):
            print(f"dancer train: error: non-finite validation NLL at epoch {epoch}; "
                  f"kept the last good checkpoint in {out}", file=sys.stderr)
            status = 1
            break
        improved = val_nll < best_val
        best_val, bad_epochs = (val_nll, 0) if improved else (best_val, bad_epochs + 1)
        score = select_score(args.select, val_nll, in_range, speed_ratio)
        selected = score > best_score
        best_score = score if selected else best_score
        row = {"epoch": epoch, "train_nll": train_nll, "val_nll": val_nll, "val_nll_shuffled_audio": val_shuf,
               "val_gen_hand_flux_r": gen_r, "val_gen_hand_flux_r_shuffled_audio": gen_r_shuf,
               "val_gen_in_range": in_range, "val_gen_speed_ratio": speed_ratio,
               "seconds": time.monotonic() - t_epoch}
        rows.append(row)
        if is_main:
            ckpt = {"config": asdict(cfg), "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "epoch": epoch, "step": step, "best_val_nll": best_val, "val_nll": val_nll,
                    "best_select_score": best_score, "select": args.select,
                    "bad_epochs": bad_epochs, "rng": {"torch": torch.get_rng_state()}, **static}
            if selected:
                _save(ckpt, out / "best.pt")
            _save(ckpt, out / "last.pt")
            _write_metrics(rows, metrics_path)
            _plot(rows, out / "learning_curve.png")
            tqdm.write(f"epoch {epoch}: train {train_nll:.3f}  val {val_nll:.3f}  shuffled audio {val_shuf:.3f} "
                       f"(gap {val_shuf - val_nll:+.3f})"
                       + (f"  free-run hand~flux r {gen_r:+.2f} (shuffled {gen_r_shuf:+.2f})"
                          if gen_r is not None else "")
                       + (f"  free-run in range {in_range:.2f}, speed x{speed_ratio:.2f}" if in_range is not None else "")
                       + f"  {row['seconds']:.0f} s{'  *best' if selected else ''}")
    if is_main and status == 0:
        why = ("time budget spent" if out_of_time else
               f"no improvement for {args.patience} epochs" if bad_epochs >= args.patience else "epochs done")
        log(f"dancer train: {why} after epoch {epoch}; best val NLL {best_val:.3f}; best.pt is the epoch with the "
            + ("lowest validation NLL" if args.select == "nll" else "best free-run score (in range x speed match)")
            + f" -> {out / 'best.pt'}")
    if world > 1:
        torch.distributed.destroy_process_group()
    return status


if __name__ == "__main__":  # torchrun --nproc-per-node N export/train.py --data ... (same arguments)
    _parser = argparse.ArgumentParser(prog="dancer train")
    add_arguments(_parser)
    try:
        sys.exit(main(_parser.parse_args()))
    except UsageError as exc:
        print(f"dancer train: error: {exc}", file=sys.stderr)
        sys.exit(2)
