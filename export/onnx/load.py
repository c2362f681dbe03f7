"""A `dancer train` checkpoint rebuilt from an exported model (.onnx), for `dancer train --init`.

The package ships models/default.onnx, not its training checkpoint; fine-tuning starts from it.
The single-step graph (export/onnx/export.py) keeps every weight as an initializer: per layer one ONNX
LSTM node (W, R, B in the gate order i, o, f, c; torch's is i, f, g, o), the mixture head as a
MatMul by head.weight transposed plus head.bias, and the standardisation buffers by name. The
config is the metadata's preset with its hidden sizes and mixture count (residual or not: whichever
reproduces the graph; standardised when the graph has the buffers). The rebuilt network is
checked against the ONNX model step by step (CHECK_STEPS frames); any difference beyond
CHECK_TOL is a UsageError rather than a silently different starting point.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from engine.contract import FEATURE_NAMES, METADATA_KEY, OUTPUTS_HEAD, POSE_DIM
from engine.errors import UsageError

ONNX_TO_TORCH_GATES = (0, 2, 3, 1)  # ONNX blocks i, o, f, c -> torch's i, f, g(c), o
CHECK_STEPS = 20
CHECK_TOL = 1e-4  # fp32 rounding of the same arithmetic in two runtimes is ~1e-6


def _gates(x: np.ndarray, hidden: int) -> np.ndarray:
    return np.concatenate([x[g * hidden:(g + 1) * hidden] for g in ONNX_TO_TORCH_GATES])


def checkpoint_from_onnx(path) -> dict:
    """-> {"config", "model" (state dict), "pose_min", "pose_max", "feature_norm", "epoch", "source"}."""
    import onnx
    import torch
    from onnx import numpy_helper

    from export.model import MDRNN, PRESETS
    from export.onnx.export import onnx_rollout, torch_rollout

    path = Path(path)
    try:
        graph_model = onnx.load(str(path))
        meta = json.loads(next(p.value for p in graph_model.metadata_props if p.key == METADATA_KEY))
    except StopIteration:
        raise UsageError(f"--init: {path} has no dancer metadata (not exported by dancer export)") from None
    except Exception as exc:  # onnx raises DecodeError and friends for a file that is not a model
        raise UsageError(f"--init: {path} is not a readable ONNX model ({type(exc).__name__})") from None
    graph = graph_model.graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    preset = (meta.get("training") or {}).get("preset", "small")
    if preset not in PRESETS:
        raise UsageError(f"--init: {path} names preset {preset!r}, unknown here")
    features = list(meta.get("features") or FEATURE_NAMES)  # a beat model hears 5, not the preset's 3
    cfg = dataclasses.replace(PRESETS[preset], hidden=tuple(meta["hidden"]), mixtures=int(meta["mixtures"]),
                              n_inputs=POSE_DIM + len(features),
                              velocity=(meta.get("training") or {}).get("head") == "velocity",
                              velocity_dropout=float((meta.get("training") or {}).get("velocity_dropout") or 0.0))
    state = {}
    lstms = [n for n in graph.node if n.op_type == "LSTM"]
    if len(lstms) != len(cfg.hidden):
        raise UsageError(f"--init: {path} has {len(lstms)} LSTM layers, its metadata {len(cfg.hidden)}")
    for k, (node, hidden) in enumerate(zip(lstms, cfg.lstm_sizes)):
        w, r = inits[node.input[1]][0], inits[node.input[2]][0]
        b = inits[node.input[3]][0] if len(node.input) > 3 and node.input[3] else np.zeros(8 * hidden, np.float32)
        state[f"lstms.{k}.weight_ih_l0"] = _gates(w, hidden)
        state[f"lstms.{k}.weight_hh_l0"] = _gates(r, hidden)
        state[f"lstms.{k}.bias_ih_l0"] = _gates(b[:4 * hidden], hidden)
        state[f"lstms.{k}.bias_hh_l0"] = _gates(b[4 * hidden:], hidden)
    n_head = cfg.mixtures * (1 + 2 * cfg.n_outputs)
    head = [inits[i] for n in graph.node if n.op_type in ("MatMul", "Gemm") for i in n.input
            if i in inits and inits[i].shape in ((cfg.hidden[-1], n_head), (n_head, cfg.hidden[-1]))]
    if len(head) != 1:
        raise UsageError(f"--init: cannot find the mixture head's weights in {path}")
    state["head.weight"] = head[0].T if head[0].shape[0] == cfg.hidden[-1] else head[0]
    for name, value in inits.items():  # head.bias and the standardisation buffers keep their names
        if name.startswith("inner.") and name[len("inner."):] not in state:
            state[name[len("inner."):]] = value
    # The metadata does not say whether mu is residual (relative to the input pose): try both, keep
    # the one that reproduces the ONNX model.
    frames = np.random.default_rng(0).uniform(0, 1, (CHECK_STEPS, 2, cfg.n_inputs)).astype(np.float32)
    ref = onnx_rollout(path, frames)
    tensors = {k: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in state.items()}
    worst = np.inf
    for residual in (cfg.residual, not cfg.residual):
        candidate = dataclasses.replace(cfg, residual=residual, standardise="in_mean" in state)
        model = MDRNN(candidate)
        try:
            model.load_state_dict(tensors)
        except RuntimeError as exc:
            raise UsageError(f"--init: {path}'s weights do not fit preset {preset} "
                             f"({str(exc).splitlines()[0][:120]})") from None
        got = torch_rollout(model.eval(), frames)
        worst = max(float(np.abs(ref[k] - got[k]).max()) for k in OUTPUTS_HEAD)
        if worst < CHECK_TOL:
            cfg = candidate
            break
    else:
        raise UsageError(f"--init: the network rebuilt from {path} differs from it by {worst:.2g}; "
                         "give the training checkpoint (RUN/best.pt) instead")
    training = meta.get("training") or {}
    return {"config": dataclasses.asdict(cfg), "model": model.state_dict(), "pose_min": meta["pose_min"],
            "pose_max": meta["pose_max"], "feature_norm": meta["feature_norm"], "features": features,
            "epoch": training.get("epoch"),
            "source": str(path)}
