"""Where the engine's input comes from: `mic`, an audio FILE, `noise`, or features over `osc`.

One small interface:

    src.start()
    src.read_new(t_s) -> ndarray   audio sources: (n, C) float32 samples new since the last call
                                   (t_s = engine clock time; file and noise sources use it to play
                                   in real time); the `osc` source: (n, 3) feature rows, n 0 or 1
    src.stop()
    src.kind                       "audio" or "features"
    src.sample_rate, src.channels
    src.stats                      dict: overflows, errors, reopens, ...

The microphone callback runs on PortAudio's thread and only copies into a single-producer /
single-consumer ring (numpy array + write/read counters; each counter has one writer, so no
lock is needed). A lost device is replaced by silence and reopened with backoff.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from engine.errors import UsageError

RING_S = 4.0  # seconds of audio the mic ring holds
NOISE_LEVEL = 0.1  # RMS of the `noise` source, full scale 1
REOPEN_BACKOFF_S = (0.25, 0.5, 1.0, 2.0, 4.0)
# No callback for this long means the device is gone: when a JACK server dies, PortAudio neither
# calls finished_callback nor clears `active`; the callbacks just stop.
DEVICE_STALL_S = 0.5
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


class Source:
    kind = "audio"
    sample_rate = 44_100
    channels = 1

    def __init__(self):
        self.stats = {"overflows": 0, "errors": 0, "reopens": 0}

    def start(self) -> None:
        pass

    def read_new(self, t_s: float) -> np.ndarray:
        raise NotImplementedError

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

    def __init__(self, level: float = NOISE_LEVEL, seed: int = 0, sample_rate: int = 44_100):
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
    """Features arrive as /dancer/features fff; the newest since the last tick is used."""

    kind = "features"

    def __init__(self):
        super().__init__()
        self._newest = None
        self.stats["received"] = 0

    def set(self, features) -> None:
        self._newest = np.asarray(features, np.float64).reshape(1, 3)
        self.stats["received"] += 1

    def read_new(self, t_s: float) -> np.ndarray:
        out, self._newest = self._newest, None
        return np.zeros((0, 3)) if out is None else out


def find_device(device, hostapi: str | None = None):
    """--device name (substring, case-insensitive) or index -> sounddevice input device index."""
    import sounddevice as sd
    devices = sd.query_devices()
    apis = sd.query_hostapis()
    if device is None or device == "":
        idx = sd.default.device[0]
        if idx is None or idx < 0:
            raise UsageError("no default input device; name one with --device")
        return idx
    if isinstance(device, int) or str(device).isdigit():
        idx = int(device)
        if not 0 <= idx < len(devices) or devices[idx]["max_input_channels"] < 1:
            raise UsageError(f"--device {device}: no input device with that index")
        return idx
    name = str(device).lower()
    matches = [i for i, d in enumerate(devices) if d["max_input_channels"] > 0 and name in d["name"].lower()
               and (hostapi is None or hostapi.lower() in apis[d["hostapi"]]["name"].lower())]
    exact = [i for i in matches if devices[i]["name"].lower() == name]
    if exact:
        return exact[0]
    if not matches:
        raise UsageError(f"--device {device!r}: no input device by that name")
    return matches[0]


class MicSource(Source):
    """A sounddevice InputStream at the device's native rate; the feature stream resamples."""

    def __init__(self, device=None, channels: int | None = None, hostapi: str | None = None,
                 blocksize: int = 0):
        super().__init__()
        import sounddevice as sd
        self.sd = sd
        self.device = find_device(device, hostapi)
        self._jack = self._on_jack()
        info = sd.query_devices(self.device)
        self.sample_rate = int(info["default_samplerate"])
        self.channels = int(channels or 1)  # the features are mono; more channels are mixed down
        self.blocksize = blocksize
        self.ring = RingBuffer(int(RING_S * self.sample_rate), self.channels)
        self.stream = None
        self._lost = False
        self._stopping = False
        self._reopen_thread = None
        self._last_t = None
        self._last_callback = 0.0
        self._stop_event = threading.Event()  # wakes the reopen thread's backoff sleep at stop()
        self.stats.update({"callbacks": 0, "lost": 0, "ring_overflows": 0})

    def _callback(self, indata, frames, time_info, status) -> None:
        # PortAudio's thread: copy and count, nothing else.
        if status.input_overflow:
            self.stats["overflows"] += 1
        self.ring.push(indata)
        self.stats["callbacks"] += 1
        self._last_callback = time.monotonic()

    def _finished(self) -> None:
        if not self._stopping:
            self._lost = True
            self.stats["lost"] += 1

    def _open(self) -> None:
        self.stream = self.sd.InputStream(device=self.device, channels=self.channels, samplerate=self.sample_rate,
                                          dtype="float32", blocksize=self.blocksize, callback=self._callback,
                                          finished_callback=self._finished)
        self._last_callback = time.monotonic()  # the first callback may take ~50 ms
        self.stream.start()

    def start(self) -> None:
        try:
            self._open()
        except Exception as exc:  # PortAudioError and friends
            raise UsageError(f"--device: cannot open input {self.device}: {exc}") from None

    def _on_jack(self) -> bool:
        try:
            return "jack" in self.sd.query_hostapis(self.sd.query_devices(self.device)["hostapi"])["name"].lower()
        except Exception:
            return False

    def _reopen_loop(self) -> None:
        if self._jack:
            # After its server dies, PortAudio's JACK client can neither be closed (Pa_CloseStream
            # hangs) nor terminated (pa_jack.c asserts, aborting the process): both seen in
            # tests/test_reliability_faults.py. So the dead stream is left alone, the frames go on
            # on silence, and sounddevice's exit handler (Pa_Terminate) is unregistered so the
            # process still exits; recovery is a restart by the supervisor (docs/security.md).
            import atexit
            atexit.unregister(self.sd._exit_handler)
            self.stats["unrecoverable"] = 1
            return
        for attempt in range(10_000):
            if self._stop_event.wait(REOPEN_BACKOFF_S[min(attempt, len(REOPEN_BACKOFF_S) - 1)]):
                return
            try:
                if self.stream is not None:
                    self.stream.close(ignore_errors=True)
                self._open()
                self.stats["reopens"] += 1
                self._lost = False
                return
            except Exception:
                self.stats["errors"] += 1

    def read_new(self, t_s: float) -> np.ndarray:
        last, self._last_t = self._last_t, t_s
        if (not self._lost and self.stream is not None and not self._stopping
                and time.monotonic() - self._last_callback > DEVICE_STALL_S):
            self._lost = True  # callbacks stopped (device unplugged, server gone)
            self.stats["lost"] += 1
        if self._lost:
            if self._reopen_thread is None or not (self._reopen_thread.is_alive() or self._jack):
                self._reopen_thread = threading.Thread(target=self._reopen_loop, daemon=True)
                self._reopen_thread.start()
            n = 0 if last is None else int(max(0.0, t_s - last) * self.sample_rate)
            self.ring.pull()  # discard whatever arrived half-way
            return np.zeros((min(n, int(MAX_READ_S * self.sample_rate)), self.channels), np.float32)
        self.stats["ring_overflows"] = self.ring.overflows  # the engine fell > RING_S behind
        return self.ring.pull()

    def stop(self) -> None:
        self._stopping = True
        self._stop_event.set()
        if self._reopen_thread is not None:
            self._reopen_thread.join(timeout=1.0)  # at most one open in progress
        if self.stream is not None:
            if self._lost and self._jack:
                return  # a dead JACK client: closing it hangs (see _reopen_loop)
            try:
                self.stream.stop()
                self.stream.close()
            except Exception:
                pass


def make_source(spec: str, device=None, loop: bool = False, seed: int = 0) -> Source:
    """--audio value -> a Source (not started)."""
    if spec == "mic":
        return MicSource(device)
    if spec == "noise":
        return NoiseSource(seed=seed)
    if spec == "osc":
        return OscFeatureSource()
    return FileSource(spec, loop=loop)
