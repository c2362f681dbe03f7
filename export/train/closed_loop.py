"""The closed-loop check of `dancer train`: after each epoch the model dances on its own samples.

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
`val_gen_in_range` and `val_gen_speed_ratio` (`closed_loop_check`): CLOSED_LOOP_CHECK_FRAMES of the
bare model on its own samples, does it stay in range and move as fast as the recordings?
`select_score` turns them into the --select free-run choice of best.pt.
"""

from __future__ import annotations

import numpy as np
import torch

from engine import normalise
from engine.contract import FPS, JOINT_SHAPE, POSE_DIM
from engine.features import VALID_FROM_J
from export import measures
from export.data.dataset import with_features_of
from export.model import MDRNN, mixture_sample

GEN_CHECK_RECORDINGS = 2  # validation recordings danced freely after each epoch (one batch, ~1 s)
GEN_CHECK_PRIME_FRAMES = 2 * FPS  # 2 s of true frames before free running
GEN_CHECK_FRAMES = 10 * FPS  # 10 s of free running: long enough for several flux swings at 1 s smoothing
GEN_CHECK_SAMPLES = 8  # free runs per recording, one batch: one 10 s run's r varies by ~±0.4 between draws
GEN_CHECK_SEED = 0  # its own generator: the check never moves the training RNG stream
CLOSED_LOOP_CHECK_S = 30.0  # seconds of the bare model on its own samples: does it stay in range?
CLOSED_LOOP_CHECK_FRAMES = round(CLOSED_LOOP_CHECK_S * FPS)
HAND_FLUX_LAG_S = 0.3  # a dancer's reaction lag, the synthetic data's (manifest couplings) when absent


def hand_flux_lag_s(manifest: dict) -> float:
    """The lag (s) of the manifest's hand_speed~flux_high coupling, else HAND_FLUX_LAG_S."""
    for c in manifest.get("couplings") or []:
        if isinstance(c, dict) and c.get("measure") == "hand_speed" and c.get("feature") == "flux_high":
            return float(c.get("lag_s", HAND_FLUX_LAG_S))
    return HAND_FLUX_LAG_S


def free_run_start(recording, span: int) -> int:
    """First frame of a free run's span-frame segment of `recording` (prime included): at
    engine.features.VALID_FROM_J where it fits (features before it cover silence), else at the end."""
    return min(VALID_FROM_J, recording.n_frames - span)


@torch.no_grad()
def free_run(model: MDRNN, recordings, norms, device: torch.device, prime_frames: int = GEN_CHECK_PRIME_FRAMES,
             gen_frames: int = GEN_CHECK_FRAMES, seed: int = GEN_CHECK_SEED):
    """Prime on true frames, then dance on the model's own samples while hearing the true features.

    recordings: each at least prime_frames + gen_frames long. The segment starts at
    engine.features.VALID_FROM_J where it fits (features before it cover silence), else at the end.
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
    blind = torch.ones(len(recordings), dtype=torch.bool, device=device) if model.cfg.generates_blind else None
    poses = []
    for t in range(prime_frames, span):
        pose = mixture_sample(pi, mu, sigma, gen)
        poses.append(pose)
        pi, mu, sigma, state = model.step(torch.cat([pose, frames[:, t, pose.shape[-1]:]], dim=-1), state, blind)
    model.train(was_training)
    units = torch.stack(poses, dim=1).cpu().numpy()
    motion = normalise.unit_to_pose(units, norms.pose_min, norms.pose_max).reshape(len(recordings), gen_frames,
                                                                                   *JOINT_SHAPE)
    feats = np.stack([r.features[s + prime_frames:s + span] for r, s in zip(recordings, starts)])
    valid_from = max(0, max(VALID_FROM_J - (s + prime_frames) for s in starts))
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
    the fraction of generated frames within the engine's divergence margin (engine.loop.good_poses),
    and the median over runs of (mean joint speed of the generated frames up to the first one out
    of range) / (the recording's own mean joint speed over the same span). (None, None) when no
    recording is long enough."""
    from engine.reset_rule import good_poses, range_bounds_m
    from engine.plausibility import OFF

    long_enough = [r for r in recordings if r.n_frames >= GEN_CHECK_PRIME_FRAMES + gen_frames]
    recs = long_enough[:n_recordings]
    if not recs:
        return None, None
    runs = [r for r in recs for _ in range(samples)]
    motion, _, _ = free_run(model, runs, norms, device, GEN_CHECK_PRIME_FRAMES, gen_frames)
    flat_m = motion.reshape(-1, POSE_DIM)  # the coordinate rule alone (body rule OFF), in metres
    inside = good_poses(flat_m, range_bounds_m(norms.pose_min, norms.pose_max), OFF,
                        np.zeros(len(flat_m), bool))[0].reshape(len(runs), gen_frames)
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

def epoch_check(model: MDRNN, recordings, norms, device: torch.device, lag_s: float) -> dict:
    """The four closed-loop columns of metrics.csv for this epoch (None where the validation
    recordings are too short): val_gen_hand_flux_r with its own and with shuffled audio,
    val_gen_in_range and val_gen_speed_ratio. Reads the GEN_CHECK_* settings when called."""
    gen_r, gen_r_shuf = (gen_hand_flux_r(model, recordings, norms, device, lag_s, GEN_CHECK_PRIME_FRAMES,
                                         GEN_CHECK_FRAMES, shuffled=shuf) for shuf in (False, True))
    in_range, speed_ratio = closed_loop_check(model, recordings, norms, device)
    return {"val_gen_hand_flux_r": gen_r, "val_gen_hand_flux_r_shuffled_audio": gen_r_shuf,
            "val_gen_in_range": in_range, "val_gen_speed_ratio": speed_ratio}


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
