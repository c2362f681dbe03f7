"""The step interface the engine and `dancer evaluate` drive: one frame in, one mixture out, with
the LSTM state held by the model. engine.model.DancerModel (onnxruntime) and the PyTorch baseline
of `dancer bench` (export/bench_torch.py, `TorchStep`) both are one; tests/engine/test_step_model.py
checks that each has every member.

Shapes: B dancers (rows), F = n_features, K = mixtures, D = 66 pose values.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class StepModel(Protocol):
    batch: int  # rows B
    hidden: list[int]  # units of each LSTM layer
    mixtures: int  # K
    n_features: int  # F
    features: list[str]  # the audio features it hears, in order (engine.contract)
    pose_min: np.ndarray  # (66,) metres: the training range, the units' 0
    pose_max: np.ndarray  # (66,) metres: the units' 1
    bone_lengths: np.ndarray  # (21,) metres: the skeleton the bone lock puts draws back on
    body_bounds: object  # engine.plausibility's body range (the bad-output rule's body part)
    prime_poses: np.ndarray | None  # (T, 66) metres: the model's own prime, or None
    prime_features: np.ndarray | None  # (T, F) raw
    generate_blind: bool  # free runs forget the previous pose (a velocity head trained blind)
    carries_corrections: bool  # corrections of a draw go into its delay line (velocity head)

    def encode(self, poses_m: np.ndarray, features_raw: np.ndarray) -> np.ndarray:
        """poses_m (B, 66) metres, features_raw (B, F) -> frame (B, 66 + F) float32."""

    def decode(self, units: np.ndarray) -> np.ndarray:
        """units (B, 66) -> (B, 66) float64 metres."""

    def reset(self, batch: int | None = None) -> None:
        """Zero state (of `batch` rows when given)."""

    @property
    def state(self) -> list[np.ndarray]:
        """Copies of [h0, c0, h1, c1, ...], each (B, H_l) float32; assignable."""

    def step(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """frame (B, 66 + F) -> (pi_logits (B, K), mu (B, K, 66), sigma (B, K, 66)); state advanced."""

    def forget_previous_pose(self, rows=slice(None)) -> None:
        """Before a free-running step: a blind model's delay line of those rows to zero."""

    def carry_correction(self, delta_units: np.ndarray, rows=slice(None)) -> None:
        """A velocity head's delay line takes the correction delta_units (R, 66) of those rows."""
