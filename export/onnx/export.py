"""`dancer export`: a training checkpoint -> the contract's single-step ONNX graph, checked.

    dancer export RUN_DIR/best.pt --out models/NAME.onnx [--int8] [--opset N]

The graph (docs/contract.md, "The exported model"): input `frame` [batch, 66 + F] and the LSTM
state `h0, c0, h1, c1, ...` [batch, H_l]; outputs `pi_logits` [batch, K], `mu`/`sigma`
[batch, K, 66] and the next state `h0_out, c0_out, ...`; batch axis dynamic, named `batch`.
Metadata key `dancer` holds everything the engine needs (see `build_metadata`).

Export checks its own result before the file appears at --out:
- onnx.checker on the graph;
- parity: a PARITY_STEPS rollout from the zero state through PyTorch and through onnxruntime (the
  engine's own `DancerModel`), each feeding back its own state, inputs from the prime; the largest
  difference in mu, sigma, pi_logits (absolute) and the states (relative to max(1, |state|))
  must stay below FP32_PARITY_MAX;
- with --int8 (onnxruntime dynamic quantisation, int8 weights): parity on mu below INT8_MU_MAX, and
  the mean joint speed of a seeded sampled rollout within INT8_SPEED_REL_MAX of the fp32 model's.
A failed check is an internal failure: a one-line reason on stderr, exit status 1, no output file.

Exporter: the legacy TorchScript exporter (`dynamo=False`). It maps `nn.LSTM` to the ONNX LSTM op
with exactly the contract's names and a symbolic `batch` axis; the dynamo exporter gave the same
numbers (docs/performance-notes.md) but needs more care to keep names and the dynamic axis.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from engine.contract import (BATCH_AXIS, BEAT_FEATURE_NAMES, FEATURE_NAMES, FORMAT_VERSION, FPS, JOINT_SHAPE, JOINTS,
                             METADATA_KEY, POSE_DIM, SAMPLE_RATE, graph_names)
from engine.errors import UsageError
from engine.normalise import fit_feature_norm
from export.onnx.card import head_name, write_model_card

DEFAULT_OPSET = 17
MIN_OPSET = 17
PARITY_STEPS = 300  # frames: 10 s at 30 Hz, long enough for state error to build up if it will
FP32_PARITY_MAX = 1e-4  # largest |torch - onnxruntime| in any output or state, fp32
# int8 (7-bit range) weights carry ~1 % relative rounding per tensor; through three LSTM layers and
# the head that measured 1.5e-3 on mu (normalised 0..1 pose units) over 300 steps for random small
# weights. 2e-2 is 2 % of each coordinate's training range (~1-2 cm), a 10x margin for trained
# weight distributions and still well under the spread the trained mixtures sample with; the
# motion statistics check below is what actually guards the dance.
INT8_MU_MAX = 2e-2
INT8_SPEED_REL_MAX = 0.10  # relative difference in mean joint speed, int8 vs fp32, same seed
MOTION_CHECK_STEPS = 300  # frames of free-running sampled motion for the int8 speed check
MOTION_CHECK_SEED = 1234
PRIME_FRAMES = 300  # frames of the random checkpoint's prime (10 s)


class ExportCheckError(RuntimeError):
    """The exported graph failed a check (onnx.checker, parity, int8 motion statistics)."""


# ----- checkpoints ----------------------------------------------------------------------------

CHECKPOINT_KEYS = ("config", "model", "pose_min", "pose_max", "feature_norm")


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read a `best.pt`/`last.pt` dict; UsageError when missing or unreadable."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"{path}: no such checkpoint file")
    try:  # train.py stores tensors, dicts, lists and numbers only: no pickled objects to trust
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises several types for a file that is not a checkpoint
        raise UsageError(f"{path}: not a readable PyTorch checkpoint ({str(exc).splitlines()[0][:160]})") from None
    if not isinstance(checkpoint, dict):
        raise UsageError(f"{path}: checkpoint must be a dict, got {type(checkpoint).__name__}")
    return checkpoint


def _check_checkpoint(checkpoint: dict, where: str) -> None:
    missing = [key for key in CHECKPOINT_KEYS if key not in checkpoint]
    if missing:
        raise UsageError(f"{where}: checkpoint lacks {', '.join(missing)}")


def build_model(checkpoint: dict):
    """The checkpoint's MDRNN in eval mode, fp32 on the CPU."""
    from export.model import MDRNN, MDRNNConfig

    fields = {f.name for f in dataclasses.fields(MDRNNConfig)}
    cfg = MDRNNConfig(**{k: v for k, v in dict(checkpoint["config"]).items() if k in fields})
    model = MDRNN(cfg)
    try:
        model.load_state_dict(checkpoint["model"])
    except RuntimeError as exc:
        raise UsageError(f"checkpoint weights do not fit its config ({str(exc).splitlines()[0][:160]})") from None
    return model.float().eval()


