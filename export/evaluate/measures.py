"""The measures of `dancer evaluate`: plain functions on motion arrays, each with a known answer.

Motion is (T, 22, 3) float metres at `FPS` frames per second, joints in the contract order
(docs/contract.md). Poses for the likelihoods are (T, 66) in the model's normalised units
(engine/normalise.py). Nothing here touches onnxruntime or the file system, so each measure is
tested on motion built by hand (tests/export/test_eval_measures.py).

Definitions and where they come from:

- Speed, acceleration, jerk: central finite differences (`np.gradient`) so a value at frame t
  belongs to time t / FPS (the speed is export.measures.joint_speed, the correlation of the
  couplings export.measures.pearson: one convention each); jitter is the mean norm of acceleration and jerk over joints and frames.
- Beat alignment (Li et al. 2021, "AI Choreographer" / AIST++, as implemented in Bailando,
  Siyao et al. 2022): kinematic beats are local minima of the mean joint speed after a Gaussian
  smoothing of `BEAT_SMOOTH_S`; the score is the mean over music beats of
  `exp(-d^2 / (2 BEAT_SIGMA_S^2))`, d the distance in seconds to the nearest kinematic beat.
  1 is perfect, a motion with no beats scores 0.
- FID_k (AIST++'s kinetic Fréchet distance, on our 22 joints): kinetic features of Onuma et al.
  2008 per window of `KINETIC_WINDOW_S` — per joint the mean horizontal and vertical kinetic
  energy (per unit mass) and the mean acceleration magnitude (energy expenditure) = 66 numbers —
  z-scored with the real set's statistics, then the Fréchet distance of two Gaussians.
- Mixture NLL: nats per frame, summed over the 66 coordinates, as training reports it. In metres
  it is the same density with the min-max Jacobian: + sum(log span_m).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import argrelextrema

from engine.contract import FPS, JOINT_SHAPE, POSE_DIM
from engine.normalise import pose_span, range_margin_m
from export import measures

HEAD = (0,)  # joint indices, contract order
HANDS = (5, 9)
FEET = (15, 20)
TOES = (16, 21)
SPEED_GROUPS = {"head": HEAD, "hands": HANDS, "feet": FEET}

BEAT_SIGMA_S = 0.05  # seconds: AIST++/Bailando use sigma = 3 frames at 60 fps
BEAT_SMOOTH_S = 5 / 60  # seconds: Bailando smooths the kinetic velocity with sigma = 5 frames at 60 fps
HALF_BEAT_GAP = 1.5  # beat intervals over this x the median: a beatless passage between them, no half beat
KINETIC_WINDOW_S = 2.0  # seconds per kinetic-feature window
KINETIC_HOP_S = 1.0  # seconds between window starts
LOG_2PI = float(np.log(2.0 * np.pi))
BASELINE_MIN_STD = 1e-4  # normalised units: floor for coordinates that never move (the root)

# Free-running stability: what "in range", "frozen" and "exploded" mean.
EXPLODE_M = 3.0  # metres from the root: no joint of a root-centred body is this far
FREEZE_FRACTION = 0.1  # a window slower than this fraction of the real mean speed is frozen
EXPLODE_SPEED_FACTOR = 5.0  # a window faster than this multiple of the real mean speed explodes
STABILITY_WINDOW_S = 10.0  # seconds per stability window
COLLAPSED_MAX_FRACTION = 0.01  # a stable run breaks the body-plausibility rule in at most 1 % of its frames


def _motion(motion: np.ndarray) -> np.ndarray:
    arr = np.asarray(motion, dtype=np.float64)
    if arr.ndim == 2 and arr.shape[1] == POSE_DIM:
        arr = arr.reshape(len(arr), *JOINT_SHAPE)
    if arr.ndim != 3 or arr.shape[1:] != JOINT_SHAPE:
        raise ValueError(f"motion must be (T, 22, 3), got {arr.shape}")
    return arr


# --- kinematics -------------------------------------------------------------------------------

def velocity(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) metres -> (T, 22, 3) m/s, central differences (one-sided at the ends), as
    export.measures.joint_speed."""
    return np.gradient(_motion(motion), 1.0 / fps, axis=0)


