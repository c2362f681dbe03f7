"""The live engine: owns the model, the sampler, the LSTM state, the feature stream and the clock.

Each frame (time k / 30 s): take the audio up to that time, push it through the feature stream,
use the newest feature row (the silence vector before the first one: `align_to_frames`), one
model step, one mixture draw, one OSC bundle; then read the control port (bounded, non-blocking).

Modes (contract): `follow` feeds the priming recording's pose at the current index (the prime
loops) with the live features, and emits the prediction; `generate` feeds back its own sampled
pose. At start-up the model is run through the whole prime quietly (follow), and the state right
after it is kept as a snapshot: `/dancer/reset` and any bad output restore it.

Bad output (NaN/Inf, or a pose more than `OUT_OF_RANGE_FRACTION` of the training range beyond
pose_min/pose_max) restores the snapshot and repeats the last good pose; NaN never goes out.
Bad audio (NaN/Inf, huge values, any channel count) is cleaned and mixed down by the feature
stream; a block it cannot take is skipped; none stops the stream.

`Engine.run()` is the real-time loop; `Engine.run_offline(features)` is the same step with no
clock, for `dancer generate`.
"""

from __future__ import annotations

import time

import numpy as np

from engine.clock import FrameClock

FPS = 30
OUT_OF_RANGE_FRACTION = 0.5  # normalised pose outside [-0.5, 1.5] counts as diverged
REPORT_S = 0.5  # seconds between status callbacks
TIMING_FRAMES = 4096  # emission / compute times kept for the status and the bench


def silence_features() -> np.ndarray:
    """The feature vector of silence, (3,) float64: what frame 0 uses (align_to_frames)."""
    from engine import features
    return np.asarray(features.align_to_frames(np.zeros((1, 3)), 1)[0], np.float64)


