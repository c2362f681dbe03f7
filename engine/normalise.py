"""How raw poses and raw features become model inputs, and back. One definition for both sides.

Training (export/data/dataset.py) fits these on the training split and stores them in the checkpoint
and the ONNX metadata; the engine applies exactly the same functions to live input.

- Pose: min-max per coordinate to 0..1 (the paper's normalisation). Coordinates with no range
  (the root, always at the origin) keep a span of `MIN_SPAN_M` so nothing divides by zero.
- Pulse clarity: already 0..1 in practice; clipped (docs/features.md §5).
- Sub-band flux: heavy-tailed and linear in gain, so `log10(flux + eps)` then a z-score with the
  training set's mean and standard deviation (docs/features.md §5).
"""

from __future__ import annotations

import numpy as np

from engine.contract import FEATURE_NAMES, JOINT_SHAPE, POSE_DIM

MIN_SPAN_M = 1e-3  # metres: smallest min-max span, for coordinates that never move
OUT_OF_RANGE_FRACTION = 0.5  # of a coordinate's training span: beyond it a pose has left the range...
OUT_OF_RANGE_MIN_M = 0.20  # ...but never less than this: the spine's coordinates span only 2-4 cm
FLUX_EPS = 1e-4  # added before log10, the spec's floor for silent windows


def fit_pose_norm(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate minimum and maximum.

    poses: (..., 66) or (..., 22, 3) metres. Returns (pose_min, pose_max), each (66,) float64.
    """
    flat = np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM)
    return flat.min(axis=0), flat.max(axis=0)


def pose_span(pose_min: np.ndarray, pose_max: np.ndarray) -> np.ndarray:
    """(66,) float64 metres per normalised unit: the min-max span, at least MIN_SPAN_M."""
    return np.maximum(np.asarray(pose_max, np.float64) - np.asarray(pose_min, np.float64), MIN_SPAN_M)


def pose_to_unit(poses: np.ndarray, pose_min: np.ndarray, pose_max: np.ndarray) -> np.ndarray:
    """(..., 66) metres -> (..., 66) float32 in 0..1 over the training range."""
    flat = np.asarray(poses, dtype=np.float64)
    if flat.shape[-2:] == JOINT_SHAPE:
        flat = flat.reshape(*flat.shape[:-2], POSE_DIM)
    return ((flat - pose_min) / pose_span(pose_min, pose_max)).astype(np.float32)


def unit_to_pose(units: np.ndarray, pose_min: np.ndarray, pose_max: np.ndarray) -> np.ndarray:
    """(..., 66) normalised -> (..., 66) float64 metres."""
    return np.asarray(units, dtype=np.float64) * pose_span(pose_min, pose_max) + np.asarray(pose_min, np.float64)


def range_margin_m(pose_min: np.ndarray, pose_max: np.ndarray) -> np.ndarray:
    """How far outside [pose_min, pose_max] a coordinate may go before the pose counts as diverged.

    (66,) metres: OUT_OF_RANGE_FRACTION of the span, at least OUT_OF_RANGE_MIN_M. The engine resets
    a dancer beyond it; the evaluation's stability measure uses the same rule.
    """
    span = np.asarray(pose_max, np.float64) - np.asarray(pose_min, np.float64)
    return np.maximum(OUT_OF_RANGE_FRACTION * span, OUT_OF_RANGE_MIN_M)


def fit_feature_norm(features: np.ndarray, names=FEATURE_NAMES) -> list[dict]:
    """Fit the per-feature normalisation on raw training features.

    features: (T, F) raw values in `names` order (default the 3 FEATURE_NAMES). pulse_clarity is
    clipped to [0, 1], the fluxes are log10 z-scored, beat_sin / beat_cos (confidence x sin/cos of the
    beat phase) are clipped to [-1, 1], already their range: a z-score would stretch the beatless
    recordings' zeros and the phase circle differently per axis. `onset`, a mean spectral flux like
    the sub-band fluxes, is log10 z-scored as they are; `loudness` is clipped to [0, 1], its range by
    definition (docs/features.md, "Quick features"). Returns a JSON-able list, one dict
    per feature, as stored in the model metadata under `feature_norm`.
    """
    names = tuple(names)
    feats = np.asarray(features, dtype=np.float64).reshape(-1, len(names))
    norm = []
    for col, name in enumerate(names):
        if name == "pulse_clarity":
            norm.append({"name": name, "kind": "clip", "lo": 0.0, "hi": 1.0})
        elif name in ("beat_sin", "beat_cos"):
            norm.append({"name": name, "kind": "clip", "lo": -1.0, "hi": 1.0})
        elif name == "loudness":
            norm.append({"name": name, "kind": "clip", "lo": 0.0, "hi": 1.0})
        elif name in ("flux_low", "flux_high", "onset"):
            logged = np.log10(np.maximum(feats[:, col], 0.0) + FLUX_EPS)
            std = float(logged.std()) if logged.size else 1.0
            norm.append({"name": name, "kind": "log10_zscore", "eps": FLUX_EPS,
                         "mean": float(logged.mean()) if logged.size else 0.0, "std": std if std > 1e-9 else 1.0})
        else:
            raise ValueError(f"no normalisation for feature {name!r}")
    return norm


def apply_feature_norm(features: np.ndarray, norm: list[dict]) -> np.ndarray:
    """(..., F) raw features -> (..., F) float32 model inputs. Non-finite values become the floor."""
    raw = np.nan_to_num(np.asarray(features, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    out = np.empty(raw.shape, dtype=np.float32)
    for col, spec in enumerate(norm):
        values = raw[..., col]
        if spec["kind"] == "clip":
            out[..., col] = np.clip(values, spec["lo"], spec["hi"])
        elif spec["kind"] == "log10_zscore":
            out[..., col] = (np.log10(np.maximum(values, 0.0) + spec["eps"]) - spec["mean"]) / spec["std"]
        else:
            raise ValueError(f"unknown feature normalisation kind {spec['kind']!r}")
    return out


def check_feature_norm(norm: object, n_features: int) -> None:
    """Raise ValueError naming the problem when `norm` is not a usable feature_norm list."""
    if not isinstance(norm, list) or len(norm) != n_features:
        raise ValueError(f"feature_norm must be a list of {n_features} entries")
    for spec in norm:
        kind = spec.get("kind") if isinstance(spec, dict) else None
        needed = {"clip": ("lo", "hi"), "log10_zscore": ("eps", "mean", "std")}.get(kind)
        if needed is None:
            raise ValueError(f"feature_norm entry {spec!r} has an unknown kind")
        for key in needed:
            if not isinstance(spec.get(key), (int, float)) or not np.isfinite(spec[key]):
                raise ValueError(f"feature_norm entry {spec.get('name')!r} lacks a finite {key!r}")
