"""`dancer demo`: the shipped model dancing live to the package's own music, then pictures.

Music: engine.music's `slow_75` for the first half, then `house_120` (a beat change the dance
should follow). Played in real time through the same engine as `dancer run`, OSC frames to
127.0.0.1:9000 for whatever listens (control on 127.0.0.1:9001 when that port is free). Then
OUT/trajectories.png (the paper's Figure 3: hand and toe trajectories), OUT/dance.gif,
OUT/motion.npy (T, 22, 3) float32 metres, OUT/features.npy (T, F: the model's features) and OUT/music.wav.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

import numpy as np

from engine.contract import DEFAULT_OSC_IN, DEFAULT_OSC_OUT, DEFAULT_VIEW, FPS, JOINT_SHAPE, SAMPLE_RATE
from engine.errors import UsageError

MUSIC = ("slow_75", "house_120")  # first half, second half
JOIN_FADE_S = 0.05  # seconds of fade either side of the change, so it is a beat change, not a click
GIF_FPS = 15  # the animation keeps every other frame: half the file, still smooth


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=20.0, help="how long to dance (default 20)")
    parser.add_argument("--out", default="demo-out", help="folder for the pictures (default demo-out)")
    parser.add_argument("--model", help="ONNX model (default: the shipped models/default.onnx)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--osc-out", default=DEFAULT_OSC_OUT, metavar="HOST:PORT")
    parser.add_argument("--view", default=DEFAULT_VIEW, metavar="HOST:PORT", help=f"live web viewer (default {DEFAULT_VIEW})")
    parser.add_argument("--no-view", action="store_true", help="do not serve the live web viewer")


def make_music(seconds: float, seed: int = 0) -> np.ndarray:
    """(N,) float64 at SAMPLE_RATE (44.1 kHz): MUSIC[0] then MUSIC[1], each half the length."""
    from engine.music import make_stimulus
    half = seconds / 2.0
    a = make_stimulus(MUSIC[0], half, seed)
    b = make_stimulus(MUSIC[1], seconds - half, seed)
    n = int(JOIN_FADE_S * SAMPLE_RATE)
    if len(a) > n and len(b) > n:
        a[-n:] *= np.linspace(1.0, 0.0, n)
        b[:n] *= np.linspace(0.0, 1.0, n)
    return np.concatenate([a, b])


def main(args: argparse.Namespace) -> int:
    from engine.audio_io import write_wav
    from engine.build import build_engine
    from engine.control import ControlPort
    from engine.model_files import load_model
    from engine.osc_out import parse_hostport
    from engine.recorder import MemoryRecorder
    from engine.run import Reporter
    from engine.sources import ArraySource

    if not args.seconds > 0:
        raise UsageError(f"--seconds {args.seconds}: must be > 0")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create ({exc.strerror})") from None
    dest = parse_hostport(args.osc_out)
    model = load_model(args.model)
    music = make_music(args.seconds, args.seed)
    try:
        control = ControlPort(DEFAULT_OSC_IN)
    except UsageError:
        control = None  # someone else has the control port: the demo still dances
    recorder = MemoryRecorder()
    engine = build_engine(model, source=ArraySource(music, SAMPLE_RATE), seed=args.seed, osc_out=[dest],
                          control=control, recorder=recorder)
    viewer = None
    if not args.no_view:
        from engine.viewer import Viewer
        viewer = Viewer(args.view)  # a bad address is a usage error; a busy port is not
        try:
            viewer.start().attach(engine)
            print(f"watch live: {viewer.url}", file=sys.stderr)
        except UsageError as exc:
            print(f"no live viewer ({exc}); the demo still dances", file=sys.stderr)
            viewer = None
    stop = {"flag": False}
    old = {s: signal.signal(s, lambda *_: stop.__setitem__("flag", True)) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"dancing for {args.seconds:g} s to {MUSIC[0]} then {MUSIC[1]}; OSC to {args.osc_out}", file=sys.stderr)
    reporter = Reporter()
    try:
        engine.run(seconds=args.seconds, should_stop=lambda: stop["flag"], report=reporter)
        reporter.log("stop", engine)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if control is not None:
            control.close()
        if viewer is not None:
            viewer.close()
    motion = np.stack(recorder.poses).reshape(-1, *JOINT_SHAPE)
    np.save(out / "motion.npy", motion)
    np.save(out / "features.npy", np.stack(recorder.features))
    write_wav(out / "music.wav", music, SAMPLE_RATE)

    from engine.render import plot_trajectories, render_animation
    plot_trajectories({f"demo: {MUSIC[0]} then {MUSIC[1]}": motion}, str(out / "trajectories.png"))
    render_animation(motion[::FPS // GIF_FPS], str(out / "dance.gif"), fps=GIF_FPS)
    print(f"wrote {out}/trajectories.png, {out}/dance.gif and {out}/motion.npy; "
          f"to watch live, listen on UDP {args.osc_out} (e.g. `oscdump {dest[1]}`, TouchDesigner OSC In CHOP "
          f"port {dest[1]}, Max [udpreceive {dest[1]}]){_examples_hint()}")
    return 0


def _examples_hint() -> str:
    """'; see <checkout>/examples/README.md' in a checkout; nothing in an install, which has no examples/."""
    readme = Path(__file__).resolve().parent.parent / "examples" / "README.md"
    return f"; Pd patches and peers: {readme}" if readme.is_file() else ""
