"""Where the engine's input comes from: `mic`, an audio FILE, `noise`, or features over `osc`.

One small interface, the same for every source, so the engine never asks which kind it has:

    src.open_features(names)       the model's feature names, once, before the first frame
                                   (audio sources build their feature stream for them)
    src.start()
    src.feature_rows(t_s) -> (n, F) float64 feature rows new up to clock time t_s, or None;
                                   BadAudioBlock for an audio block the stream cannot take
    src.set_features(values)       /dancer/features: the `osc` source uses them, the others ignore them
    src.stop()
    src.kind                       "audio" or "features", for display
    src.sample_rate, src.channels
    src.stats                      dict: overflows, errors, reopens, ...

Underneath, `read_new(t_s)` is what each source produces: audio sources (n, C) float32 samples
new since the last call (t_s = engine clock time; file and noise sources use it to play in real
time); the `osc` source (n, F) feature rows, n 0 or 1.

The microphone is captured in a child process (engine/capture.py); one reader thread copies its
blocks into a single-producer / single-consumer ring (numpy array + write/read counters; each
counter has one writer, so no lock is needed). A lost device is replaced by silence and a new
child is started with backoff until the device is back.
"""

from __future__ import annotations

import itertools
import json
import os
import select
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from engine.capture import FLAG_OVERFLOW, HEADER
from engine.contract import FEATURE_NAMES, SAMPLE_RATE
from engine.errors import UsageError

RING_S = 4.0  # seconds of audio the mic ring holds
NOISE_LEVEL = 0.1  # RMS of the `noise` source, full scale 1
REOPEN_BACKOFF_S = (0.25, 0.5, 1.0, 2.0, 2.0)
# No audio for this long means the device is gone: when a JACK server dies, PortAudio neither
# calls finished_callback nor clears `active`; the callbacks just stop.
DEVICE_STALL_S = 0.5
CHILD_OPEN_TIMEOUT_S = 10.0  # importing sounddevice and opening the device, on a loaded machine
CHILD_CLOSE_S = 1.0  # a clean stop: the child closes its stream and exits within this
PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_READ_S = 1.0  # never hand more than this much audio to one tick (after a stall)


class RingBuffer:
    """SPSC ring of (capacity, C) float32; the producer writes `write`, the consumer `read`."""

    def __init__(self, capacity: int, channels: int):
        self.buf = np.zeros((capacity, channels), np.float32)
        self.capacity = capacity
        self.write = 0  # total frames written (producer only)
        self.read = 0  # total frames read (consumer only)
        self.overflows = 0  # producer only

    def push(self, block: np.ndarray) -> None:
        n = len(block)
        if n > self.capacity:
            block, n = block[-self.capacity:], self.capacity
        if self.write + n - self.read > self.capacity:
            self.overflows += 1  # the consumer skips ahead on its next pull
        start = self.write % self.capacity
        first = min(n, self.capacity - start)
        self.buf[start:start + first] = block[:first]
        if first < n:
            self.buf[:n - first] = block[first:]
        self.write += n

    def pull(self) -> np.ndarray:
        write = self.write
        if write - self.read > self.capacity:
            self.read = write - self.capacity
        n = write - self.read
        start = self.read % self.capacity
        idx = (start + np.arange(n)) % self.capacity
        out = self.buf[idx]
        self.read = write
        return out


class BadAudioBlock(ValueError):
    """An audio block the feature stream cannot take (wrong shape or dtype): the engine skips it."""


