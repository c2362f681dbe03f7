"""Movement measures and the music-movement correlation, shared by synth-data and evaluation.

Each measure takes a root-centred motion (T, 22, 3) metres at `fps` and returns (T,) per frame:

- `hand_speed`: mean speed of l_hand and r_hand (m/s).
- `head_speed`: speed of the head (m/s).
- `body_speed`: mean speed over all 22 joints (m/s); the root is always at the origin, so this is
  movement of the body relative to its pelvis.
- `root_bounce`: vertical speed (m/s, absolute) of the root's height above the lowest foot joint
  (`root_height`). A root-centred file has no floor, so the supporting foot stands in for it.

Speeds are central differences, then a `SMOOTH_S` moving mean: the features describe the
trailing 5 s of music, and the body's response is about energy over a second, not the
within-beat swing. `coupling_r(measure, feature)` is the Pearson r of a smoothed measure with a
feature series over the valid frames; flux features are compared as log10(flux + 1e-4), the
form the model sees (engine/normalise.py).
"""

from __future__ import annotations

import numpy as np

from engine.contract import FPS, N_JOINTS
from engine.features import VALID_FROM_J  # the first frame whose 5 s feature window lies after t = 0
from engine.skeleton import FOOT_JOINTS, INDEX, ROOT

SMOOTH_S = 1.0  # seconds: moving-mean window of a measure before correlating
FLUX_EPS = 1e-4  # log10 floor for flux features (docs/features.md §5)
FEATURE_INDEX = {"pulse_clarity": 0, "flux_low": 1, "flux_high": 2}

MEASURE_JOINTS: dict[str, tuple[str, ...]] = {
    "hand_speed": ("l_hand", "r_hand"),
    "head_speed": ("head",),
    "body_speed": tuple(),  # all joints
    "root_bounce": ("root",),
}


def joint_speed(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, J, 3) metres -> (T, J) m/s by central differences (one-sided at the ends): the one speed
    convention of the offline side (synth-data's couplings, evaluate's speeds, FID_k's energies)."""
    motion = np.asarray(motion, dtype=np.float64)
    if len(motion) < 2:
        return np.zeros(motion.shape[:2])
    return np.linalg.norm(np.gradient(motion, 1.0 / fps, axis=0), axis=-1)


def smooth(x: np.ndarray, fps: float = FPS, window_s: float = SMOOTH_S) -> np.ndarray:
    """Centred moving mean over window_s (edges use the shorter window). (T,) -> (T,)."""
    x = np.asarray(x, dtype=np.float64)
    w = max(1, int(round(window_s * fps)))
    if w == 1 or len(x) == 0:
        return x.copy()
    c = np.concatenate([[0.0], np.cumsum(x)])
    lo = np.clip(np.arange(len(x)) - w // 2, 0, len(x))
    hi = np.clip(np.arange(len(x)) + (w - w // 2), 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def hand_speed(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) -> (T,) mean speed of both hands, m/s."""
    return joint_speed(motion[:, [INDEX["l_hand"], INDEX["r_hand"]]], fps).mean(axis=1)


def head_speed(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) -> (T,) head speed, m/s."""
    return joint_speed(motion[:, [INDEX["head"]]], fps)[:, 0]


def body_speed(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) -> (T,) mean speed over the 22 joints, m/s."""
    return joint_speed(motion[:, :N_JOINTS], fps).mean(axis=1)


def root_height(motion: np.ndarray) -> np.ndarray:
    """(T, 22, 3) -> (T,) metres: root z above the lowest foot joint (the floor stand-in)."""
    motion = np.asarray(motion, dtype=np.float64)
    return motion[:, ROOT, 2] - motion[:, list(FOOT_JOINTS), 2].min(axis=1)


def root_bounce(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(T, 22, 3) -> (T,) |d root_height / dt|, m/s."""
    h = root_height(motion)
    return np.abs(np.gradient(h)) * fps if len(h) > 1 else np.zeros_like(h)


MEASURES = {"hand_speed": hand_speed, "head_speed": head_speed, "body_speed": body_speed, "root_bounce": root_bounce}


def feature_series(features: np.ndarray, name: str) -> np.ndarray:
    """Column `name` of (T, 3) raw aligned features as correlated: pc as is, flux as log10(flux + eps)."""
    col = np.asarray(features, dtype=np.float64)[:, FEATURE_INDEX[name]]
    return col if name == "pulse_clarity" else np.log10(np.maximum(col, 0.0) + FLUX_EPS)


def pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    """Pearson r of two (T,) series: the one correlation convention of the offline side. None where
    it is undefined (fewer than 3 values, or either side constant: silence has no variance)."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    if len(a) < 3 or a.std() < 1e-12 or b.std() < 1e-12:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def lagged_correlation(feature: np.ndarray, measure: np.ndarray, lag_frames: int = 0) -> float | None:
    """pearson of feature[t] with measure[t + lag_frames] (the body answers later); (T,) each."""
    f = np.asarray(feature, np.float64).ravel()
    m = np.asarray(measure, np.float64).ravel()
    n = min(len(f), len(m))
    f, m = f[:n], m[:n]
    lag = int(lag_frames)
    if lag > 0:
        f, m = f[:-lag], m[lag:]
    elif lag < 0:
        f, m = f[-lag:], m[:lag]
    return pearson(f, m)


def coupling_r(motion: np.ndarray, features: np.ndarray, measure: str, feature: str, fps: float = FPS,
               lag_s: float = 0.0, valid_from: int = VALID_FROM_J) -> float:
    """Pearson r between a smoothed measure and a feature `lag_s` earlier, over frames >= valid_from
    (0 where it is undefined).

    motion (T, 22, 3) metres; features (T, 3) raw, aligned to the motion frames.
    """
    m = smooth(MEASURES[measure](motion, fps), fps)
    f = feature_series(features, feature)
    lag = int(round(lag_s * fps))
    start = max(0, valid_from - lag)
    if len(m) - lag - start < 3:
        start = 0
    r = lagged_correlation(f[start:], m[start:], lag)
    return 0.0 if r is None else r  # undefined (a constant side): no coupling, for the manifest's numbers
