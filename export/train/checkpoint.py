"""The checkpoints of `dancer train`: RUN_DIR/best.pt and last.pt, written atomically, and the
checkpoints a run starts from (--resume: last.pt; --init: a checkpoint or an exported .onnx).

A checkpoint is a dict of tensors, lists, dicts and numbers only (torch.load(weights_only=True)
reads it): config, model and optimizer state, epoch, step, the best figures so far, the torch RNG
state, and the run's fixed facts (`run_facts`): fps, sample rate, features, normalisation, the
dataset's splits, the prime, the arguments and the body range.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from engine import normalise
from engine.contract import FPS, POSE_DIM, SAMPLE_RATE
from engine.errors import UsageError
from engine.plausibility import fit_body_range

PRIME_FRAMES = 10 * FPS  # frames of a held-out recording stored as the model's prime (10 s)


def save_checkpoint(obj: dict, path: Path) -> None:
    """torch.save via a temporary file renamed over `path`."""
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)  # a crash mid-write never leaves a broken checkpoint under the real name


def load_resume(out: Path) -> dict:
    """RUN_DIR/last.pt, the checkpoint --resume continues from."""
    return torch.load(out / "last.pt", map_location="cpu", weights_only=True)


def run_facts(args, dataset, norms, feature_names: list[str]) -> dict:
    """What every checkpoint of this run holds besides the weights and the progress."""
    train, val, test = dataset.split("train"), dataset.split("val"), dataset.split("test")
    return {"fps": FPS, "sample_rate": SAMPLE_RATE, "features": list(feature_names),
            "pose_min": [float(v) for v in norms.pose_min], "pose_max": [float(v) for v in norms.pose_max],
            "feature_norm": norms.feature_norm,
            "dataset": {"id": dataset.id, "path": str(dataset.path.resolve()), "splits": dataset.splits()},
            "prime": held_out_prime(test, val), "args": dict(vars(args)),
            # the body shapes training holds: the engine's plausibility rule (engine.plausibility)
            "body_range": fit_body_range(np.concatenate([r.motion.reshape(-1, POSE_DIM) for r in train]))}


def load_init(path: str) -> dict:
    """A checkpoint for --init (best.pt / last.pt of `dancer train`, or an exported .onnx); UsageError when unusable."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--init: {p} does not exist (a RUN_DIR/best.pt of dancer train, or a model .onnx)")
    if p.suffix.lower() == ".onnx":  # e.g. the shipped models/default.onnx: weights rebuilt and checked
        from export.onnx.load import checkpoint_from_onnx

        return checkpoint_from_onnx(p)
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a file that is not a checkpoint
        raise UsageError(f"--init: {p} is not a readable checkpoint ({type(exc).__name__})") from None
    missing = [k for k in ("config", "model", "pose_min", "pose_max", "feature_norm") if k not in ckpt]
    if missing:
        raise UsageError(f"--init: {p} lacks {', '.join(missing)} (not a dancer train checkpoint)")
    return ckpt


def widen_inputs(ckpt: dict, names: list[str] | None) -> dict:
    """A --init checkpoint that hears more features: `names` is its own features followed by new
    ones. The first layer gets a zero input weight for each new feature (its standardisation 0/1
    until network_for_run fits it), so the network computes the pretrained function unchanged and
    training teaches it the new inputs. Any other `names` returns ckpt as it is (features_for_run
    then refuses a mismatch)."""
    from engine.contract import FEATURE_NAMES

    own = list(ckpt.get("features") or FEATURE_NAMES)
    if names is None or list(names) == own or list(names[: len(own)]) != own:
        return ckpt
    extra = len(names) - len(own)
    state = dict(ckpt["model"])
    w = state["lstms.0.weight_ih_l0"]
    state["lstms.0.weight_ih_l0"] = torch.cat([w, w.new_zeros(w.shape[0], extra)], dim=1)
    if "in_mean" in state:
        state["in_mean"] = torch.cat([state["in_mean"], state["in_mean"].new_zeros(extra)])
        state["in_std"] = torch.cat([state["in_std"], state["in_std"].new_ones(extra)])
    config = dict(ckpt["config"], n_inputs=int(ckpt["config"]["n_inputs"]) + extra)
    return dict(ckpt, model=state, config=config, features=list(names), widened_from=own)


def log_init_range(log, train, norms, source: str) -> None:
    """Say how much of the new training data lies outside the kept pose range (units outside 0..1)."""
    poses = np.concatenate([r.motion.reshape(-1, POSE_DIM) for r in train])
    units = normalise.pose_to_unit(poses, norms.pose_min, norms.pose_max)
    outside = float(np.mean((units < 0) | (units > 1)))
    log(f"dancer train: {100 * outside:.1f} % of the training coordinates lie outside {source}'s pose range"
        + (" (the engine resets a dancer that leaves it by more than its margin: consider --init-norms data)"
           if outside > 0.01 else ""))


def held_out_prime(test, val) -> dict:
    """The first PRIME_FRAMES frames of a held-out recording: poses (300, 66) metres, raw features (300, 3)."""
    source = (test or val)[0]
    n = min(PRIME_FRAMES, source.n_frames)
    return {"source": source.id,
            "poses": source.motion[:n].reshape(n, POSE_DIM).astype(np.float64).tolist(),
            "features": source.features[:n].astype(np.float64).tolist()}
