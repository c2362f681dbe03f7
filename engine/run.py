"""`dancer run`: the live engine: audio in, poses out over OSC at 30 Hz, control on a UDP port.

Options may also come from `--config FILE.toml` (keys = option names with underscores, e.g.
`osc_out = ["127.0.0.1:9000"]`, `sigma_temperature = 0.5`); the command line wins over the file.

`--record OUT.npy` writes the emitted poses as OUT.npy, float32 (T, 22, 3) metres, and the
features the steps used as OUT.features.npy, float32 (T, F), F the model's feature count (3, or 5
with the beat), through engine.recorder.Recorder: valid .npy files at any moment, and after
SIGINT/SIGTERM they hold every emitted frame. `--record OUT.bvh` writes a BVH on the model's
skeleton instead (Y up, centimetres), the features as OUT.features.npy and the audio the
features heard as OUT.wav, from frame 0 (engine/bvh_recorder.py), just as safe to cut off.

Output: on a TTY, one status line updated in place at 2 Hz; otherwise key=value log lines on
stderr every LOG_S seconds, plus one at start and one at exit.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import numpy as np

from engine.contract import DEFAULT_OSC_IN, DEFAULT_OSC_OUT, DEFAULT_VIEW, FPS, MODES, OSC_PREFIX
from engine.errors import UsageError

LOG_S = 5.0  # seconds between log lines when stderr is not a TTY

DEFAULTS = {
    "model": None, "audio": "noise", "device": None, "osc_out": [DEFAULT_OSC_OUT], "osc_in": DEFAULT_OSC_IN,
    "allow": None, "mode": "generate", "prime": None, "temperature": 1.0, "sigma_temperature": 1.0, "seed": 0,
    "seconds": None, "record": None, "no_joints": False, "up": "z", "units": "m", "loop": False, "threads": 1,
    "view": None, "dancers": 1, "prewarm_ms": 0.0, "primes": None, "realtime": False, "no_bone_lock": False,
    "no_steer": False,
}
TYPES = {"model": str, "audio": str, "device": (str, int), "osc_out": list, "osc_in": str, "allow": str,
         "mode": str, "prime": str, "temperature": (int, float), "sigma_temperature": (int, float), "seed": int,
         "seconds": (int, float), "record": str, "no_joints": bool, "up": str, "units": str, "loop": bool,
         "threads": int, "view": str, "dancers": int, "prewarm_ms": (int, float), "primes": str, "realtime": bool, "no_bone_lock": bool,
         "no_steer": bool}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # Every default is None so a --config file can fill what the command line left out.
    a = parser.add_argument
    a("--model", help="ONNX model (default: the shipped models/default.onnx)")
    a("--audio", help="mic | noise | osc | an audio FILE (default noise)")
    a("--device", help="input device name or index for --audio mic")
    a("--osc-out", action="append", metavar="HOST:PORT", help=f"frame destination, repeatable (default {DEFAULT_OSC_OUT})")
    a("--osc-in", metavar="HOST:PORT", help=f"control port (default {DEFAULT_OSC_IN})")
    a("--allow", metavar="CIDR[,CIDR]", help="control senders allowed (required for a non-loopback --osc-in)")
    a("--mode", choices=MODES, help="follow the prime or generate (default generate)")
    a("--prime", metavar="FILE.npy", help="priming motion (T, 22, 3) or (T, 66) metres (default: the model's)")
    a("--primes", metavar="DIR", help="folder of prime .npy files, chosen live by /dancer/prime i (sorted name order)")
    a("--temperature", type=float, help="mixture-weight temperature > 0 (default 1)")
    a("--sigma-temperature", type=float, help="spread temperature >= 0 (default 1)")
    a("--seed", type=int, help="sampler seed (default 0)")
    a("--seconds", type=float, help="stop after this long (default: run until SIGINT/SIGTERM)")
    a("--record", metavar="OUT.npy|OUT.bvh", help="write emitted poses (and OUT.features.npy); "
                                                "OUT.bvh: a BVH (Y up, cm) and the heard audio as OUT.wav")
    a("--no-joints", action="store_true", default=None, help="leave out the 22 /dancer/joint/<name> messages")
    a("--up", choices=("z", "y"), help="output up axis (default z; y converts to Y-up right-handed)")
    a("--units", choices=("m", "mm"), help="output units (default m)")
    a("--loop", action="store_true", default=None, help="loop an audio FILE")
    a("--config", metavar="FILE.toml", help="options from a TOML file")
    a("--threads", type=int, help="onnxruntime intra-op threads (default 1)")
    a("--view", nargs="?", const=DEFAULT_VIEW, metavar="HOST:PORT",
      help=f"serve the live web viewer (default address {DEFAULT_VIEW}; non-loopback needs --allow)")
    a("--dancers", type=int, help="independent dancers stepped in one batched call; N > 1 sends /dancer/<i>/... "
                                  "(one bundle per dancer per frame; default 1)")
    a("--no-bone-lock", action="store_true", default=None,
      help="emit the model's raw samples; by default every pose is put back on the model's skeleton")
    a("--no-steer", action="store_true", default=None,
      help="leave out the body keeper; by default a pose whose body shape leaves the training range is "
           "pulled back towards the training set's mean shape (engine.steer)")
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
    if out["mode"] not in MODES:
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
    from engine.loop import check_prewarm_ms
    check_prewarm_ms(out["prewarm_ms"])
    if out["up"] not in ("z", "y") or out["units"] not in ("m", "mm"):
        raise UsageError(f"up {out['up']!r} / units {out['units']!r}: choose z|y and m|mm")
    return out


def engine_from_options(opts: dict, *, source=None, sender: bool = True, control: bool = True,
                        recorder=None, prefix: str = OSC_PREFIX):
    """The live engine of resolved options (resolve()), through engine.build.build_engine.
    source: a Source instead of the one --audio names; sender/control False: no OSC out / no
    control port. -> the Engine (its source not started)."""
    from engine.build import build_engine
    from engine.control import ControlPort, parse_allow
    from engine.model_files import load_model
    from engine.osc_out import parse_hostport
    from engine.primes import load_prime, load_primes
    from engine.sources import make_source

    # every argument is checked before anything slow (model, microphone) is opened
    outs = [parse_hostport(x) for x in opts["osc_out"]] if sender else None
    allow = parse_allow(opts["allow"])
    prime = load_prime(opts["prime"]) if opts["prime"] else None
    primes = load_primes(opts["primes"]) if opts.get("primes") else None
    model = load_model(opts["model"], threads=opts["threads"])
    if source is None:
        source = make_source(opts["audio"], device=opts["device"], loop=opts["loop"], seed=opts["seed"])
    port = ControlPort(opts["osc_in"], allow=allow, prefix=prefix) if control else None
    return build_engine(model, source=source, seed=opts["seed"], mode=opts["mode"], temperature=opts["temperature"],
                        sigma_temperature=opts["sigma_temperature"], prime=prime, primes=primes,
                        dancers=opts["dancers"], osc_out=outs, prefix=prefix, joints=not opts["no_joints"],
                        up=opts["up"], units=opts["units"], control=port, recorder=recorder,
                        prewarm_ms=opts["prewarm_ms"], bone_lock=not opts["no_bone_lock"],
                        steer=not opts["no_steer"])


def status_fields(engine) -> str:
    n = min(engine.frame, FPS)  # the last second
    step = engine.step_ms[[(engine.frame - 1 - i) % len(engine.step_ms) for i in range(n)]] if n else np.zeros(1)
    f = engine.features
    stats = dict(engine.stats)
    src = getattr(engine.source, "stats", {})
    return (f"frame={engine.frame} fps={engine.fps():.1f} step_ms={step.mean():.2f} step_ms_max={step.max():.2f} "
            f"pulse={f[0]:.3f} flux_low={f[1]:.3g} flux_high={f[2]:.3g} overruns={engine.clock.overruns} "
            f"mode={engine.mode} paused={int(engine.paused)} resets={stats['resets']} steered={stats['steered']} "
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


def open_recording(path: str, engine):
    """`--record PATH` for a built engine: PATH.bvh -> engine.bvh_recorder.BvhRecorder (a BVH on the
    model's skeleton, the heard audio beside it as PATH.wav), anything else -> engine.recorder.Recorder."""
    if path.lower().endswith(".bvh"):
        from engine.bvh_recorder import BvhRecorder
        return BvhRecorder(path, engine)
    from engine.recorder import Recorder
    return Recorder(path, engine.model.n_features)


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
        engine = engine_from_options(opts)
        if opts["view"]:
            from engine.control import parse_allow
            from engine.viewer import Viewer
            viewer = Viewer(opts["view"], allow=parse_allow(opts["allow"])).start().attach(engine)
            print(f"event=view url={viewer.url}", file=sys.stderr, flush=True)
        if opts["record"]:
            recorder = open_recording(opts["record"], engine)
            engine.set_recorder(recorder)
        if opts["realtime"]:
            from engine.loop import set_realtime
            why = set_realtime()
            if why is not None:
                print(f"event=warning realtime=unavailable reason={why!r}", file=sys.stderr, flush=True)
        engine.source.start()
        reporter = Reporter()
        print(f"event=start model={engine.model.path} audio={opts['audio']} osc_out={','.join(opts['osc_out'])} "
              f"osc_in={engine.control.address[0]}:{engine.control.address[1]} mode={engine.mode} "
              f"features={','.join(engine.model.features)}",  # what /dancer/features carries, in order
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