class Engine:
    """model: DancerModel (batch 1). sampler: MixtureSampler. source: engine.sources.Source or None.
    sender: OscSender or None. encoder: FrameEncoder or None. control: ControlPort or None.
    prime: (poses (T, 66) metres, features (T, 3) raw or None) or None for the model's own.
    recorder: object with append(pose (66,), features (3,)) or None.
    """

    def __init__(self, model, sampler, source=None, sender=None, encoder=None, control=None,
                 mode: str = "generate", temperature: float = 1.0, sigma_temperature: float = 1.0,
                 prime=None, recorder=None):
        from engine import features
        if mode not in ("follow", "generate"):
            raise ValueError(f"mode {mode!r}")
        self.model, self.sampler = model, sampler
        self.source, self.sender, self.encoder, self.control = source, sender, encoder, control
        self.recorder = recorder
        # frame listeners: f(engine, frame_index, pose (66,) metres, features (3,)) once per emitted
        # frame (engine.viewer); pollers: f(engine) between frames, where the control port is read
        self.listeners: list = []
        self.pollers: list = []
        self.mode = mode
        self.temperature, self.sigma_temperature = float(temperature), float(sigma_temperature)
        self.paused = False
        self.silence = silence_features()
        if prime is None:
            poses, feats = model.prime_poses, model.prime_features
        else:
            poses, feats = prime
        if poses is None:
            from engine.skeleton import REST_POSE_M
            poses, feats = REST_POSE_M.reshape(1, 66), None
        self.prime_poses = np.asarray(poses, np.float64).reshape(-1, 66)
        self.prime_features = (np.tile(self.silence, (len(self.prime_poses), 1)) if feats is None
                               else np.asarray(feats, np.float64).reshape(len(self.prime_poses), 3))
        self.features = self.silence.copy()
        self.feature_stream = None
        if source is not None and source.kind == "audio":
            self.feature_stream = features.FeatureStream(source.sample_rate)
        self.frame = 0  # frames emitted
        self.follow_index = 0
        self.stats = {"resets": 0, "bad_blocks": 0, "bad_features": 0, "control_resets": 0}
        self.clock = FrameClock(FPS)
        self.step_ms = np.zeros(TIMING_FRAMES)
        self.emit_times = np.zeros(TIMING_FRAMES)
        self._snapshot = None
        self.last_pose = self.prime_poses[-1].copy()
        self.prime()

    # ----- state ------------------------------------------------------------------------------

    def prime(self) -> None:
        """Run the model through the prime quietly and keep the state after it as the snapshot."""
        self.model.reset()
        pose = self.prime_poses[-1]
        for t in range(len(self.prime_poses)):
            frame = self.model.encode(self.prime_poses[t][None], self.prime_features[t][None])
            pi, mu, sigma = self.model.step(frame)
        units = self.sampler.sample(pi, mu, sigma, self.temperature, self.sigma_temperature)
        if self._good(units):
            pose = self.model.decode(units)[0]
        self._snapshot = (self.model.state, np.array(pose, np.float64))
        self.last_pose = self._snapshot[1].copy()
        self.follow_index = 0

    def reset_to_prime(self) -> None:
        state, pose = self._snapshot
        self.model.state = state
        self.last_pose = pose.copy()
        self.follow_index = 0
        self.stats["control_resets"] += 1

    def set_mode(self, mode: str) -> None:
        self.mode = mode

    def set_osc_features(self, feats) -> None:
        if self.source is not None and self.source.kind == "features":
            self.source.set(feats)

    def status(self) -> tuple:
        """(frame i, fps f, mode s, temperature f, sigma_temperature f, overruns i)."""
        return (int(self.frame), float(self.fps()), self.mode, float(self.temperature),
                float(self.sigma_temperature), int(self.clock.overruns))

    def fps(self) -> float:
        n = min(self.frame, 31)
        if n < 2:
            return 0.0
        i = self.frame - 1
        span = self.emit_times[i % TIMING_FRAMES] - self.emit_times[(i - n + 1) % TIMING_FRAMES]
        return (n - 1) / span if span > 0 else 0.0

    # ----- one frame --------------------------------------------------------------------------

    def _good(self, units: np.ndarray) -> bool:
        # NaN/Inf anywhere, or any coordinate beyond 50 % of its training range outside it
        return (not self.sampler.any_bad and bool(np.isfinite(units).all())
                and units.min() >= -OUT_OF_RANGE_FRACTION and units.max() <= 1.0 + OUT_OF_RANGE_FRACTION)

    def step(self, feats: np.ndarray) -> np.ndarray:
        """features (3,) raw -> the pose to emit, (66,) float64 metres, always finite."""
        if self.mode == "follow":
            pose_in = self.prime_poses[self.follow_index % len(self.prime_poses)]
            self.follow_index += 1
        else:
            pose_in = self.last_pose
        frame = self.model.encode(pose_in[None], feats[None])
        pi, mu, sigma = self.model.step(frame)
        units = self.sampler.sample(pi, mu, sigma, self.temperature, self.sigma_temperature)
        if not self._good(units):
            self.stats["resets"] += 1
            state, _ = self._snapshot
            self.model.state = state
            return self.last_pose  # the last good pose, repeated
        pose = self.model.decode(units)[0]
        self.last_pose = pose
        return pose

    def update_features(self, t_s: float) -> None:
        """Bring self.features up to time t_s from the source."""
        if self.source is None:
            return
        block = self.source.read_new(t_s)
        if self.source.kind == "features":
            if len(block):
                row = np.asarray(block[-1], np.float64)
                if np.isfinite(row).all():
                    self.features = row
            return
        if block is None or block.size == 0:
            return
        try:
            # the stream mixes channels down, replaces NaN/Inf by 0 and clips to [-1, 1]
            rows = self.feature_stream.push(block)
        except ValueError:
            self.stats["bad_blocks"] += 1  # wrong shape or dtype: skip it, keep the last features
            return
        if len(rows):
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
        feats = self.features
        pose = self.step(feats)
        if self.encoder is not None and self.sender is not None:
            self.sender.send(self.encoder.bundle(self.frame, pose, feats))
        if self.recorder is not None:
            self.recorder.append(pose, feats)
        for listener in self.listeners:
            listener(self, self.frame, pose, feats)
        end = time.perf_counter()
        i = self.frame % TIMING_FRAMES
        self.step_ms[i] = (end - start) * 1e3
        self.emit_times[i] = end
        self.frame += 1

    # ----- loops ------------------------------------------------------------------------------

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
            if getattr(self.source, "finished", False):
                break  # an audio FILE without --loop has played to its end
            k = self.clock.wait_next()

    def run_offline(self, features: np.ndarray, progress=None) -> np.ndarray:
        """features (T, 3) raw, aligned to frames (align_to_frames) -> poses (T, 66) float32 metres."""
        features = np.asarray(features, np.float64)
        out = np.empty((len(features), 66), np.float32)
        for t in range(len(features)):
            row = features[t]
            self.features = row if np.isfinite(row).all() else self.features
            out[t] = self.step(self.features)
            if self.recorder is not None:
                self.recorder.append(out[t], self.features)
            if progress is not None:
                progress.update(1)
        self.frame += len(features)
        return out
