"""The engine's model runner: an onnxruntime session on the contract's single-step graph.

One `DancerModel` owns the session, the checked metadata and the LSTM state. Per step it copies
the frame into a bound input buffer and runs with IOBinding into pre-allocated numpy outputs, so
a step allocates nothing on the Python side. The state is double-buffered: the `h*_out`/`c*_out`
of one step are bound as the `h*`/`c*` inputs of the next by swapping between two prepared
bindings. The buffers live as attributes of the model for as long as the bindings do (onnxruntime
keeps raw pointers; a garbage-collected buffer crashed it, docs/performance-notes.md).

Never imports torch: a live daemon needs only onnxruntime and numpy.
"""

from __future__ import annotations

import json
import os

import numpy as np

from engine.contract import (FORMAT_VERSION, INPUT_FRAME, JOINT_SHAPE, METADATA_KEY, N_COORDS, OUTPUTS_HEAD,
                             POSE_DIM, REQUIRED_META, state_names)
from engine.errors import UsageError
from engine.plausibility import OFF, check_body_range
from engine.plausibility import limits as body_limits
from engine.skeleton import REST_POSE_M, joint_bone_lengths
from engine.normalise import apply_feature_norm, check_feature_norm, pose_to_unit, unit_to_pose


class ModelError(UsageError):
    """The model file is unusable; the message names the file and what is wrong."""