class Source:
    """An audio source: its samples go through a feature stream built for the model's features."""

    kind = "audio"
    sample_rate = SAMPLE_RATE
    channels = 1
    feature_stream = None  # engine.features.FeatureStream once open_features() ran
    finished = False  # True once a file source without loop has played to its end

    def __init__(self):
        self.stats = {"overflows": 0, "errors": 0, "reopens": 0}

    def open_features(self, names) -> None:
        """names: the model's feature names, in its order."""
        from engine.features import FeatureStream  # deferred: numba compiles on first import
        self.feature_stream = FeatureStream(self.sample_rate, names=names)

    def start(self) -> None:
        pass

    def read_new(self, t_s: float) -> np.ndarray:
        raise NotImplementedError

    def feature_rows(self, t_s: float) -> np.ndarray | None:
        """The feature rows (n, F) float64 completed by the audio up to t_s, or None when no audio
        came. BadAudioBlock when a block is not audio the stream can take."""
        block = self.read_new(t_s)
        if block is None or block.size == 0:
            return None
        try:
            # the stream mixes channels down, replaces NaN/Inf by 0 and clips to [-1, 1]
            return self.feature_stream.push(block)
        except ValueError as exc:
            raise BadAudioBlock(str(exc)) from None

    def set_features(self, values) -> None:
        """/dancer/features: an audio source computes its own, so received values are ignored."""

    def stop(self) -> None:
        pass


class ArraySource(Source):
    """Audio in memory played in real time: each call returns the samples up to t_s."""

    def __init__(self, audio: np.ndarray, sample_rate: int, loop: bool = False):
        super().__init__()
        audio = np.asarray(audio)  # dtype kept, so the features equal extract() of the file bitwise
        self.audio = audio[:, None] if audio.ndim == 1 else audio
        self.sample_rate = int(sample_rate)
        self.channels = self.audio.shape[1]
        self.loop = loop
        self.pos = 0  # samples handed out
        self.finished = False

    def read_new(self, t_s: float) -> np.ndarray:
        target = int(round(t_s * self.sample_rate))  # t_s = k / 30 exactly: no float floor slip
        n = max(0, min(target - self.pos, int(MAX_READ_S * self.sample_rate)))
        if target - self.pos > n:
            self.pos = target - n  # after a stall, skip rather than flood the features
        total = len(self.audio)
        if not self.loop:
            end = min(self.pos + n, total)
            out = self.audio[min(self.pos, total):end]
            self.pos += n
            if self.pos >= total:
                self.finished = True
                # past the end the music is over: silence keeps the features honest
                out = np.concatenate([out, np.zeros((n - len(out), self.channels), out.dtype)])
            return out
        idx = (self.pos + np.arange(n)) % total
        self.pos += n
        return self.audio[idx]


class FileSource(ArraySource):
    def __init__(self, path: str, loop: bool = False):
        from engine.audio_io import load_audio
        audio, sr = load_audio(path)
        super().__init__(audio, sr, loop)
        self.path = path


class NoiseSource(Source):
    """White noise at `level` RMS, generated in real time up to t_s."""

    def __init__(self, level: float = NOISE_LEVEL, seed: int = 0, sample_rate: int = SAMPLE_RATE):
        super().__init__()
        self.level = level
        self.sample_rate = sample_rate
        self.rng = np.random.default_rng(seed)
        self.pos = 0

    def read_new(self, t_s: float) -> np.ndarray:
        target = int(round(t_s * self.sample_rate))  # t_s = k / 30 exactly: no float floor slip
        n = max(0, min(target - self.pos, int(MAX_READ_S * self.sample_rate)))
        self.pos = target
        return (self.rng.standard_normal((n, 1)) * self.level).astype(np.float32)


class OscFeatureSource(Source):
    """Features arrive as /dancer/features with the model's F floats; the newest since the last tick is used."""

    kind = "features"

    def __init__(self, n_features: int = len(FEATURE_NAMES)):
        super().__init__()
        self.n_features = int(n_features)  # open_features() sets it to the model's count
        self._newest = None
        self.stats["received"] = 0

    def open_features(self, names) -> None:
        self.n_features = len(names)

    def set(self, features) -> None:
        self._newest = np.asarray(features, np.float64).reshape(1, self.n_features)
        self.stats["received"] += 1

    set_features = set

    def read_new(self, t_s: float) -> np.ndarray:
        out, self._newest = self._newest, None
        return np.zeros((0, self.n_features)) if out is None else out

    def feature_rows(self, t_s: float) -> np.ndarray | None:
        """The newest row received since the last call, (1, F) float64, or None (none, or not finite)."""
        block = self.read_new(t_s)
        if not len(block) or not np.isfinite(block[-1]).all():
            return None
        return np.asarray(block[-1:], np.float64)