# Plausible raw values of each feature beyond the paper's three, for random models: (the prime's
# values over t seconds, draws like a training set's); a 2 Hz pulse, as the prime's pulse clarity.
RANDOM_EXTRA_FEATURES = {
    "beat_sin": (lambda t: 0.8 * np.sin(4 * np.pi * t), lambda rng, n: rng.uniform(-1, 1, n)),
    "beat_cos": (lambda t: 0.8 * np.cos(4 * np.pi * t), lambda rng, n: rng.uniform(-1, 1, n)),
    "onset": (lambda t: 0.01 * (1.1 + np.cos(4 * np.pi * t)), lambda rng, n: rng.lognormal(-4.5, 1, n)),
    "loudness": (lambda t: 0.5 + 0.2 * np.cos(4 * np.pi * t), lambda rng, n: rng.uniform(0, 1, n)),
}


def random_checkpoint(preset: str = "small", seed: int = 0, hidden: tuple[int, ...] | None = None,
                      mixtures: int | None = None, residual: bool = False, beat: bool = False,
                      velocity: bool = False, features: Sequence[str] | None = None) -> dict:
    """A checkpoint dict of the train.py form with random weights, for tests and benchmarks.

    residual: the head's mean relative to the input pose (export/model.py). Off by default: with
    random weights an absolute head gives a model that wanders over the whole training range, which
    is what the engine's tests are calibrated on; the trained small preset is residual.
    beat: a 5-feature model (engine.features.ALL_FEATURE_NAMES: the 3, then beat_sin, beat_cos).
    velocity: the head's mean relative to constant-velocity extrapolation (implies residual).
    features: the feature names in order instead (the paper's 3 first, then any of
    engine.features.ALL_FEATURE_NAMES), e.g. a shipped model's, for a baseline of its shape.

    pose_min/max: the rest pose +- 0.4 m per coordinate (the root's own span stays tiny, as a
    root-centred dataset gives); feature_norm fitted on plausible raw features; a PRIME_FRAMES prime
    of the rest pose swaying gently (0.5 Hz, 6 cm) over features with a 2 Hz pulse.
    """
    import torch

    from engine.skeleton import INDEX, REST_POSE_M
    from export.model import MDRNN, PRESETS

    cfg = dataclasses.replace(PRESETS[preset], residual=bool(residual or velocity), velocity=bool(velocity))
    if hidden is not None:
        cfg = dataclasses.replace(cfg, hidden=tuple(hidden))
    if mixtures is not None:
        cfg = dataclasses.replace(cfg, mixtures=int(mixtures))
    names = list(features) if features is not None else list(FEATURE_NAMES) + (list(BEAT_FEATURE_NAMES) if beat else [])
    extra = names[len(FEATURE_NAMES):]
    if names[:len(FEATURE_NAMES)] != list(FEATURE_NAMES) or any(n not in RANDOM_EXTRA_FEATURES for n in extra):
        raise ValueError(f"random_checkpoint: features must be {list(FEATURE_NAMES)} then some of "
                         f"{list(RANDOM_EXTRA_FEATURES)}, got {names}")
    cfg = dataclasses.replace(cfg, n_inputs=POSE_DIM + len(names))
    torch.manual_seed(seed)
    model = MDRNN(cfg)
    rng = np.random.default_rng(seed)

    rest = REST_POSE_M.reshape(-1)  # (66,)
    margin = np.full(POSE_DIM, 0.4)
    margin[3 * INDEX["root"]:3 * INDEX["root"] + 3] = 0.0  # the root never leaves the origin
    t = np.arange(PRIME_FRAMES) / FPS
    sway = np.zeros((PRIME_FRAMES, *JOINT_SHAPE))
    height = REST_POSE_M[:, 2] - REST_POSE_M[:, 2].min()  # sway grows with height above the feet
    sway[:, :, 0] = 0.06 * np.sin(2 * np.pi * 0.5 * t)[:, None] * (height / height.max())[None, :]
    sway[:, :, 2] = 0.01 * np.sin(2 * np.pi * 1.0 * t)[:, None]
    poses = REST_POSE_M[None] + sway
    poses -= poses[:, INDEX["root"]:INDEX["root"] + 1]  # root-centred
    pulse = 0.5 + 0.4 * np.cos(2 * np.pi * 2.0 * t)
    features = np.stack([np.clip(pulse, 0, 1), 0.02 * (1.2 + np.sin(2 * np.pi * 2.0 * t)),
                         0.005 * (1.1 + np.cos(2 * np.pi * 4.0 * t))], axis=1)
    train_like = np.stack([rng.uniform(0, 1, 5000), rng.lognormal(-4, 1, 5000), rng.lognormal(-5.5, 1, 5000)], 1)
    prime_features = [features]
    train_columns = [train_like]
    if extra[:2] == list(BEAT_FEATURE_NAMES):  # a 2 Hz beat, confidence 0.8 (the draws as before: one call)
        prime_features.append(0.8 * np.stack([np.sin(4 * np.pi * t), np.cos(4 * np.pi * t)], 1))
        train_columns.append(rng.uniform(-1, 1, (5000, 2)))
        extra = extra[2:]
    for name in extra:
        prime_fn, train_fn = RANDOM_EXTRA_FEATURES[name]
        prime_features.append(prime_fn(t)[:, None])
        train_columns.append(train_fn(rng, 5000)[:, None])
    features = np.concatenate(prime_features, 1)
    train_like = np.concatenate(train_columns, 1)
    return {
        "config": dataclasses.asdict(cfg),
        "model": model.state_dict(),
        "epoch": 0, "step": 0, "best_val_nll": float("nan"),
        "pose_min": list(map(float, rest - margin)), "pose_max": list(map(float, rest + margin)),
        "feature_norm": fit_feature_norm(train_like, names),
        "features": names, "fps": FPS, "sample_rate": SAMPLE_RATE,
        "dataset": {"id": f"random-{preset}-{seed}", "path": None, "splits": {}},
        "prime": {"source": "random_checkpoint: rest pose swaying", "poses": poses.reshape(-1, POSE_DIM).tolist(),
                  "features": features.tolist()},
        "args": {"random": True, "seed": seed},
    }