def joint_speed(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) metres -> (T, 22) m/s (export.measures.joint_speed, checked shape)."""
    return measures.joint_speed(_motion(motion), fps)


def jitter(motion: np.ndarray, fps: float = FPS) -> dict:
    """Mean acceleration (m/s^2) and jerk (m/s^3) magnitude over joints and frames.

    Uses plain forward differences of order 2 and 3 (no end effects): a (T-2, 22, 3), j (T-3, 22, 3).
    """
    m = _motion(motion)
    if len(m) < 4:
        raise ValueError("jitter needs at least 4 frames")
    acc = np.diff(m, n=2, axis=0) * fps**2
    jerk = np.diff(m, n=3, axis=0) * fps**3
    return {"accel_mps2": float(np.linalg.norm(acc, axis=-1).mean()),
            "jerk_mps3": float(np.linalg.norm(jerk, axis=-1).mean())}


def mean_speeds(motion: np.ndarray, fps: float = FPS) -> dict:
    """Mean speed (m/s) of head, hands and feet, and of the whole body (all 22 joints)."""
    speed = joint_speed(motion, fps)
    out = {name: float(speed[:, list(idx)].mean()) for name, idx in SPEED_GROUPS.items()}
    out["body"] = float(speed.mean())
    return out


def distance_to(motion: np.ndarray, reference: np.ndarray) -> float:
    """Mean per-joint Euclidean distance (metres) between two motions over their common frames."""
    a, b = _motion(motion), _motion(reference)
    n = min(len(a), len(b))
    return float(np.linalg.norm(a[:n] - b[:n], axis=-1).mean())


# --- beats -----------------------------------------------------------------------------------------

def kinematic_beats(motion: np.ndarray, fps: float = FPS, smooth_s: float = BEAT_SMOOTH_S) -> np.ndarray:
    """Times (s) of the local minima of the smoothed mean joint speed. Returns (n,) float64."""
    speed = joint_speed(motion, fps).mean(axis=1)
    if smooth_s > 0:
        speed = gaussian_filter1d(speed, smooth_s * fps, mode="nearest")
    idx = argrelextrema(speed, np.less)[0]
    return idx.astype(np.float64) / fps


def beat_alignment(music_beats_s: np.ndarray, motion_beats_s: np.ndarray,
                   sigma_s: float = BEAT_SIGMA_S) -> float | None:
    """AIST++ beat-align score: mean over music beats of exp(-d^2 / 2 sigma^2), d to the nearest motion beat.

    Returns None when there are no music beats (noise, silence): the score is undefined there.
    """
    music = np.asarray(music_beats_s, np.float64).ravel()
    motion = np.sort(np.asarray(motion_beats_s, np.float64).ravel())
    if music.size == 0:
        return None
    if motion.size == 0:
        return 0.0
    pos = np.clip(np.searchsorted(motion, music), 1, max(motion.size - 1, 1))
    left = motion[np.minimum(pos - 1, motion.size - 1)]
    right = motion[np.minimum(pos, motion.size - 1)]
    d = np.minimum(np.abs(music - left), np.abs(music - right))
    return float(np.exp(-(d**2) / (2.0 * sigma_s**2)).mean())


def half_beats(beats_s: np.ndarray) -> np.ndarray:
    """Beat times (n,) s -> the half-beat grid: the midpoint of each pair of neighbouring beats
    (m,) s. Why midpoints, not the beats shifted by half the main period: after a tempo change the
    song's half beat moves with its beat (a jump from 104 to 125 BPM put the shifted grid 48 ms off
    it). Neighbours only: a pair further apart than HALF_BEAT_GAP x the median beat interval spans
    a gap in the grid (a song's beatless passage) and has no half beat between them."""
    b = np.sort(np.asarray(beats_s, np.float64).ravel())
    if b.size < 2:
        return np.zeros(0)
    gaps = np.diff(b)
    near = gaps <= HALF_BEAT_GAP * np.median(gaps)
    return (0.5 * (b[1:] + b[:-1]))[near]


def beats_from_tempo(bpm: float, seconds: float, offset_s: float = 0.0) -> np.ndarray:
    """Beat times (s) of a steady tempo from `offset_s` up to `seconds`. (n,) float64."""
    if not bpm or bpm <= 0:
        return np.zeros(0)
    period = 60.0 / float(bpm)
    return np.arange(offset_s, seconds, period)


# --- kinetic features and FID_k --------------------------------------------------------------------

def kinetic_features(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) -> (66,): per joint mean horizontal KE, mean vertical KE (J/kg), mean |a| (m/s^2)."""
    m = _motion(motion)
    vel = velocity(m, fps)
    acc = np.gradient(vel, 1.0 / fps, axis=0)
    ke_h = 0.5 * (vel[..., 0] ** 2 + vel[..., 1] ** 2).mean(axis=0)
    ke_v = 0.5 * (vel[..., 2] ** 2).mean(axis=0)
    energy = np.linalg.norm(acc, axis=-1).mean(axis=0)
    return np.stack([ke_h, ke_v, energy], axis=1).ravel()


def kinetic_windows(motion: np.ndarray, fps: float = FPS, window_s: float = KINETIC_WINDOW_S,
                    hop_s: float = KINETIC_HOP_S) -> np.ndarray:
    """Kinetic features of overlapping windows: (n_windows, 66). A short motion gives one window."""
    m = _motion(motion)
    win, hop = max(int(round(window_s * fps)), 4), max(int(round(hop_s * fps)), 1)
    if len(m) <= win:
        return kinetic_features(m, fps)[None]
    starts = range(0, len(m) - win + 1, hop)
    return np.stack([kinetic_features(m[s:s + win], fps) for s in starts])


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to the rows of a (N, D) and b (M, D).

    Uses tr sqrt(Sa^1/2 Sb Sa^1/2) through symmetric eigendecompositions, so identical sets give 0
    to rounding even when the covariances are singular (fewer windows than dimensions).
    """
    a, b = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    cov_a = np.cov(a, rowvar=False) if len(a) > 1 else np.zeros((a.shape[1],) * 2)
    cov_b = np.cov(b, rowvar=False) if len(b) > 1 else np.zeros((b.shape[1],) * 2)
    w, v = np.linalg.eigh(np.atleast_2d(cov_a))
    sqrt_a = (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T
    inner = sqrt_a @ np.atleast_2d(cov_b) @ sqrt_a
    cross = np.sqrt(np.clip(np.linalg.eigvalsh((inner + inner.T) / 2.0), 0.0, None)).sum()
    value = float(((mu_a - mu_b) ** 2).sum() + np.trace(cov_a) + np.trace(cov_b) - 2.0 * cross)
    return max(value, 0.0)


def fid_k(real: list[np.ndarray], generated: list[np.ndarray], fps: float = FPS) -> float:
    """FID_k between two sets of motions (each (T, 22, 3)); features z-scored by the real set."""
    fr = np.concatenate([kinetic_windows(m, fps) for m in real])
    fg = np.concatenate([kinetic_windows(m, fps) for m in generated])
    mean, std = fr.mean(axis=0), fr.std(axis=0)
    std = np.where(std > 1e-9, std, 1.0)  # the root never moves: keep its features unscaled
    return frechet_distance((fr - mean) / std, (fg - mean) / std)


# --- likelihoods -----------------------------------------------------------------------------------

def mixture_nll(pi_logits: np.ndarray, mu: np.ndarray, sigma: np.ndarray, target: np.ndarray) -> np.ndarray:
    """NLL (nats) of target under a diagonal Gaussian mixture, summed over dims.

    pi_logits (B, K), mu (B, K, D), sigma (B, K, D), target (B, D) -> (B,) float64.
    """
    logits = np.asarray(pi_logits, np.float64)
    mu, sigma = np.asarray(mu, np.float64), np.asarray(sigma, np.float64)
    x = np.asarray(target, np.float64)[:, None, :]
    log_pi = logits - _logsumexp(logits, axis=1)[:, None]
    z = (x - mu) / sigma
    log_comp = -0.5 * (z**2).sum(axis=2) - np.log(sigma).sum(axis=2) - 0.5 * mu.shape[2] * LOG_2PI
    return -_logsumexp(log_pi + log_comp, axis=1)


def _logsumexp(x: np.ndarray, axis: int) -> np.ndarray:
    top = np.max(x, axis=axis, keepdims=True)
    return (top + np.log(np.exp(x - top).sum(axis=axis, keepdims=True))).squeeze(axis)


def mixture_mean(pi_logits: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Mean of the mixture: (B, K), (B, K, D) -> (B, D)."""
    logits = np.asarray(pi_logits, np.float64)
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    return np.einsum("bk,bkd->bd", p, np.asarray(mu, np.float64))


def log_jacobian_m(pose_min: np.ndarray, pose_max: np.ndarray) -> float:
    """sum(log span) over the 66 coordinates: add to a normalised-space NLL to get it in metres."""
    return float(np.log(pose_span(pose_min, pose_max)).sum())


def baseline_errors(units: np.ndarray, kind: str) -> np.ndarray:
    """Prediction errors of a trivial predictor on one recording: (T, D) -> (T - 2, D).

    kind "hold": next = current; "constant_velocity": next = 2 current - previous. Both are scored on
    targets 2..T-1 so they cover the same frames.
    """
    x = np.asarray(units, np.float64)
    target = x[2:]
    if kind == "hold":
        pred = x[1:-1]
    elif kind == "constant_velocity":
        pred = 2.0 * x[1:-1] - x[:-2]
    else:
        raise ValueError(f"unknown baseline {kind!r}")
    return target - pred


def fit_gaussian(errors: np.ndarray, min_std: float = BASELINE_MIN_STD) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and std of (N, D) errors; std floored at `min_std`."""
    e = np.asarray(errors, np.float64)
    return e.mean(axis=0), np.maximum(e.std(axis=0), min_std)


def gaussian_nll(errors: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """NLL (nats) per row of (N, D) errors under a diagonal Gaussian, summed over D -> (N,)."""
    z = (np.asarray(errors, np.float64) - mean) / std
    return 0.5 * (z**2).sum(axis=1) + np.log(std).sum() + 0.5 * z.shape[1] * LOG_2PI


# --- free-running stability ----------------------------------------------------------------------

def stability(motion: np.ndarray, pose_min: np.ndarray, pose_max: np.ndarray, reference_speed_mps: float,
              fps: float = FPS, window_s: float = STABILITY_WINDOW_S, body_bounds=None) -> dict:
    """Does a long free run stay a body? motion (T, 22, 3) metres.

    in range: every coordinate within the training range widened by the engine's divergence margin
    (engine.normalise.range_margin_m: half its span, at least 20 cm);
    frozen: a window's mean joint speed below FREEZE_FRACTION of the real mean speed;
    exploded: any non-finite value, a joint beyond EXPLODE_M, or a window faster than
    EXPLODE_SPEED_FACTOR times the real mean speed;
    collapsed: frames whose body shape breaks the plausibility rule (engine.plausibility, with
    `body_bounds` from engine.plausibility.limits; 0 when None).
    stable: finite, in range >= 99 % of frames, collapsed <= COLLAPSED_MAX_FRACTION, never frozen or exploded.
    first_bad_s: seconds to the first frame that is not finite, out of range or collapsed (the run's
    length when there is none): a graded measure where `stable` is 0 for every model (a bare model
    that falls after 9 s and one that falls after 5 min are both unstable).
    """
    m = _motion(motion)
    flat = m.reshape(len(m), POSE_DIM)
    finite = bool(np.isfinite(flat).all())
    lo, hi = np.asarray(pose_min, np.float64), np.asarray(pose_max, np.float64)
    margin = range_margin_m(lo, hi)
    in_range = ((flat >= lo - margin) & (flat <= hi + margin)).all(axis=1)
    safe = np.nan_to_num(m, nan=0.0, posinf=1e6, neginf=-1e6)
    win = max(int(round(window_s * fps)), 2)
    speed = joint_speed(safe, fps).mean(axis=1)
    n_win = max(len(speed) // win, 1)
    window_speed = np.array([speed[i * win:(i + 1) * win].mean() for i in range(n_win)])
    frozen = window_speed < FREEZE_FRACTION * reference_speed_mps
    fast = window_speed > EXPLODE_SPEED_FACTOR * reference_speed_mps
    max_abs = float(np.abs(safe).max())
    exploded = (not finite) or max_abs > EXPLODE_M or bool(fast.any())
    collapsed = 0.0
    good = in_range.copy()  # a non-finite frame is out of range too (NaN compares False)
    if body_bounds is not None:
        from engine.plausibility import plausible
        body_ok = plausible(flat, body_bounds)
        collapsed = float(1.0 - body_ok.mean())
        good &= body_ok
    return {
        "seconds": len(m) / fps,
        "finite": finite,
        "in_range_fraction": float(in_range.mean()),
        "max_abs_m": max_abs,
        "window_speed_mps": [float(s) for s in window_speed],
        "frozen_windows": int(frozen.sum()),
        "exploded": bool(exploded),
        "collapsed_fraction": collapsed,
        "first_bad_s": float((np.argmin(good) if not good.all() else len(good)) / fps),
        "stable": bool(finite and in_range.mean() >= 0.99 and collapsed <= COLLAPSED_MAX_FRACTION
                       and not frozen.any() and not exploded),
    }


def spread(values) -> dict:
    """mean, std, n, standard error and min/max of a list of numbers; None entries are dropped."""
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "std": None, "sem": None, "n": 0, "min": None, "max": None}
    std = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "std": std, "sem": std / np.sqrt(v.size), "n": int(v.size),
            "min": float(v.min()), "max": float(v.max())}