class DancerModel:
    """onnxruntime session + checked metadata + LSTM state for `batch` dancers.

    threads: intra-op threads (1 is fastest at the 30 Hz cadence, docs/performance-notes.md).
    spin: let onnxruntime's intra-op workers spin between calls (only matters with threads > 1).
    """

    def __init__(self, path: str | os.PathLike, threads: int = 1, batch: int = 1, spin: bool = False,
                 optimise: bool = True):
        import onnxruntime as ort  # deferred: `dancer --help` must not pay for it

        self.path = str(path)
        if not os.path.isfile(self.path):
            raise ModelError(f"{self.path}: no such model file")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = (ort.GraphOptimizationLevel.ORT_ENABLE_ALL if optimise
                                         else ort.GraphOptimizationLevel.ORT_DISABLE_ALL)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
        opts.log_severity_level = 3  # errors only: warnings about unused initialisers are noise here
        try:
            self.session = ort.InferenceSession(self.path, sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own pybind types (InvalidProtobuf, Fail, ...)
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ModelError(f"{self.path}: not a readable ONNX model ({first[:200]})") from None
        self.threads = int(threads)
        self.meta = self._read_meta()
        self._check_meta()
        self._check_graph()
        self.batch = 0
        self.reset(batch=batch)

    # ----- metadata ---------------------------------------------------------------------------

    def _fail(self, what: str) -> ModelError:
        return ModelError(f"{self.path}: {what}")

    def _read_meta(self) -> dict:
        props = self.session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in props:
            raise self._fail(f"no {METADATA_KEY!r} metadata (not exported by `dancer export`?)")
        try:
            meta = json.loads(props[METADATA_KEY])
        except json.JSONDecodeError as exc:
            raise self._fail(f"{METADATA_KEY!r} metadata is not valid JSON ({exc})") from None
        if not isinstance(meta, dict):
            raise self._fail(f"{METADATA_KEY!r} metadata must be a JSON object")
        return meta

    def _check_meta(self) -> None:
        meta = self.meta
        missing = [key for key in REQUIRED_META if key not in meta]
        if missing:
            raise self._fail(f"metadata lacks {', '.join(missing)}")
        if meta["format_version"] != FORMAT_VERSION:
            raise self._fail(f"metadata format_version {meta['format_version']!r}, this engine reads {FORMAT_VERSION}")
        hidden = meta["hidden"]
        if not (isinstance(hidden, list) and hidden and all(isinstance(h, int) and h > 0 for h in hidden)):
            raise self._fail(f"metadata hidden must be a list of positive layer sizes, got {hidden!r}")
        if not (isinstance(meta["mixtures"], int) and meta["mixtures"] > 0):
            raise self._fail(f"metadata mixtures must be a positive integer, got {meta['mixtures']!r}")
        if not (isinstance(meta["features"], list) and meta["features"]):
            raise self._fail("metadata features must be a non-empty list of names")
        if not (isinstance(meta["joints"], list) and len(meta["joints"]) * N_COORDS == POSE_DIM):
            raise self._fail(f"metadata joints must list {POSE_DIM // N_COORDS} names")
        self.hidden = list(hidden)
        # --head velocity (export/model.py): the last POSE_DIM units of h0 hold the pose fed last
        training = meta.get("training") or {}
        self.velocity_head = training.get("head") == "velocity" and hidden[0] > POSE_DIM
        # trained also without the previous pose (--velocity-dropout > 0): it free-runs without it;
        # otherwise a free run's corrections to a draw go into the delay line (carry_correction)
        self.generate_blind = self.velocity_head and float(training.get("velocity_dropout") or 0) > 0
        self.carries_corrections = self.velocity_head and not self.generate_blind
        self.mixtures = int(meta["mixtures"])
        self.n_features = len(meta["features"])
        self.fps = meta["fps"]
        self.sample_rate = meta["sample_rate"]
        self.joints = list(meta["joints"])
        self.features = list(meta["features"])
        try:  # the engine computes exactly the model's features: any it does not know is fatal here
            from engine.features import feature_columns
            feature_columns(self.features)
        except ValueError as exc:
            raise self._fail(f"metadata features: {exc}") from None
        try:
            check_feature_norm(meta["feature_norm"], self.n_features)
        except ValueError as exc:
            raise self._fail(f"metadata {exc}") from None
        self.feature_norm = meta["feature_norm"]
        self.pose_min = self._vector("pose_min")
        self.pose_max = self._vector("pose_max")
        if np.any(self.pose_max < self.pose_min):
            raise self._fail("metadata pose_max is below pose_min somewhere")
        self.prime_poses = self.prime_features = None
        prime = meta.get("prime")
        if prime:
            try:
                poses = np.asarray(prime["poses"], dtype=np.float64)
                feats = prime.get("features")
                feats = None if feats is None else np.asarray(feats, dtype=np.float64)
            except (KeyError, TypeError, ValueError) as exc:
                raise self._fail(f"metadata prime is malformed ({exc})") from None
            if poses.ndim != 2 or poses.shape[1] != POSE_DIM or len(poses) == 0:
                raise self._fail(f"metadata prime poses must be (T, {POSE_DIM}), got {poses.shape}")
            if feats is not None and feats.shape != (len(poses), self.n_features):
                raise self._fail(f"metadata prime features must be ({len(poses)}, {self.n_features}), got {feats.shape}")
            self.prime_poses, self.prime_features = poses, feats
        # the skeleton the model dances on: its prime's bone lengths (the rest pose without a prime)
        self.bone_lengths = joint_bone_lengths(
            self.prime_poses.reshape(-1, *JOINT_SHAPE) if self.prime_poses is not None else REST_POSE_M)
        # the body-plausibility rule's bounds (engine.plausibility), the training set's, stored at
        # export. A model made before the rule has none and the rule is off for it: its prime alone
        # (one 10 s recording) is far narrower than the training set (measured: it flags half the
        # frames of the old default model's free runs whose hands reach as far as training did).
        self.body_range = meta.get("body_range")
        if self.body_range is not None:
            try:
                check_body_range(self.body_range)
            except ValueError as exc:
                raise self._fail(f"metadata {exc}") from None
        self.body_bounds = body_limits(self.body_range) if self.body_range is not None else OFF

    def _vector(self, key: str) -> np.ndarray:
        try:
            values = np.asarray(self.meta[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise self._fail(f"metadata {key} must be {POSE_DIM} numbers") from None
        if values.shape != (POSE_DIM,) or not np.all(np.isfinite(values)):
            raise self._fail(f"metadata {key} must be {POSE_DIM} finite numbers, got shape {values.shape}")
        return values

    def _check_graph(self) -> None:
        names = state_names(len(self.hidden))
        sizes = [h for h in self.hidden for _ in ("h", "c")]
        want_in = {INPUT_FRAME: [POSE_DIM + self.n_features]}
        want_in.update({name: [size] for name, size in zip(names, sizes)})
        want_out = dict(zip(OUTPUTS_HEAD, ([self.mixtures], [self.mixtures, POSE_DIM], [self.mixtures, POSE_DIM])))
        want_out.update({f"{name}_out": [size] for name, size in zip(names, sizes)})
        for kind, got, want in (("input", self.session.get_inputs(), want_in),
                                ("output", self.session.get_outputs(), want_out)):
            got_names = [arg.name for arg in got]
            if sorted(got_names) != sorted(want):
                raise self._fail(f"graph {kind}s are {got_names}, the contract for hidden {self.hidden} wants {list(want)}")
            for arg in got:
                if arg.type != "tensor(float)":
                    raise self._fail(f"graph {kind} {arg.name!r} is {arg.type}, want tensor(float)")
                shape = list(arg.shape)
                # The batch axis is symbolic (a name) or unknown; the rest must match exactly.
                if len(shape) != 1 + len(want[arg.name]) or [int(d) if isinstance(d, int) else d for d in shape[1:]] != want[arg.name]:
                    raise self._fail(f"graph {kind} {arg.name!r} has shape {shape}, want [batch, "
                                     f"{', '.join(map(str, want[arg.name]))}]")
        self._state_names = names

    # ----- normalisation ----------------------------------------------------------------------

    def encode(self, poses_m: np.ndarray, features_raw: np.ndarray) -> np.ndarray:
        """poses_m (B, 66) metres, features_raw (B, F) raw -> frame (B, 66 + F) float32."""
        units = pose_to_unit(poses_m, self.pose_min, self.pose_max)
        feats = apply_feature_norm(features_raw, self.feature_norm)
        return np.concatenate([units.reshape(feats.shape[:-1] + (POSE_DIM,)), feats], axis=-1).astype(np.float32, copy=False)

    def decode(self, units: np.ndarray) -> np.ndarray:
        """units (B, 66) normalised -> (B, 66) float64 metres."""
        return unit_to_pose(units, self.pose_min, self.pose_max)

    # ----- state and step ---------------------------------------------------------------------

    def reset(self, batch: int | None = None) -> None:
        """Zero the LSTM state; with `batch`, resize every buffer for that many dancers."""
        if batch is not None and int(batch) != self.batch:
            if int(batch) < 1:
                raise ValueError(f"batch must be >= 1, got {batch}")
            self._allocate(int(batch))
        for buffer in self._states[self._current]:
            buffer.fill(0.0)

    def _allocate(self, batch: int) -> None:
        self.batch = batch
        f32 = np.float32
        self._frame = np.zeros((batch, POSE_DIM + self.n_features), f32)
        self._pi = np.zeros((batch, self.mixtures), f32)
        self._mu = np.zeros((batch, self.mixtures, POSE_DIM), f32)
        self._sigma = np.zeros((batch, self.mixtures, POSE_DIM), f32)
        sizes = [h for h in self.hidden for _ in ("h", "c")]
        self._states = [[np.zeros((batch, size), f32) for size in sizes] for _ in range(2)]
        self._bindings = [self._bind(src, 1 - src) for src in range(2)]
        self._current = 0  # index of the buffer set holding the current state

    def _bind(self, src: int, dst: int):
        binding = self.session.io_binding()

        def bind(method, name, array):
            method(name, "cpu", 0, np.float32, list(array.shape), array.ctypes.data)

        bind(binding.bind_input, INPUT_FRAME, self._frame)
        for name, buf_in, buf_out in zip(self._state_names, self._states[src], self._states[dst]):
            bind(binding.bind_input, name, buf_in)
            bind(binding.bind_output, f"{name}_out", buf_out)
        for name, array in zip(OUTPUTS_HEAD, (self._pi, self._mu, self._sigma)):
            bind(binding.bind_output, name, array)
        return binding

    @property
    def state(self) -> list[np.ndarray]:
        """Copies of the current state, [h0, c0, h1, c1, ...], each (B, H_l) float32."""
        return [buffer.copy() for buffer in self._states[self._current]]

    @state.setter
    def state(self, arrays: list[np.ndarray]) -> None:
        arrays = [np.asarray(a, dtype=np.float32) for a in arrays]
        if len(arrays) != len(self._state_names):
            raise ValueError(f"state needs {len(self._state_names)} arrays ({', '.join(self._state_names)}), got {len(arrays)}")
        batch = arrays[0].shape[0] if arrays[0].ndim == 2 else -1
        for name, array, size in zip(self._state_names, arrays, [h for h in self.hidden for _ in "hc"]):
            if array.shape != (batch, size):
                raise ValueError(f"state {name} must be ({batch}, {size}), got {array.shape}")
        if batch != self.batch:
            self._allocate(batch)
        for buffer, array in zip(self._states[self._current], arrays):
            np.copyto(buffer, array)

    def forget_previous_pose(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Before a free-running step: a generate_blind model's delay line of those rows back to
        zero ("no previous pose"), so the step predicts from the pose alone, as it was trained to.
        No-op for every other model."""
        if self.generate_blind:
            self._states[self._current][0][rows, -POSE_DIM:] = 0.0

    def carry_correction(self, delta_units: np.ndarray, rows: np.ndarray | slice = slice(None)) -> None:
        """A velocity-head model extrapolates from the pose it was fed last, which its delay line
        holds. When what the next step is fed is a corrected draw (the bone lock, the body keeper),
        the same correction delta_units (R, 66) goes into the delay line of those rows, so the model's
        velocity stays the draw's: otherwise every correction is extrapolated as motion (measured:
        the keeper's pulls tripled the body speed). No-op unless carries_corrections."""
        if self.carries_corrections:
            self._states[self._current][0][rows, -POSE_DIM:] += delta_units

    def step(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """frame (B, 66 + F) float32 -> (pi_logits (B, K), mu (B, K, 66), sigma (B, K, 66)); state advanced.

        The returned arrays are the model's output buffers, overwritten by the next step: copy to keep.
        """
        if frame.shape != self._frame.shape:
            raise ValueError(f"frame must be {self._frame.shape}, got {frame.shape}")
        np.copyto(self._frame, frame, casting="same_kind")
        self.session.run_with_iobinding(self._bindings[self._current])
        self._current = 1 - self._current
        return self._pi, self._mu, self._sigma

    def step_frames(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """step() over frames (T, B, 66 + F), state carried -> stacked copies (T, B, K), (T, B, K, 66),
        (T, B, K, 66). (Named apart from export's rollouts, which sample and feed back.)"""
        outs = [tuple(a.copy() for a in self.step(frame)) for frame in frames]
        return tuple(np.stack([o[i] for o in outs]) for i in range(3))