class MicSource(Source):
    """The microphone, captured by a child process (engine/capture.py) at the device's native rate.

    PortAudio lives in the child so that a dead device can always be let go of: when a JACK
    server dies under an open stream, PortAudio in that process can neither close it (hangs) nor
    terminate (pa_jack.c aborts). Here the child is killed, the frames go on on silence, and a new
    child is started with backoff until the device is back. The feature stream resamples.
    """

    def __init__(self, device=None, channels: int | None = None, hostapi: str | None = None,
                 blocksize: int = 0):
        super().__init__()
        self.channels = int(channels or 1)  # the features are mono; more channels are mixed down
        self.argv = [sys.executable, "-m", "engine.capture", "--channels", str(self.channels),
                     "--blocksize", str(int(blocksize))]
        if device not in (None, ""):
            self.argv += ["--device", str(device)]
        if hostapi:
            self.argv += ["--hostapi", hostapi]
        self.stats.update({"callbacks": 0, "lost": 0, "ring_overflows": 0})
        self._lock = threading.Lock()  # guards _child/_reader swaps between reopen thread and stop()
        self._child = None
        self._pending = None
        self._reader = None
        self._lost = False
        self._started = False
        self._stopping = False
        self._reopen_thread = None
        self._last_t = None
        self._last_data = 0.0
        self._stop_event = threading.Event()  # wakes the reopen thread's backoff sleep at stop()
        try:
            header = self._spawn(rate=0)
        except OSError as exc:
            raise UsageError(f"--device: cannot open input: {exc}") from None
        self.sample_rate = int(header["rate"])
        self.device_name = header.get("device", "")
        self.ring = RingBuffer(int(RING_S * self.sample_rate), self.channels)
        self._start_reader()

    # -- the child -----------------------------------------------------------------------------

    def _spawn(self, rate: int) -> dict:
        """Start a capture child; -> its header. UsageError with the child's reason if it failed."""
        argv = self.argv + ["--rate", str(rate)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [PACKAGE_ROOT, os.environ.get("PYTHONPATH")])))
        err = tempfile.TemporaryFile()
        child = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, env=env)
        with self._lock:
            self._pending = child  # stop() kills a child still opening
        line = _read_line(child.stdout.fileno(), CHILD_OPEN_TIMEOUT_S)
        header = None
        try:
            header = json.loads(line) if line else None
        except ValueError:
            pass
        if not isinstance(header, dict) or "rate" not in header:
            _kill(child)
            reason = header.get("error") if isinstance(header, dict) else None
            if reason is None:
                err.seek(0)
                tail = err.read().decode(errors="replace").strip().splitlines()
                reason = tail[-1] if tail else f"the capture process gave no answer in {CHILD_OPEN_TIMEOUT_S:g} s"
            err.close()
            raise UsageError(f"--device: cannot open input: {reason}")
        err.close()
        with self._lock:
            self._pending = None
            self._child = child
        return header

    def _start_reader(self) -> None:
        self._last_data = time.monotonic()  # the first block may take ~50 ms
        self._reader = threading.Thread(target=self._read_loop, args=(self._child,), daemon=True)
        self._reader.start()

    def _read_loop(self, child) -> None:
        # the only producer of self.ring while it runs (the reopen thread joins it first)
        fd = child.stdout.fileno()
        frame_bytes = 4 * self.channels
        while True:
            head = _read_exact(fd, HEADER.size)
            if head is None:
                return  # the child ended or was killed
            frames, flags = HEADER.unpack(head)
            data = _read_exact(fd, frames * frame_bytes)
            if data is None:
                return
            self.ring.push(np.frombuffer(data, np.float32).reshape(frames, self.channels))
            if flags & FLAG_OVERFLOW:
                self.stats["overflows"] += 1
            self.stats["callbacks"] += 1
            self._last_data = time.monotonic()

    def _drop_child(self) -> None:
        with self._lock:
            child, self._child = self._child, None
        if child is not None:
            _kill(child)
        if self._reader is not None:
            self._reader.join(timeout=1.0)  # EOF follows the kill at once

    def _reopen_loop(self) -> None:
        self._drop_child()
        for attempt in itertools.count():
            if self._stop_event.wait(REOPEN_BACKOFF_S[min(attempt, len(REOPEN_BACKOFF_S) - 1)]):
                return
            try:
                self._spawn(rate=self.sample_rate)  # the feature stream is built for this rate
            except UsageError as exc:
                self.stats["errors"] += 1
                self.stats["last_error"] = str(exc)
                continue
            if self._stopping:
                self._drop_child()
                return
            self._start_reader()
            self.stats["reopens"] += 1
            self._lost = False
            return

    # -- the Source interface --------------------------------------------------------------------

    def start(self) -> None:
        self._started = True
        self._last_data = time.monotonic()
        self._overflows_before = self.ring.overflows
        self.ring.pull()  # what arrived while the engine was being built is not live audio

    def read_new(self, t_s: float) -> np.ndarray:
        last, self._last_t = self._last_t, t_s
        if (not self._lost and self._started and not self._stopping
                and time.monotonic() - self._last_data > DEVICE_STALL_S):
            self._lost = True  # no audio for a while: device unplugged, server gone, child died
            self.stats["lost"] += 1
            self._reopen_thread = threading.Thread(target=self._reopen_loop, daemon=True)
            self._reopen_thread.start()
        if self._lost:
            n = 0 if last is None else int(max(0.0, t_s - last) * self.sample_rate)
            self.ring.pull()  # discard whatever arrived half-way
            return np.zeros((min(n, int(MAX_READ_S * self.sample_rate)), self.channels), np.float32)
        self.stats["ring_overflows"] = self.ring.overflows - self._overflows_before  # engine > RING_S behind
        return self.ring.pull()

    def stop(self) -> None:
        self._stopping = True
        self._stop_event.set()
        with self._lock:
            pending = self._pending
        if pending is not None:
            _kill(pending)
        if self._reopen_thread is not None:
            self._reopen_thread.join(timeout=2.0)
        with self._lock:
            child, self._child = self._child, None
        if child is not None:
            try:
                child.stdin.close()  # the child closes its stream and exits
                child.wait(CHILD_CLOSE_S)
            except (OSError, subprocess.TimeoutExpired):
                pass
            _kill(child)
        if self._reader is not None:
            self._reader.join(timeout=1.0)


