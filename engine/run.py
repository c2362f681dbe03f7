"""`dancer run`: the live engine: audio in, poses out over OSC at 30 Hz, control on a UDP port.

Options may also come from `--config FILE.toml` (keys = option names with underscores, e.g.
`osc_out = ["127.0.0.1:9000"]`, `sigma_temperature = 0.5`); the command line wins over the file.

`--record OUT.npy` writes the emitted poses as OUT.npy, float32 (T, 22, 3) metres, and the
features the steps used as OUT.features.npy, float32 (T, F), F the model's feature count (3, or 5 with the beat). Both are .npy files whose header is
rewritten in place (fixed size, padded) after the frames are appended and flushed, once a
second and at exit: a file cut off at any moment is still valid with the frames of its last
header update, and after SIGINT/SIGTERM it holds every emitted frame.

Output: on a TTY, one status line updated in place at 2 Hz; otherwise key=value log lines on
stderr every LOG_S seconds, plus one at start and one at exit.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from engine.errors import UsageError

LOG_S = 5.0  # seconds between log lines when stderr is not a TTY
RECORD_FLUSH_S = 1.0  # seconds between .npy header updates
NPY_HEADER_BYTES = 128  # fixed header size of the recordings, room for any frame count

DEFAULTS = {
    "model": None, "audio": "noise", "device": None, "osc_out": ["127.0.0.1:9000"], "osc_in": "127.0.0.1:9001",
    "allow": None, "mode": "generate", "prime": None, "temperature": 1.0, "sigma_temperature": 1.0, "seed": 0,
    "seconds": None, "record": None, "no_joints": False, "up": "z", "units": "m", "loop": False, "threads": 1,
    "view": None, "dancers": 1, "prewarm_ms": 0.0, "primes": None, "realtime": False, "no_bone_lock": False,
}
TYPES = {"model": str, "audio": str, "device": (str, int), "osc_out": list, "osc_in": str, "allow": str,
         "mode": str, "prime": str, "temperature": (int, float), "sigma_temperature": (int, float), "seed": int,
         "seconds": (int, float), "record": str, "no_joints": bool, "up": str, "units": str, "loop": bool,
         "threads": int, "view": str, "dancers": int, "prewarm_ms": (int, float), "primes": str, "realtime": bool, "no_bone_lock": bool}


class NpyAppender:
    """A growing float32 .npy of shape (T, *row_shape): append rows, header rewritten in place."""

    def __init__(self, path: str | os.PathLike, row_shape: tuple[int, ...]):
        self.path = str(path)
        self.row_shape = tuple(row_shape)
        self.count = 0
        self.written = 0
        try:
            self.file = open(self.path, "wb")
        except OSError as exc:
            raise UsageError(f"--record {self.path}: cannot write ({exc.strerror})") from None
        self._pending: list[bytes] = []
        self._write_header()

    def _write_header(self) -> None:
        shape = (self.written,) + self.row_shape
        text = "{'descr': '<f4', 'fortran_order': False, 'shape': %r, }" % (shape,)
        body = text.ljust(NPY_HEADER_BYTES - 10 - 1) + "\n"
        header = b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body.encode("latin1")
        assert len(header) == NPY_HEADER_BYTES
        self.file.seek(0)
        self.file.write(header)
        self.file.seek(0, os.SEEK_END)

    def append(self, row) -> None:
        self._pending.append(np.asarray(row, "<f4").reshape(self.row_shape).tobytes())
        self.count += 1

    def flush(self) -> None:
        if self._pending:
            self.file.write(b"".join(self._pending))
            self._pending.clear()
            self.file.flush()
            self.written = self.count
            self._write_header()  # only after the data it describes is on disk
            self.file.flush()

    def close(self) -> None:
        self.flush()
        self.file.close()


class Recorder:
    """Poses (T, 22, 3) to OUT.npy and features (T, F) to OUT.features.npy (F: the model's, 3 or 5)."""

    def __init__(self, path: str, n_features: int = 3):
        path = path if path.endswith(".npy") else path + ".npy"
        self.path = path
        self.features_path = path[:-4] + ".features.npy"
        self.poses = NpyAppender(path, (22, 3))
        self.feats = NpyAppender(self.features_path, (int(n_features),))
        self._last_flush = time.monotonic()

    def append(self, pose, feats) -> None:
        self.poses.append(pose)
        self.feats.append(feats)
        now = time.monotonic()
        if now - self._last_flush >= RECORD_FLUSH_S:
            self.flush()
            self._last_flush = now

    def flush(self) -> None:
        self.poses.flush()
        self.feats.flush()

    def close(self) -> None:
        self.poses.close()
        self.feats.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # Every default is None so a --config file can fill what the command line left out.
    a = parser.add_argument
    a("--model", help="ONNX model (default: the shipped models/default.onnx)")
    a("--audio", help="mic | noise | osc | an audio FILE (default noise)")
    a("--device", help="input device name or index for --audio mic")
    a("--osc-out", action="append", metavar="HOST:PORT", help="frame destination, repeatable (default 127.0.0.1:9000)")
    a("--osc-in", metavar="HOST:PORT", help="control port (default 127.0.0.1:9001)")
    a("--allow", metavar="CIDR[,CIDR]", help="control senders allowed (required for a non-loopback --osc-in)")
    a("--mode", choices=("follow", "generate"), help="follow the prime or generate (default generate)")
    a("--prime", metavar="FILE.npy", help="priming motion (T, 22, 3) or (T, 66) metres (default: the model's)")
    a("--primes", metavar="DIR", help="folder of prime .npy files, chosen live by /dancer/prime i (sorted name order)")
    a("--temperature", type=float, help="mixture-weight temperature > 0 (default 1)")
    a("--sigma-temperature", type=float, help="spread temperature >= 0 (default 1)")
    a("--seed", type=int, help="sampler seed (default 0)")
    a("--seconds", type=float, help="stop after this long (default: run until SIGINT/SIGTERM)")
    a("--record", metavar="OUT.npy", help="write emitted poses (and OUT.features.npy)")
    a("--no-joints", action="store_true", default=None, help="leave out the 22 /dancer/joint/<name> messages")
    a("--up", choices=("z", "y"), help="output up axis (default z; y converts to Y-up right-handed)")
    a("--units", choices=("m", "mm"), help="output units (default m)")
    a("--loop", action="store_true", default=None, help="loop an audio FILE")
    a("--config", metavar="FILE.toml", help="options from a TOML file")
    a("--threads", type=int, help="onnxruntime intra-op threads (default 1)")
    a("--view", nargs="?", const="127.0.0.1:8030", metavar="HOST:PORT",
      help="serve the live web viewer (default address 127.0.0.1:8030; non-loopback needs --allow)")
    a("--dancers", type=int, help="independent dancers stepped in one batched call; N > 1 sends /dancer/<i>/... "
                                  "(one bundle per dancer per frame; default 1)")
    a("--no-bone-lock", action="store_true", default=None,
      help="emit the model's raw samples; by default every pose is put back on the model's skeleton")
    a("--prewarm-ms", type=float, help="throwaway step this many ms before each deadline, so the weights are "
                                       "in cache (default 0: off; see `dancer bench`)")
    a("--realtime", action="store_true", default=None,
      help="run the frame loop on SCHED_FIFO so busy neighbours cannot preempt a frame (needs CAP_SYS_NICE)")


def load_config(path: str) -> dict:
    import tomllib
    try:
        with open(path, "rb") as fh:
            cfg = tomllib.load(fh)
    except OSError as exc:
        raise UsageError(f"--config {path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"--config {path}: not valid TOML ({exc})") from None
    for key, value in cfg.items():
        if key not in TYPES:
            raise UsageError(f"--config {path}: unknown key {key!r}")
        want = TYPES[key]
        if isinstance(value, bool) and want is not bool:
            raise UsageError(f"--config {path}: key {key!r} has the wrong type (bool)")
        if key == "osc_out" and isinstance(value, str):
            value = cfg[key] = [value]
        if not isinstance(value, want):
            raise UsageError(f"--config {path}: key {key!r} has the wrong type ({type(value).__name__})")
        if key == "osc_out" and not all(isinstance(v, str) for v in value):
            raise UsageError(f"--config {path}: key 'osc_out' must be a list of HOST:PORT strings")
    return cfg


def resolve(args: argparse.Namespace) -> dict:
    """Command line over config file over defaults -> one dict of option values."""
    cfg = load_config(args.config) if getattr(args, "config", None) else {}
    out = {}
    for key, default in DEFAULTS.items():
        value = getattr(args, key, None)
        out[key] = value if value is not None else cfg.get(key, default)
    if out["mode"] not in ("follow", "generate"):
        raise UsageError(f"mode {out['mode']!r}: choose follow or generate")
    if not out["temperature"] > 0:
        raise UsageError(f"--temperature {out['temperature']}: must be > 0")
    if not out["sigma_temperature"] >= 0:
        raise UsageError(f"--sigma-temperature {out['sigma_temperature']}: must be >= 0")
    if out["seconds"] is not None and not out["seconds"] > 0:
        raise UsageError(f"--seconds {out['seconds']}: must be > 0")
    if out["threads"] < 1:
        raise UsageError(f"--threads {out['threads']}: must be >= 1")
    if out["dancers"] < 1:
        raise UsageError(f"--dancers {out['dancers']}: must be >= 1")
    if not 0 <= out["prewarm_ms"] < 1000 / 30:
        raise UsageError(f"--prewarm-ms {out['prewarm_ms']}: must be in [0, 33.3)")
    if out["up"] not in ("z", "y") or out["units"] not in ("m", "mm"):
        raise UsageError(f"up {out['up']!r} / units {out['units']!r}: choose z|y and m|mm")
    return out


def default_model_path() -> str:
    """The shipped model: engine/shipped/default.onnx in an installed wheel (setup.py copies
    models/default.onnx there at build time), else models/default.onnx in a checkout or editable install."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "shipped" / "default.onnx", here.parent / "models" / "default.onnx"):
        if candidate.is_file():
            return str(candidate)
    raise UsageError("no --model given and models/default.onnx is missing; make one with "
                     "`dancer synth-data`, `dancer train`, `dancer export --out models/default.onnx`")


def load_prime(path: str) -> tuple[np.ndarray, None]:
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--prime {path}: cannot read as .npy ({exc})") from None
    if array.ndim == 3 and array.shape[1:] == (22, 3):
        array = array.reshape(len(array), 66)
    if array.ndim != 2 or array.shape[1] != 66 or len(array) < 1:
        raise UsageError(f"--prime {path}: need (T, 22, 3) or (T, 66) metres, got {array.shape}")
    if not np.isfinite(array).all():
        raise UsageError(f"--prime {path}: contains NaN or Inf")
    return array.astype(np.float64), None


def build_engine(opts: dict, *, source=None, sender=True, control=True, recorder=None, prefix="/dancer"):
    """The pieces of a live engine from resolved options. Returns the Engine (source started)."""
    from engine import features, sampler as sampler_mod
    from engine.control import ControlPort, parse_allow
    from engine.loop import Engine
    from engine.model import DancerModel
    from engine.osc_out import FrameEncoder, OscSender, parse_hostport
    from engine.sources import make_source

    outs = [parse_hostport(x) for x in opts["osc_out"]] if sender else []
    allow = parse_allow(opts["allow"])
    prime = load_prime(opts["prime"]) if opts["prime"] else None
    from engine.primes import PrimeBank, load_primes
    primes = load_primes(opts["primes"]) if opts.get("primes") else None
    model = DancerModel(opts["model"] or default_model_path(), threads=opts["threads"])
    if source is None:
        source = make_source(opts["audio"], device=opts["device"], loop=opts["loop"], seed=opts["seed"])
    port = ControlPort(opts["osc_in"], allow=allow, prefix=prefix) if control else None
    features.warm_up()
    sampler_mod.warm_up()
    n = opts["dancers"]
    prefixes = [prefix] if n == 1 else [f"{prefix}/{i}" for i in range(n)]  # /dancer/<i>/... for several
    encoders = [FrameEncoder(prefix=p, joints=not opts["no_joints"], up=opts["up"], units=opts["units"])
                for p in prefixes]
    engine = Engine(model, sampler_mod.MixtureSampler(seed=opts["seed"], batch=n), source=source,
                    sender=OscSender(outs) if sender else None, encoder=encoders,
                    control=port, mode=opts["mode"], temperature=opts["temperature"],
                    sigma_temperature=opts["sigma_temperature"], prime=prime, recorder=recorder,
                    dancers=n, prewarm_ms=opts["prewarm_ms"], bone_lock=not opts["no_bone_lock"])
    if primes:
        engine.primes = PrimeBank(engine, primes)
    return engine


def status_fields(engine) -> str:
    n = min(engine.frame, 30)
    step = engine.step_ms[[(engine.frame - 1 - i) % len(engine.step_ms) for i in range(n)]] if n else np.zeros(1)
    f = engine.features
    stats = dict(engine.stats)
    src = getattr(engine.source, "stats", {})
    return (f"frame={engine.frame} fps={engine.fps():.1f} step_ms={step.mean():.2f} step_ms_max={step.max():.2f} "
            f"pulse={f[0]:.3f} flux_low={f[1]:.3g} flux_high={f[2]:.3g} overruns={engine.clock.overruns} "
            f"mode={engine.mode} paused={int(engine.paused)} resets={stats['resets']} "
            f"audio_overflows={src.get('overflows', 0)} audio_lost={src.get('lost', 0)} "
            f"audio_reopens={src.get('reopens', 0)} send_refused={engine.sender.stats['refused'] if engine.sender else 0}")


class Reporter:
    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.tty = stream.isatty()
        self.last_log = 0.0
        self.audio = (0, 0)  # the source's (lost, reopens) counts last seen

    def __call__(self, engine) -> None:
        src = getattr(engine.source, "stats", {})
        audio = (src.get("lost", 0), src.get("reopens", 0))
        if audio != self.audio:
            # the operator should see the microphone go and come back, not only in the counters
            self.log("audio_lost" if audio[0] > self.audio[0] else "audio_back", engine)
            self.audio = audio
        if self.tty:
            self.stream.write("\r" + status_fields(engine) + "\x1b[K")
            self.stream.flush()
            return
        now = time.monotonic()
        if now - self.last_log >= LOG_S:
            self.log("status", engine)
            self.last_log = now

    def log(self, event: str, engine) -> None:
        if self.tty:
            self.stream.write("\n")
        self.stream.write(f"event={event} {status_fields(engine)}\n")
        self.stream.flush()


def main(args: argparse.Namespace) -> int:
    opts = resolve(args)
    recorder = None
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    engine = None
    viewer = None
    try:
        engine = build_engine(opts)
        if opts["view"]:
            from engine.control import parse_allow
            from engine.viewer import Viewer
            viewer = Viewer(opts["view"], allow=parse_allow(opts["allow"])).start().attach(engine)
            print(f"event=view url={viewer.url}", file=sys.stderr, flush=True)
        if opts["record"]:
            recorder = engine.recorder = Recorder(opts["record"], engine.model.n_features)
        if opts["realtime"]:
            from engine.loop import set_realtime
            why = set_realtime()
            if why is not None:
                print(f"event=warning realtime=unavailable reason={why!r}", file=sys.stderr, flush=True)
        engine.source.start()
        reporter = Reporter()
        print(f"event=start model={engine.model.path} audio={opts['audio']} osc_out={','.join(opts['osc_out'])} "
              f"osc_in={engine.control.address[0]}:{engine.control.address[1]} mode={engine.mode}",
              file=sys.stderr, flush=True)
        engine.run(seconds=opts["seconds"], should_stop=lambda: stop["flag"], report=reporter)
        reporter.log("stop", engine)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if engine is not None:
            engine.source.stop()
            if engine.control is not None:
                engine.control.close()
        if viewer is not None:
            viewer.close()
        if recorder is not None:
            recorder.close()
    return 0