# ----- graph ----------------------------------------------------------------------------------


def _step_module(model):
    """Wrap MDRNN.step as forward(frame, h0, c0, h1, c1, ...) -> (pi, mu, sigma, h0', c0', ...)."""
    from torch import nn

    class StepGraph(nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, frame, *flat_state):
            state = [(flat_state[2 * i], flat_state[2 * i + 1]) for i in range(len(flat_state) // 2)]
            pi_logits, mu, sigma, new_state = self.inner.step(frame, state)
            return (pi_logits, mu, sigma, *[t for pair in new_state for t in pair])

    return StepGraph(model).eval()


def export_graph(model, path: str | os.PathLike, opset: int = DEFAULT_OPSET) -> None:
    """Write the single-step graph of `model` (an MDRNN) to `path`, unchecked, without metadata."""
    import torch

    n_in = model.cfg.n_inputs
    inputs, outputs = graph_names(len(model.cfg.hidden))
    example = (torch.zeros(2, n_in), *[torch.zeros(2, h) for h in model.cfg.hidden for _ in "hc"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and LSTM batch-size notices
        torch.onnx.export(_step_module(model), example, str(path), input_names=inputs, output_names=outputs,
                          dynamic_axes={name: {0: BATCH_AXIS} for name in inputs + outputs},
                          opset_version=int(opset), dynamo=False, do_constant_folding=True)


def _shipped_dataset(dataset: dict) -> dict:
    """The checkpoint's dataset facts for a model that leaves this machine: the folder's name, not
    its absolute path (the id and the splits say which data it was)."""
    out = dict(dataset)
    if out.get("path"):
        out["path"] = Path(out["path"]).name
    return out


def build_metadata(checkpoint: dict, quantization: str = "none") -> dict:
    """The `dancer` metadata JSON (contract fields + prime + training + quantization)."""
    cfg = dict(checkpoint["config"])
    features = list(checkpoint.get("features") or FEATURE_NAMES)
    meta = {
        "format_version": FORMAT_VERSION,
        "fps": int(checkpoint.get("fps", FPS)),
        "joints": list(JOINTS),
        "features": features,
        "feature_norm": checkpoint["feature_norm"],
        "pose_min": [float(v) for v in checkpoint["pose_min"]],
        "pose_max": [float(v) for v in checkpoint["pose_max"]],
        "hidden": [int(h) for h in cfg["hidden"]],
        "mixtures": int(cfg["mixtures"]),
        "sample_rate": int(checkpoint.get("sample_rate", SAMPLE_RATE)),
        "dataset": _shipped_dataset(checkpoint.get("dataset", {})),
        "training": {"preset": cfg.get("preset"), "head": head_name(cfg),
                     "velocity_dropout": float(cfg.get("velocity_dropout") or 0.0), "epoch": checkpoint.get("epoch"),
                     "best_val_nll": _json_number(checkpoint.get("best_val_nll"))},
        "quantization": quantization,
        "parity": None,
    }
    if checkpoint.get("body_range") is not None:  # the body-plausibility rule's training range
        meta["body_range"] = checkpoint["body_range"]
    prime = checkpoint.get("prime")
    if prime:
        meta["prime"] = {"source": prime.get("source"), "poses": np.asarray(prime["poses"], float).tolist(),
                         "features": None if prime.get("features") is None
                         else np.asarray(prime["features"], float).tolist()}
    return meta


def _json_number(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def write_metadata(path: str | os.PathLike, meta: dict) -> None:
    """Replace the `dancer` metadata_props entry of the ONNX file at `path`."""
    import onnx

    proto = onnx.load(str(path))
    kept = [p for p in proto.metadata_props if p.key != METADATA_KEY]
    del proto.metadata_props[:]
    proto.metadata_props.extend(kept)
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(meta, allow_nan=False)
    onnx.save(proto, str(path))


def check_graph(path: str | os.PathLike) -> None:
    import onnx

    try:
        onnx.checker.check_model(str(path), full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportCheckError(f"onnx.checker rejected the graph: {str(exc).splitlines()[0]}") from None


def quantize_int8(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Dynamic quantisation: int8 weights (per tensor), activations quantised on the fly.

    reduce_range keeps weights in 7 bits: the u8 x s8 multiply-add on AVX2/AVX-512 without VNNI
    saturates 16-bit pair sums at full range; that measured 25x the error (mu 3.6e-2, state 0.46
    over 300 steps, small preset) against 1.4e-3 / 5e-3 with reduce_range, at the same speed.
    """
    import logging

    from onnxruntime.quantization import QuantType, quantize_dynamic

    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # quantize_dynamic logs "consider pre-processing" on the root logger
    try:
        quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8, per_channel=False, reduce_range=True)
    finally:
        root.setLevel(level)


# ----- checks ---------------------------------------------------------------------------------


def parity_inputs(checkpoint: dict, steps: int, seed: int = 0) -> np.ndarray:
    """(steps, 1, 66 + F) float32 model inputs: the prime (repeated as needed), or uniform noise."""
    from engine.normalise import apply_feature_norm, pose_to_unit

    prime = checkpoint.get("prime") or {}
    n_feat = len(checkpoint.get("features") or FEATURE_NAMES)
    if prime.get("poses") is not None and prime.get("features") is not None:
        poses = np.asarray(prime["poses"], np.float64)
        feats = np.asarray(prime["features"], np.float64)
        idx = np.arange(steps) % len(poses)
        units = pose_to_unit(poses[idx], np.asarray(checkpoint["pose_min"]), np.asarray(checkpoint["pose_max"]))
        frames = np.concatenate([units, apply_feature_norm(feats[idx], checkpoint["feature_norm"])], axis=1)
    else:
        frames = np.random.default_rng(seed).uniform(0, 1, (steps, POSE_DIM + n_feat))
    return frames.astype(np.float32)[:, None, :]


def _progress(frames, desc: str | None):
    if desc is None:
        return frames
    from tqdm import tqdm

    return tqdm(frames, desc=desc, unit="step", leave=False)


def torch_rollout(model, frames: np.ndarray, desc: str | None = None) -> dict[str, np.ndarray]:
    """Run frames (T, B, n_in) through model.step from the zero state -> stacked outputs and states."""
    import torch

    state = model.zero_state(frames.shape[1])
    outs = {"pi_logits": [], "mu": [], "sigma": [], "state": []}
    with torch.no_grad():
        for frame in _progress(frames, desc):
            pi_logits, mu, sigma, state = model.step(torch.from_numpy(frame), state)
            outs["pi_logits"].append(pi_logits.numpy().copy())
            outs["mu"].append(mu.numpy().copy())
            outs["sigma"].append(sigma.numpy().copy())
            outs["state"].append(np.concatenate([t.numpy().ravel() for pair in state for t in pair]))
    return {k: np.stack(v) for k, v in outs.items()}


def onnx_rollout(path: str | os.PathLike, frames: np.ndarray, desc: str | None = None) -> dict[str, np.ndarray]:
    """The same rollout through the engine's DancerModel (IOBinding, state fed back)."""
    from engine.model import DancerModel

    runner = DancerModel(path, threads=1, batch=frames.shape[1])
    outs = {"pi_logits": [], "mu": [], "sigma": [], "state": []}
    for frame in _progress(frames, desc):
        pi_logits, mu, sigma = runner.step(frame)
        outs["pi_logits"].append(pi_logits.copy())
        outs["mu"].append(mu.copy())
        outs["sigma"].append(sigma.copy())
        outs["state"].append(np.concatenate([s.ravel() for s in runner.state]))
    return {k: np.stack(v) for k, v in outs.items()}


def parity_figures(reference: dict, candidate: dict) -> dict[str, float]:
    """Largest difference per output over the whole rollout.

    Outputs (normalised pose units) are compared absolutely. States are compared relative to
    max(1, |reference|): trained LSTM cell states reach |c| of a few hundred, where float32 itself
    rounds at ~1e-5 absolute, so an absolute 1e-4 bound would fail two correct implementations.
    """
    figures = {}
    for key in reference:
        ref = reference[key].astype(np.float64)
        diff = np.abs(ref - candidate[key])
        if key == "state":
            diff = diff / np.maximum(1.0, np.abs(ref))
        figures[key] = float(np.max(diff))
    return figures


def mean_joint_speed(path: str | os.PathLike, checkpoint: dict, steps: int = MOTION_CHECK_STEPS,
                     seed: int = MOTION_CHECK_SEED) -> float:
    """Mean joint speed (m/s) of a free-running sampled rollout (generate mode), fixed seed.

    Starts from the prime's first pose and feeds the sampled pose back, features from the prime.
    """
    from engine.model import DancerModel
    from engine.sampler import MixtureSampler

    runner = DancerModel(path, threads=1, batch=1)
    sampler = MixtureSampler(seed=seed, batch=1)
    frames = parity_inputs(checkpoint, steps)
    frame = frames[0].copy()
    units = np.empty((steps, POSE_DIM))
    for t in range(steps):
        pi_logits, mu, sigma = runner.step(frame)
        pose = sampler.sample(pi_logits, mu, sigma)
        units[t] = pose[0]
        frame[0, :POSE_DIM] = pose[0]
        frame[0, POSE_DIM:] = frames[t, 0, POSE_DIM:]
    metres = runner.decode(units).reshape(steps, *JOINT_SHAPE)
    fps = float(checkpoint.get("fps", FPS))
    return float(np.linalg.norm(np.diff(metres, axis=0), axis=-1).mean() * fps)


# ----- the whole export -----------------------------------------------------------------------


def export_checkpoint(checkpoint: dict | str | os.PathLike, out_path: str | os.PathLike, int8: bool = False,
                      opset: int = DEFAULT_OPSET, parity_steps: int = PARITY_STEPS, verbose: bool = False) -> dict:
    """Export, check and write the model; returns the report (the metadata's `parity` plus paths).

    Raises UsageError for an unusable checkpoint or arguments, ExportCheckError for a failed check.
    The file at out_path is written only when every check passed.
    """
    where = str(checkpoint) if not isinstance(checkpoint, dict) else "checkpoint"
    if not isinstance(checkpoint, dict):
        checkpoint = load_checkpoint(checkpoint)
    _check_checkpoint(checkpoint, where)
    if int(opset) < MIN_OPSET:
        raise UsageError(f"--opset must be >= {MIN_OPSET}, got {opset}")
    if int(parity_steps) < 1:
        raise UsageError(f"parity_steps must be >= 1, got {parity_steps}")
    out_path = Path(out_path)
    if out_path.suffix != ".onnx":
        raise UsageError(f"--out must end in .onnx, got {out_path}")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    model = build_model(checkpoint)
    log = (lambda msg: print(msg, file=sys.stderr)) if verbose else (lambda msg: None)

    with tempfile.TemporaryDirectory(dir=out_path.parent, prefix=".export-") as tmp:
        fp32_path = Path(tmp) / "fp32.onnx"
        export_graph(model, fp32_path, opset)
        check_graph(fp32_path)
        meta = build_metadata(checkpoint, "none")
        write_metadata(fp32_path, meta)

        frames = parity_inputs(checkpoint, int(parity_steps))
        reference = torch_rollout(model, frames, "parity: torch" if verbose else None)
        fp32 = parity_figures(reference, onnx_rollout(fp32_path, frames, "parity: onnxruntime" if verbose else None))
        fp32_max = max(fp32.values())
        parity = {"steps": int(parity_steps), "inputs": "prime" if checkpoint.get("prime") else "random",
                  "fp32": fp32, "fp32_max": fp32_max, "fp32_bound": FP32_PARITY_MAX}
        log(f"parity fp32 over {parity_steps} steps: max |torch - onnxruntime| = {fp32_max:.2e} "
            f"(bound {FP32_PARITY_MAX:.0e}; mu {fp32['mu']:.2e}, sigma {fp32['sigma']:.2e}, state {fp32['state']:.2e})")
        if not fp32_max <= FP32_PARITY_MAX:
            raise ExportCheckError(f"fp32 parity failed: max |torch - onnxruntime| = {fp32_max:.3g} "
                                   f"over {parity_steps} steps exceeds {FP32_PARITY_MAX:g}")
        final = fp32_path
        if int8:
            int8_path = Path(tmp) / "int8.onnx"
            quantize_int8(fp32_path, int8_path)
            meta = build_metadata(checkpoint, "int8")
            write_metadata(int8_path, meta)
            check_graph(int8_path)
            q = parity_figures(reference, onnx_rollout(int8_path, frames, "parity: int8" if verbose else None))
            speed_fp32 = mean_joint_speed(fp32_path, checkpoint)
            speed_int8 = mean_joint_speed(int8_path, checkpoint)
            speed_rel = abs(speed_int8 - speed_fp32) / max(speed_fp32, 1e-9)
            parity.update({"int8": q, "int8_mu_bound": INT8_MU_MAX, "speed_fp32_m_s": speed_fp32,
                           "speed_int8_m_s": speed_int8, "speed_rel_diff": speed_rel,
                           "speed_rel_bound": INT8_SPEED_REL_MAX})
            log(f"parity int8 over {parity_steps} steps: max |torch - int8| mu {q['mu']:.2e} (bound "
                f"{INT8_MU_MAX:.0e}), sigma {q['sigma']:.2e}, state {q['state']:.2e}; mean joint speed "
                f"{speed_int8:.3f} vs fp32 {speed_fp32:.3f} m/s ({100 * speed_rel:.1f} %, bound "
                f"{100 * INT8_SPEED_REL_MAX:.0f} %)")
            if not q["mu"] <= INT8_MU_MAX:
                raise ExportCheckError(f"int8 parity failed: max |torch - int8| on mu = {q['mu']:.3g} exceeds {INT8_MU_MAX:g}")
            if not speed_rel <= INT8_SPEED_REL_MAX:
                raise ExportCheckError(f"int8 motion check failed: mean joint speed {speed_int8:.3f} m/s vs fp32 "
                                       f"{speed_fp32:.3f} m/s differs by {100 * speed_rel:.1f} % (> "
                                       f"{100 * INT8_SPEED_REL_MAX:.0f} %)")
            final = int8_path
        meta["parity"] = parity
        write_metadata(final, meta)
        check_graph(final)
        os.replace(final, out_path)
    return {"path": str(out_path), "bytes": out_path.stat().st_size, "quantization": meta["quantization"],
            "opset": int(opset), "parameters": sum(p.numel() for p in model.parameters()), "parity": parity}


# ----- CLI ------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="a training checkpoint, e.g. RUN_DIR/best.pt")
    parser.add_argument("--out", required=True, help="the ONNX file to write, e.g. models/NAME.onnx")
    parser.add_argument("--int8", action="store_true", help="dynamic int8 weight quantisation (~3x faster step)")
    parser.add_argument("--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (>= {MIN_OPSET})")
    parser.add_argument("--parity-steps", type=int, default=PARITY_STEPS,
                        help="length of the torch-vs-onnxruntime check rollout, frames")
    parser.add_argument("--no-card", action="store_true", help="do not write the model card NAME.md next to the model")
    parser.add_argument("--card-notes", default=None, metavar="FILE.md",
                        help="Markdown appended to the model card (the experiments that chose the recipe, limits)")


def main(args: argparse.Namespace) -> int:

    checkpoint = load_checkpoint(args.checkpoint)
    _check_checkpoint(checkpoint, str(args.checkpoint))
    notes = None
    if args.card_notes is not None:
        try:
            notes = Path(args.card_notes).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{args.card_notes}: cannot read the card notes ({type(exc).__name__})") from None
    try:
        report = export_checkpoint(checkpoint, args.out, int8=args.int8, opset=args.opset,
                                   parity_steps=args.parity_steps, verbose=True)
    except ExportCheckError as exc:
        print(f"dancer export: error: {exc}", file=sys.stderr)
        return 1
    if not args.no_card:
        card = write_model_card(checkpoint, args.checkpoint, report, report["parameters"], notes=notes)
        print(f"wrote {card}")
    parity = report["parity"]
    int8 = f", int8 mu parity {parity['int8']['mu']:.2e}" if "int8" in parity else ""
    print(f"wrote {report['path']} ({report['bytes'] / 1e6:.1f} MB, {report['quantization']}); "
          f"fp32 parity {parity['fp32_max']:.2e}{int8}")
    return 0
