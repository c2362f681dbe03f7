"""`dancer bench` with the training stack: engine.bench's paced loop plus the PyTorch baseline.

engine/ never imports torch, so the parts of the bench that need it live here:

- the `torch` pass: the same paced loop with the step done by PyTorch eager `nn.LSTM`s
  (export.model.MDRNN) of the same shape (`TorchStep`, `torch_net`);
- `--preset small|paper`: a random-weight model of that preset exported to ONNX (`preset_model`).

Without torch installed this module still imports and `dancer bench` runs engine.bench alone: no
baseline, and `--preset` is a usage error saying torch is needed. Options and printed keys are
engine.bench's (see its docstring).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from engine import bench as engine_bench
from engine.contract import POSE_DIM

PARITY_STEPS = 20  # export check steps for --preset models (the export's own check, kept short)


class TorchStep:
    """The step interface the engine uses (engine.step_model.StepModel, as DancerModel) with the
    step done by torch.

    onnx_model: the DancerModel whose normalisation, prime and sizes it borrows.
    net: export.model.MDRNN of the same hidden sizes and mixtures.
    """

    def __init__(self, onnx_model, net, threads: int = 1):
        import torch
        torch.set_num_threads(int(threads))
        self.torch, self.net, self.inner = torch, net.float().eval(), onnx_model
        self.hidden, self.mixtures, self.n_features = onnx_model.hidden, onnx_model.mixtures, onnx_model.n_features
        self.features = onnx_model.features
        self.prime_poses, self.prime_features = onnx_model.prime_poses, onnx_model.prime_features
        self.pose_min, self.pose_max = onnx_model.pose_min, onnx_model.pose_max
        self.bone_lengths = onnx_model.bone_lengths
        self.body_bounds = onnx_model.body_bounds
        self.velocity_head, self.generate_blind = onnx_model.velocity_head, onnx_model.generate_blind
        self.carries_corrections = onnx_model.carries_corrections
        self.batch = 0
        self.reset(batch=onnx_model.batch)

    def encode(self, poses_m, features_raw):
        """poses_m (B, 66) metres, features_raw (B, F) -> frame (B, 66 + F) float32 (the ONNX model's)."""
        return self.inner.encode(poses_m, features_raw)

    def decode(self, units):
        """units (B, 66) -> (B, 66) float64 metres (the ONNX model's)."""
        return self.inner.decode(units)

    def reset(self, batch: int | None = None) -> None:
        if batch is not None:
            self.batch = int(batch)
        self._state = self.net.zero_state(self.batch)

    @property
    def state(self) -> list[np.ndarray]:
        return [t.numpy().copy() for pair in self._state for t in pair]

    @state.setter
    def state(self, arrays) -> None:
        t = [self.torch.from_numpy(np.array(a, np.float32)) for a in arrays]
        self.batch = t[0].shape[0]
        self._state = [(t[i], t[i + 1]) for i in range(0, len(t), 2)]

    def _rows(self, rows):
        """A row selection (slice, or numpy index or mask) for indexing the torch state."""
        return self.torch.from_numpy(np.asarray(rows)) if isinstance(rows, np.ndarray) else rows

    def forget_previous_pose(self, rows=slice(None)) -> None:
        """As DancerModel.forget_previous_pose, on the torch state."""
        if self.generate_blind:
            self._state[0][0][self._rows(rows), -POSE_DIM:] = 0.0

    def carry_correction(self, delta_units: np.ndarray, rows=slice(None)) -> None:
        """As DancerModel.carry_correction, on the torch state."""
        if self.carries_corrections:
            self._state[0][0][self._rows(rows), -POSE_DIM:] += self.torch.from_numpy(np.asarray(delta_units, np.float32))

    def step(self, frame: np.ndarray):
        """frame (B, 66 + F) float32 -> (pi_logits (B, K), mu (B, K, 66), sigma (B, K, 66)) numpy."""
        with self.torch.no_grad():
            pi, mu, sigma, self._state = self.net.step(self.torch.from_numpy(np.ascontiguousarray(frame)), self._state)
        return pi.numpy(), mu.numpy(), sigma.numpy()


def torch_net(checkpoint: dict | None, model):
    """An MDRNN for the baseline: the checkpoint's, else random weights of the model's shape."""
    from export.onnx.export import build_model, random_checkpoint
    if checkpoint is None:  # the model's own feature list, whatever it holds (the shipped one: 6)
        checkpoint = random_checkpoint("small", seed=0, hidden=tuple(model.hidden), mixtures=model.mixtures,
                                       features=list(model.features))
    return build_model(checkpoint)


def torch_baseline(model, checkpoint: dict | None, threads: int) -> TorchStep:
    """engine.bench's `baseline` hook: the torch stand-in for `model` (same weights with a checkpoint)."""
    return TorchStep(model, torch_net(checkpoint, model), threads=threads)


def preset_model(preset: str, int8: bool, workdir: str) -> tuple[str, dict, str]:
    """engine.bench's `presets` hook: a random `preset` model exported (int8 if asked) into workdir
    -> (path, checkpoint, description)."""
    from export.onnx.export import export_checkpoint, random_checkpoint
    checkpoint = random_checkpoint(preset, seed=0)
    path = os.path.join(workdir, f"{preset}{'_int8' if int8 else ''}.onnx")
    export_checkpoint(checkpoint, path, int8=int8, parity_steps=PARITY_STEPS)
    return path, checkpoint, f"random {preset}{' int8' if int8 else ''}"


def _have_torch() -> bool:
    try:
        import torch  # noqa: F401  (only when a baseline or a --preset model is wanted)
    except ImportError:
        return False
    return True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    engine_bench.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    engine_bench.check_args(args)  # a bad argument fails at once, before torch takes seconds to import
    if not _have_torch():
        return engine_bench.main(args)
    return engine_bench.main(args, presets=preset_model, baseline=torch_baseline)