def _kill(child) -> None:
    if child.poll() is None:
        child.kill()
    try:
        child.wait(1.0)
    except subprocess.TimeoutExpired:
        pass
    for f in (child.stdin, child.stdout):
        try:
            f.close()
        except OSError:
            pass


def _read_exact(fd: int, n: int):
    """n bytes from a blocking pipe; None at end of file."""
    parts, left = [], n
    while left:
        try:
            chunk = os.read(fd, left)
        except OSError:
            return None
        if not chunk:
            return None
        parts.append(chunk)
        left -= len(chunk)
    return b"".join(parts)


def _read_line(fd: int, timeout_s: float) -> bytes:
    """One line from a pipe, byte by byte (the binary stream follows it), or b"" on timeout/EOF."""
    deadline = time.monotonic() + timeout_s
    line = bytearray()
    while not line.endswith(b"\n"):
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return b""
        chunk = os.read(fd, 1)
        if not chunk:
            return b""
        line += chunk
    return bytes(line)


def make_source(spec: str, device=None, loop: bool = False, seed: int = 0) -> Source:
    """--audio value -> a Source (not started)."""
    if spec == "mic":
        return MicSource(device)
    if spec == "noise":
        return NoiseSource(seed=seed)
    if spec == "osc":
        return OscFeatureSource()
    return FileSource(spec, loop=loop)
