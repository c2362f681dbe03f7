"""The live engine: owns the model, the sampler, the LSTM state, the feature stream and the clock.

Each frame (time k / 30 s): take the audio up to that time, push it through the feature stream,
use the newest feature row (the silence vector before the first one: `align_to_frames`), one
model step, one mixture draw, one OSC bundle; then read the control port (bounded, non-blocking).

Many dancers (`dancers=N`): one batched onnxruntime call per frame steps N independent dancers
(one GEMM instead of N GEMVs). Each has its own LSTM state, its own sampler stream (the
sampler's per-dancer xoshiro streams) and its own prime offset: dancer i is primed with the
prime rotated to start at `prime_offsets(T, N)[i]` and follows it from there. They share the
song's features and the controls (temperatures, mode, pause, reset). OSC: one bundle per
dancer per frame (its own encoder, prefix `/dancer/<i>`), so a datagram stays ~1 KB whatever
N is (22 joints x 256 dancers in one bundle would pass UDP's 64 KB limit). With N == 1 every
shape and behaviour is the single-dancer one: `step` returns (66,), `last_pose` is (66,).
Listeners and the recorder see dancer 0.

Modes (contract): `follow` feeds the priming recording's pose at the current index (the prime
loops) with the live features, and emits the prediction; `generate` feeds back its own sampled
pose. At start-up the model is run through the whole prime quietly (follow), and the state right
after it is kept as a snapshot: `/dancer/reset` and any bad output restore it.

One representation per stage of a frame: the model's sampled pose (units, 0..1 over the
training range) is decoded to metres once; the bone lock (engine.skeleton.project_to_bones) and
every bad-output rule apply to those metres; they are encoded to units once, as the next input.

Bad output (NaN/Inf, a coordinate beyond `engine.normalise.range_margin_m` outside
pose_min/pose_max: half the span, at least 20 cm, or a body shape outside the training set's:
engine.plausibility, counted in stats["collapses"]) puts that dancer (only) back at the snapshot,
state and pose together: a restored state fed the pose it had just before diverging is not a
state the model has seen with that pose, and diverged again on the next frame (measured on the
default model before this rule: it reset on most frames, a frozen dancer). What goes
out repeats the last good pose on the bad frame and cross-fades to the restarted dance over
RESET_BLEND_FRAMES (on the skeleton with the bone lock), so a reset is a 0.3 s glide, not a jump;
the model itself is fed its own coherent poses. NaN never goes out. Bad audio (NaN/Inf, huge values, any channel count) is cleaned and mixed
down by the feature stream; a block it cannot take is skipped; none stops the stream.

Cold cache (docs/performance-notes.md): at 30 Hz the weights fall out of the caches between
frames, so a paced step costs 2-3x a back-to-back one. `prewarm_ms > 0` runs one throwaway step
on a dummy state (its own IOBinding and buffers, the real state untouched) that many ms before
each deadline, so the frame's step finds the weights in cache. Measured by `dancer bench`.

`Engine.run()` is the real-time loop; `Engine.run_offline(features)` is the same step with no
clock, for `dancer generate`. Per-frame times (ms) of the parts are kept in `part_ms[PARTS]`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from engine.clock import FrameClock
from engine.contract import FEATURE_NAMES, FPS, INPUT_FRAME, MODES, OUTPUTS_HEAD, POSE_DIM, state_names
from engine.normalise import pose_to_unit
from engine.reset_rule import ResetRule, lock_bones
from engine.sources import BadAudioBlock
from engine.steer import model_steer

REPORT_S = 0.5  # seconds between status callbacks
TIMING_FRAMES = 4096  # emission / compute times kept for the status and the bench
PARTS = ("features", "step", "sample", "osc")  # rows of Engine.part_ms
REALTIME_PRIORITY = 10  # SCHED_FIFO priority for --realtime (1-99; low: above every normal task)
PREWARM_SPIN_S = 0.0005  # busy wait before the warm-up step (time.sleep overshoots ~0.1 ms)
PREWARM_MAX_MS = 1e3 / FPS  # ms: the warm-up step runs within the frame period before a deadline


def silence_features(n_features: int = len(FEATURE_NAMES)) -> np.ndarray:
    """The feature vector of silence, (n_features,) float64: what frame 0 uses (align_to_frames)."""
    from engine import features
    return np.asarray(features.align_to_frames(np.zeros((1, n_features)), 1)[0], np.float64)


# ----- helpers ---------------------------------------------------------------------------------


def prime_offsets(n_frames: int, dancers: int) -> np.ndarray:
    """(dancers,) int: where in a prime of n_frames each dancer starts, spread evenly (0 for dancer 0)."""
    return (np.arange(dancers) * n_frames) // max(dancers, 1)


def set_realtime(priority: int = REALTIME_PRIORITY) -> str | None:
    """Put this process on SCHED_FIFO at `priority`, so busy neighbours cannot preempt a frame
    (on a loaded shared machine their ~4 ms time slices set the p99). None on success, else why not.
    The loop sleeps between frames, so it takes no more CPU than before."""
    import os
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (AttributeError, OSError) as exc:  # no permission (CAP_SYS_NICE), or not Linux
        return str(exc) or type(exc).__name__
    return None


def check_prewarm_ms(value: float) -> None:
    """UsageError unless 0 <= value < PREWARM_MAX_MS (`--prewarm-ms` of `dancer run` and `dancer bench`)."""
    if not 0 <= value < PREWARM_MAX_MS:
        from engine.errors import UsageError
        raise UsageError(f"--prewarm-ms {value}: must be in [0, {PREWARM_MAX_MS:.1f})")


class Prewarmer:
    """One throwaway batch-1 step on the model's session with its own zero state and buffers.

    Reading every weight once brings them back into cache before the real step. The buffers are
    attributes for as long as the binding lives (onnxruntime keeps raw pointers).
    """

    def __init__(self, model):
        f32 = np.float32
        self.session = model.session
        self.binding = self.session.io_binding()
        self._buffers = []

        def bind(method, name, shape):
            array = np.zeros(shape, f32)
            self._buffers.append(array)
            method(name, "cpu", 0, f32, list(shape), array.ctypes.data)

        bind(self.binding.bind_input, INPUT_FRAME, (1, POSE_DIM + model.n_features))
        sizes = [size for size in model.hidden for _ in ("h", "c")]
        for name, size in zip(state_names(len(model.hidden)), sizes):
            bind(self.binding.bind_input, name, (1, size))
            bind(self.binding.bind_output, f"{name}_out", (1, size))
        pi_name, mu_name, sigma_name = OUTPUTS_HEAD
        bind(self.binding.bind_output, pi_name, (1, model.mixtures))
        bind(self.binding.bind_output, mu_name, (1, model.mixtures, POSE_DIM))
        bind(self.binding.bind_output, sigma_name, (1, model.mixtures, POSE_DIM))

    def __call__(self) -> None:
        self.session.run_with_iobinding(self.binding)


@dataclass
class PrimeState:
    """One prime as the engine holds it: poses (T, 66) metres, features (T, F) raw, offsets (B,)
    int (each dancer's start in it), snapshot (LSTM state list, poses (B, 66) metres) after it."""

    poses: np.ndarray
    features: np.ndarray
    offsets: np.ndarray
    snapshot: tuple | None = None


class Engine:
    """model: an engine.step_model.StepModel, e.g. DancerModel (resized to `dancers`). sampler:
    MixtureSampler (resized to `dancers`). source: engine.sources.Source or None. sender: OscSender or None. encoder: FrameEncoder, or a
    list of `dancers` FrameEncoders (one prefix each), or None. control: ControlPort or None.
    prime: (poses (T, 66) metres, features (T, F) raw or None) or None for the model's own.
    recorder: object with append(pose (66,), features (F,)) or None (dancer 0).
    F = model.n_features: the engine computes the model's own feature list (model.features).
    prewarm_ms: > 0 runs a throwaway step that long before each deadline (Engine.run only).
    Build one with engine.build.build_engine; change one through its methods (set_temperature,
    pause, set_mode, reset_to_prime, select_prime, ...), which the control port and the viewer use.
    """

    def __init__(self, model, sampler, source=None, sender=None, encoder=None, control=None,
                 mode: str = "generate", temperature: float = 1.0, sigma_temperature: float = 1.0,
                 prime=None, recorder=None, dancers: int = 1, prewarm_ms: float = 0.0,
                 bone_lock: bool = True, steer: bool = True):
        # every sampled pose goes back onto the model's skeleton (lock_bones), or a free run's
        # limbs drift off the body within a minute
        self.bone_lock = bool(bone_lock)
        # and a body shape past the training range is pulled back (engine.steer), or the free run
        # folds and resets to the prime several times a minute
        self.steer = model_steer(model, on=steer, bone_lock=self.bone_lock)
        if mode not in MODES:
            raise ValueError(f"mode {mode!r}")
        if int(dancers) < 1:
            raise ValueError(f"dancers must be >= 1, got {dancers}")
        self.dancers = int(dancers)
        self.rule = ResetRule(model, self.dancers, model.bone_lengths if self.bone_lock else None)  # bad output
        self.model, self.sampler = model, sampler
        if model.batch != self.dancers:
            model.reset(batch=self.dancers)
        if sampler.batch != self.dancers:
            sampler.reset(batch=self.dancers)
        self.source, self.sender, self.control = source, sender, control
        if encoder is not None and not isinstance(encoder, (list, tuple)):
            encoder = [encoder]
        if encoder is not None and len(encoder) != self.dancers:
            raise ValueError(f"need one encoder per dancer ({self.dancers}), got {len(encoder)}")
        self.encoders = encoder
        self.recorder = recorder
        # frame listeners: f(engine, frame_index, pose (66,) metres, features (F,)) once per emitted
        # frame (engine.viewer; dancer 0); pollers: f(engine) between frames, where the control port is read
        self.listeners: list = []
        self.pollers: list = []
        self.mode = mode
        self.temperature, self.sigma_temperature = float(temperature), float(sigma_temperature)
        self.paused = False
        self.primes = None  # engine.primes.PrimeBank of --primes DIR (set_primes), for /dancer/prime
        self.silence = silence_features(model.n_features)
        if prime is None:
            poses, feats = model.prime_poses, model.prime_features
        else:
            poses, feats = prime
        if poses is None:
            from engine.skeleton import REST_POSE_M
            poses, feats = REST_POSE_M.reshape(1, POSE_DIM), None
        self._use_prime_arrays(poses, feats)
        self.features = self.silence.copy()
        if source is not None:
            source.open_features(model.features)
        self.frame = 0  # frames emitted
        self.follow_index = 0
        self.stats = {"resets": 0, "collapses": 0, "steered": 0, "bad_blocks": 0, "bad_features": 0, "control_resets": 0,
                      "late_wakes": 0}
        self.clock = FrameClock(FPS)
        self.step_ms = np.zeros(TIMING_FRAMES)
        self.emit_times = np.zeros(TIMING_FRAMES)
        self.part_ms = np.zeros((len(PARTS), TIMING_FRAMES))
        self._marks = np.zeros(3)  # perf_counter after encode+step, after sampling (this frame)
        self.prewarm_s = max(float(prewarm_ms), 0.0) / 1e3
        self.prewarmer = Prewarmer(model) if self.prewarm_s > 0 and hasattr(model, "session") else None
        self._set_poses(np.tile(self.prime_poses[-1], (self.dancers, 1)))  # (B, 66) metres
        self.prime()

    # ----- state ------------------------------------------------------------------------------

    @property
    def last_pose(self) -> np.ndarray:
        """The last emitted pose: (66,) metres for one dancer, (B, 66) for several."""
        return self.last_poses[0] if self.dancers == 1 else self.last_poses

    @last_pose.setter
    def last_pose(self, pose) -> None:
        self._set_poses(np.array(np.broadcast_to(np.asarray(pose, np.float64), (self.dancers, POSE_DIM))))

    @property
    def feature_stream(self):
        """The source's engine.features.FeatureStream (None without an audio source)."""
        return None if self.source is None else self.source.feature_stream

    def _set_poses(self, poses: np.ndarray) -> None:
        """(B, 66) metres: the pose emitted and the pose the model is fed next, with no glide."""
        self.last_poses = poses  # what goes out
        self.model_poses = poses.copy()  # what generate mode feeds back (differs while gliding)
        self.rule.clear_glide()

    def _use_prime_arrays(self, poses, feats) -> None:
        """poses (T, 66) metres, feats (T, F) raw or None (silence) become the prime; not run yet."""
        self.prime_poses = np.asarray(poses, np.float64).reshape(-1, POSE_DIM)
        self.prime_features = (np.tile(self.silence, (len(self.prime_poses), 1)) if feats is None
                               else np.asarray(feats, np.float64).reshape(len(self.prime_poses), self.model.n_features))
        self.offsets = prime_offsets(len(self.prime_poses), self.dancers)  # (B,)

    def prime(self) -> None:
        """Run the model through the prime quietly and keep the state after it as the snapshot."""
        self.model.reset()
        n = len(self.prime_poses)
        poses = self.last_poses.copy()
        for t in range(n):
            idx = (self.offsets + t) % n
            frame = self.model.encode(self.prime_poses[idx], self.prime_features[idx])
            pi, mu, sigma = self.model.step(frame)
        decoded = self._draw(pi, mu, sigma)
        good, _ = self._good(decoded)
        poses[good] = decoded[good]
        self.rule.keep(poses)
        self._set_poses(poses)
        self.follow_index = 0

    def prime_state(self) -> PrimeState:
        """The current prime and its snapshot (for engine.primes.PrimeBank)."""
        return PrimeState(self.prime_poses, self.prime_features, self.offsets, self.rule.snapshot)

    def set_prime(self, poses, features=None) -> PrimeState:
        """Make poses (T, 66) metres with features (T, F) raw (None: silence) the prime, run the
        model through it (state and pose restart from its snapshot) -> its PrimeState."""
        self._use_prime_arrays(poses, features)
        self.prime()
        return self.prime_state()

    def restore_prime(self, state: PrimeState) -> None:
        """Go back to a PrimeState from prime_state()/set_prime(): prime, snapshot state and pose."""
        self.prime_poses, self.prime_features, self.offsets = state.poses, state.features, state.offsets
        self.rule.snapshot = state.snapshot
        snapshot_state, poses = state.snapshot
        self.model.state = snapshot_state
        self._set_poses(np.array(poses, np.float64))
        self.follow_index = 0

    def set_recorder(self, recorder) -> None:
        """recorder: append(pose (66,) metres, features (F,) raw) per emitted frame (dancer 0), or None."""
        self.recorder = recorder

    def set_primes(self, bank) -> None:
        """bank: engine.primes.PrimeBank (built on this engine), for /dancer/prime i."""
        self.primes = bank

    def select_prime(self, index: int) -> None:
        """/dancer/prime i: switch to prime i of the bank; ValueError without a bank or out of range."""
        if self.primes is None:
            raise ValueError("no primes: start the engine with --primes DIR")
        self.primes.select(self, index)

    def reset_to_prime(self) -> None:
        """/dancer/reset: LSTM state and pose back to the prime's snapshot."""
        state, poses = self.rule.snapshot
        self.model.state = state
        self._set_poses(poses.copy())
        self.follow_index = 0
        self.stats["control_resets"] += 1

    def set_mode(self, mode: str) -> None:
        """'follow' or 'generate' (engine.contract.MODES); ValueError otherwise."""
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} is not follow or generate")
        self.mode = mode

    def set_temperature(self, value: float) -> None:
        """Mixture-weight temperature (> 0, checked by the caller)."""
        self.temperature = float(value)

    def set_sigma_temperature(self, value: float) -> None:
        """Spread temperature (>= 0, checked by the caller)."""
        self.sigma_temperature = float(value)

    def pause(self) -> None:
        """Stop emitting (the features keep being read, the state is kept)."""
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    def set_osc_features(self, feats) -> None:
        """/dancer/features: exactly the model's features, in its order (ValueError otherwise);
        used by an `osc` source, ignored by the others."""
        if len(feats) != self.model.n_features:
            raise ValueError(f"takes {self.model.n_features} floats (the model's features: "
                             f"{', '.join(self.model.features)}), got {len(feats)}")
        if self.source is not None:
            self.source.set_features(feats)

    def status(self) -> tuple:
        """(frame i, fps f, mode s, temperature f, sigma_temperature f, overruns i)."""
        return (int(self.frame), float(self.fps()), self.mode, float(self.temperature),
                float(self.sigma_temperature), int(self.clock.overruns))

    def beat_now(self) -> tuple[float, float, float] | None:
        """(tempo BPM, phase rad, confidence 0..1) of the feature stream's beat tracker, or None
        when it does not run (no audio source, or a model without the beat features)."""
        stream = self.feature_stream
        return stream.beat_now if stream is not None and stream.beat else None

    def fps(self) -> float:
        n = min(self.frame, FPS + 1)  # the last second of emissions
        if n < 2:
            return 0.0
        i = self.frame - 1
        span = self.emit_times[i % TIMING_FRAMES] - self.emit_times[(i - n + 1) % TIMING_FRAMES]
        return (n - 1) / span if span > 0 else 0.0

    # ----- one frame --------------------------------------------------------------------------

    def _draw(self, pi, mu, sigma) -> np.ndarray:
        """One mixture draw per dancer, decoded to metres once and, with the bone lock, put back
        on the skeleton, and with the body keeper pulled back into the training set's body shape
        -> (B, 66) float64 metres (non-finite rows left as drawn)."""
        units = self.sampler.sample(pi, mu, sigma, self.temperature, self.sigma_temperature)
        poses = self.model.decode(units)
        if self.bone_lock:
            poses = lock_bones(poses, self.model.bone_lengths)
        if self.steer is not None:
            poses, steered = self.steer.apply(poses)
            self.stats["steered"] += int(steered.sum())
        if self.model.carries_corrections and self.mode != "follow":
            # what is fed next is poses, not the draw: the delay line takes the same correction
            delta = pose_to_unit(poses, self.model.pose_min, self.model.pose_max) - units
            finite = np.isfinite(delta).all(axis=1)
            self.model.carry_correction(delta[finite], finite)
        return poses

    def _good(self, poses_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """poses_m (B, 66) metres -> (good (B,), plausible (B,)): the rule with this engine's sampler."""
        return self.rule.good(poses_m, self.sampler.last_bad)

    def step(self, feats: np.ndarray) -> np.ndarray:
        """features (F,) raw -> the poses to emit, (66,) float64 metres for one dancer, (B, 66)
        for several; always finite."""
        if self.mode == "follow":
            idx = (self.offsets + self.follow_index) % len(self.prime_poses)
            pose_in = self.prime_poses[idx]
            self.follow_index += 1
        else:
            pose_in = self.model_poses
            self.model.forget_previous_pose()  # a blind model: its draws' noise must not become velocity
        frame = self.model.encode(pose_in, np.broadcast_to(feats, (self.dancers, len(feats))))
        pi, mu, sigma = self.model.step(frame)
        self._marks[0] = time.perf_counter()
        poses = self._draw(pi, mu, sigma)  # (B, 66) metres: for the rule and what is fed back
        self.model_poses, self.last_poses, bad, _ = self.rule.apply(poses, self.sampler.last_bad, self.last_poses)
        if bad.any():  # the rule keeps the counts per dancer; stats shows their sums
            self.stats["resets"], self.stats["collapses"] = int(self.rule.resets.sum()), int(self.rule.collapses.sum())
        self._marks[1] = time.perf_counter()
        return self.last_pose

    def update_features(self, t_s: float) -> None:
        """Bring self.features up to time t_s from the source: its newest finite row."""
        if self.source is None:
            return
        try:
            rows = self.source.feature_rows(t_s)
        except BadAudioBlock:
            self.stats["bad_blocks"] += 1  # wrong shape or dtype: skip it, keep the last features
            return
        if rows is None or not len(rows):
            return
        row = np.asarray(rows[-1], np.float64)
        if np.isfinite(row).all():
            self.features = row
        else:
            self.stats["bad_features"] += 1

    def tick(self, t_s: float) -> None:
        """One frame at clock time t_s: features, step, sample, emit."""
        start = time.perf_counter()
        self.update_features(t_s)
        if self.paused:
            return
        after_features = time.perf_counter()
        feats = self.features
        self.step(feats)
        poses = self.last_poses
        after_sample = time.perf_counter()
        if self.encoders is not None and self.sender is not None:
            for b, encoder in enumerate(self.encoders):
                self.sender.send(encoder.bundle(self.frame, poses[b], feats))
        after_osc = time.perf_counter()
        if self.recorder is not None:
            self.recorder.append(poses[0], feats)
        for listener in self.listeners:
            listener(self, self.frame, poses[0], feats)
        end = time.perf_counter()
        i = self.frame % TIMING_FRAMES
        self.step_ms[i] = (end - start) * 1e3
        part = self.part_ms[:, i]
        part[0] = (after_features - start) * 1e3
        part[1] = (self._marks[0] - after_features) * 1e3
        part[2] = (after_sample - self._marks[0]) * 1e3
        part[3] = (after_osc - after_sample) * 1e3
        self.emit_times[i] = end
        self.frame += 1

    # ----- loops ------------------------------------------------------------------------------

    def _wait_next(self) -> int:
        """clock.wait_next(), with the throwaway pre-deadline step when prewarming."""
        if self.prewarmer is not None:
            due = self.clock.deadline(self.clock.k + 1)
            wake = due - self.prewarm_s
            now = self.clock.clock()
            if now < wake:  # otherwise the frame ran late: no time to warm, just wait
                if wake - now > PREWARM_SPIN_S:
                    time.sleep(wake - now - PREWARM_SPIN_S)
                while self.clock.clock() < wake:
                    pass
                # a loaded machine can oversleep by ms: warm only with half the lead still left
                if self.clock.clock() < wake + 0.5 * self.prewarm_s:
                    self.prewarmer()
                if self.clock.clock() > due:
                    # overslept, or the warm-up was preempted: this frame goes out late, as after
                    # an oversleep inside FrameClock.wait_next, instead of being dropped as an overrun
                    self.stats["late_wakes"] += 1
                    self.clock.k += 1
                    return self.clock.k
        return self.clock.wait_next()

    def run(self, seconds: float | None = None, should_stop=lambda: False, report=None) -> None:
        """Real time until `seconds` of clock time have passed, should_stop() is true or a file
        source has played to its end.

        report(engine) is called about every REPORT_S seconds, after a frame's send.
        """
        self.clock.restart()
        next_report = REPORT_S
        k = 0
        while True:
            t_s = k / FPS
            self.tick(t_s)
            if self.control is not None:
                self.control.poll(self)
            for poll in self.pollers:
                poll(self)
            if report is not None and t_s >= next_report:
                report(self)
                next_report = t_s + REPORT_S
            if should_stop() or (seconds is not None and (k + 1) / FPS >= seconds - 1e-9):
                break
            if self.source is not None and self.source.finished:
                break  # an audio FILE without --loop has played to its end
            k = self._wait_next()

    def run_offline(self, features: np.ndarray, progress=None) -> np.ndarray:
        """features (T, F) raw, aligned to frames (align_to_frames) -> poses (T, 66) float32 metres
        for one dancer, (T, B, 66) for several."""
        features = np.asarray(features, np.float64)
        out = np.empty((len(features), self.dancers, POSE_DIM), np.float32)
        for t in range(len(features)):
            row = features[t]
            self.features = row if np.isfinite(row).all() else self.features
            self.step(self.features)
            out[t] = self.last_poses
            if self.recorder is not None:
                self.recorder.append(out[t, 0], self.features)
            if progress is not None:
                progress.update(1)
        self.frame += len(features)
        return out[:, 0] if self.dancers == 1 else out
