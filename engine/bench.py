"""`dancer bench`: the engine's real loop at the 30 Hz cadence on a generated song, measured.

Passes, all in one run on the same model, song and dancers (each `--seconds` long):

    b2b       the same tick back to back, no waiting (warm caches: the baseline for cold cache)
    paced     `Engine.run` at 30 Hz, as `dancer run` does (with `--prewarm-ms` if given)
    noprewarm the paced loop without the pre-deadline warm-up step (only with `--prewarm-ms`)
    torch     the same paced loop with the step done by PyTorch eager `nn.LSTM`s (export.model.MDRNN)
              of the same shape, when torch is installed (with `--preset`: the same weights; with
              `--model`: random weights of the model's sizes, which costs the same). That pass and
              `--preset` models come from export/bench_torch.py, which `dancer bench` runs: it
              hands them to `main` here as the `baseline` and `presets` hooks.

Per pass: per-frame compute p50/p99/max/mean (ms) split into features (audio hop), step (encode +
ONNX step), sample (mixture draw + checks + decode) and osc (bundles built and sent); emission
lateness after the 30 Hz grid (wake = frame start, emit = after the send); overruns. OSC goes to a
loopback socket the bench binds and never reads (sends cost what they cost; the kernel drops).

`--json` prints one JSON object as the last line of stdout: every time in ms under a key ending
in `_ms` (`frame_p99_ms`, `torch_frame_p99_ms`, `b2b_frame_p99_ms`, ...), ratios without (e.g.
`torch_over_onnx_frame_p99`), and the load average before and after (the machine is shared).

Never imports torch (engine/ runs without it): without the hooks there is no baseline.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile

import numpy as np

from engine.contract import FPS, OSC_PREFIX, SAMPLE_RATE
from engine.errors import UsageError

DEFAULT_SECONDS = 10.0
SONG = "house_120"  # engine.music stimulus played (looped) by every pass
MS_PER_S = 1000.0
PERCENTILES = (("p50", 50.0), ("p99", 99.0))
SINK_RCVBUF_BYTES = 1 << 22


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--model", help="ONNX model (default: models/default.onnx, else --preset small)")
    which.add_argument("--preset", choices=("small", "paper"), help="a random-weight model of this preset (needs torch)")
    a("--int8", action="store_true", help="with --preset: export it int8 (dynamic quantisation)")
    a("--seconds", type=float, default=DEFAULT_SECONDS, help=f"seconds per pass (default {DEFAULT_SECONDS:g})")
    a("--dancers", type=int, default=1, help="dancers stepped in one batched call (default 1)")
    a("--threads", type=int, default=1, help="onnxruntime intra-op threads (default 1)")
    a("--prewarm-ms", type=float, default=0.0, help="throwaway step this many ms before each deadline (default 0)")
    a("--pin-cpu", type=int, default=None, metavar="CPU", help="pin the process to this CPU (sched_setaffinity)")
    a("--realtime", action="store_true", help="run on SCHED_FIFO (engine.loop.set_realtime; needs CAP_SYS_NICE)")
    a("--no-torch", action="store_true", help="skip the PyTorch baseline")
    a("--json", action="store_true", help="print one JSON object as the last line")


# ----- measurement ------------------------------------------------------------------------------


def summarise(values_ms: np.ndarray, name: str) -> dict:
    """{name_p50_ms, name_p99_ms, name_max_ms, name_mean_ms} of a 1-D array of ms."""
    out = {f"{name}_{tag}_ms": float(np.percentile(values_ms, q)) for tag, q in PERCENTILES}
    out[f"{name}_max_ms"] = float(values_ms.max())
    out[f"{name}_mean_ms"] = float(values_ms.mean())
    return out


def pass_figures(engine, n: int, paced: bool) -> dict:
    """Figures of the first n frames an engine emitted (n <= TIMING_FRAMES)."""
    from engine.loop import PARTS
    out = summarise(engine.step_ms[:n], "frame")
    for row, part in enumerate(PARTS):
        out.update(summarise(engine.part_ms[row, :n], part))
    if paced:
        period_s = 1.0 / FPS
        emit = engine.emit_times[:n] - engine.clock.t0
        start = emit - engine.step_ms[:n] / MS_PER_S
        # lateness after the latest grid point t0 + k / 30 (frames after an overrun sit on a later k)
        out.update(summarise(np.mod(start, period_s) * 1e3, "wake_dev"))
        out.update(summarise(np.mod(emit, period_s) * 1e3, "emit_dev"))
        out["overruns"] = int(engine.clock.overruns)
    return out


def make_engine(model, song: np.ndarray, sink_address, dancers: int, prewarm_ms: float, seed: int = 0):
    """One pass's engine (engine.build.build_engine): the song looped, OSC to the sink."""
    from engine.build import build_engine
    from engine.sources import ArraySource
    return build_engine(model, source=ArraySource(song, SAMPLE_RATE, loop=True), seed=seed, dancers=dancers,
                        osc_out=[sink_address], prefix=OSC_PREFIX, prewarm_ms=prewarm_ms, warm_up=False)


def run_passes(model, song, dancers: int, seconds: float, prewarm_ms: float, torch_model=None, log=None) -> dict:
    """All passes on one model; -> the flat dict of figures (see the module docstring)."""
    from engine.loop import TIMING_FRAMES
    n = max(2, min(int(round(seconds * FPS)), TIMING_FRAMES))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SINK_RCVBUF_BYTES)
    sink.bind(("127.0.0.1", 0))
    say = log or (lambda text: None)
    out = {"frames": n}
    try:
        say(f"back to back: {n} frames")
        eng = make_engine(model, song, sink.getsockname(), dancers, 0.0)
        for k in range(n):
            eng.tick(k / FPS)
        out.update({f"b2b_{k}": v for k, v in pass_figures(eng, n, paced=False).items()})

        say(f"paced at {FPS} Hz: {n / FPS:.1f} s" + (f" (prewarm {prewarm_ms:g} ms)" if prewarm_ms > 0 else ""))
        eng = make_engine(model, song, sink.getsockname(), dancers, prewarm_ms)
        eng.run(seconds=n / FPS)
        out.update(pass_figures(eng, min(eng.frame, n), paced=True))

        if prewarm_ms > 0:
            say(f"paced at {FPS} Hz without prewarm: {n / FPS:.1f} s")
            eng = make_engine(model, song, sink.getsockname(), dancers, 0.0)
            eng.run(seconds=n / FPS)
            out.update({f"noprewarm_{k}": v for k, v in pass_figures(eng, min(eng.frame, n), paced=True).items()})
            out["noprewarm_over_prewarm_step_p99"] = out["noprewarm_step_p99_ms"] / out["step_p99_ms"]

        if torch_model is not None:
            say(f"torch eager nn.LSTM, paced at {FPS} Hz: {n / FPS:.1f} s")
            eng = make_engine(torch_model, song, sink.getsockname(), dancers, 0.0)
            eng.run(seconds=n / FPS)
            out.update({f"torch_{k}": v for k, v in pass_figures(eng, min(eng.frame, n), paced=True).items()})
            for key in ("frame_p50", "frame_p99", "step_p50", "step_p99"):
                out[f"torch_over_onnx_{key}"] = out[f"torch_{key}_ms"] / out[f"{key}_ms"]
    finally:
        sink.close()
    out["paced_over_b2b_frame_p50"] = out["frame_p50_ms"] / out["b2b_frame_p50_ms"]
    out["paced_over_b2b_step_p99"] = out["step_p99_ms"] / out["b2b_step_p99_ms"]
    return out


# ----- command ----------------------------------------------------------------------------------


def resolve_model(args, workdir: str, presets=None):
    """-> (path, checkpoint dict or None, description). presets(preset, int8, workdir) -> the same
    triple for a random --preset model (export/bench_torch.py); None: --preset is a usage error."""
    if args.int8 and not args.preset:
        raise UsageError("--int8 goes with --preset (export a model with `dancer export --int8` for --model)")
    if args.model:
        if not os.path.isfile(args.model):
            raise UsageError(f"--model {args.model}: no such file")
        return args.model, None, args.model
    preset = args.preset
    if preset is None:
        from engine.model_files import default_model_path
        try:
            path = default_model_path()
            return path, None, path
        except UsageError:
            preset = "small"
    if presets is None:
        raise UsageError(f"--preset {preset} builds a random model and needs torch (pip install 'dancer[train]'); "
                         "or give --model")
    return presets(preset, args.int8, workdir)


def check_args(args) -> None:
    """UsageError for an option out of range."""
    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        raise UsageError(f"--seconds {args.seconds}: must be > 0")
    if args.dancers < 1:
        raise UsageError(f"--dancers {args.dancers}: must be >= 1")
    if args.threads < 1:
        raise UsageError(f"--threads {args.threads}: must be >= 1")
    from engine.loop import check_prewarm_ms
    check_prewarm_ms(args.prewarm_ms)
    if args.pin_cpu is not None and args.pin_cpu not in os.sched_getaffinity(0):
        raise UsageError(f"--pin-cpu {args.pin_cpu}: not one of this process's CPUs {sorted(os.sched_getaffinity(0))}")


def report_lines(fig: dict) -> list[str]:
    lines = [f"model {fig['model']} hidden {fig['hidden']} dancers {fig['dancers']} threads {fig['threads']} "
             f"prewarm {fig['prewarm_ms']:g} ms {fig['scheduler']} load {fig['load_avg_1m_before']:.2f}->{fig['load_avg_1m_after']:.2f}",
             f"{'pass':<10} {'part':<9} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}"]
    for tag in ("b2b_", "", "noprewarm_", "torch_"):
        if f"{tag}frame_p50_ms" not in fig:
            continue
        for part in ("frame", "features", "step", "sample", "osc", "wake_dev", "emit_dev"):
            if f"{tag}{part}_p50_ms" in fig:
                lines.append(f"{(tag.rstrip('_') or 'paced'):<10} {part:<9} {fig[f'{tag}{part}_p50_ms']:8.3f} "
                             f"{fig[f'{tag}{part}_p99_ms']:8.3f} {fig[f'{tag}{part}_max_ms']:8.3f}")
        if f"{tag}overruns" in fig:
            lines.append(f"{(tag.rstrip('_') or 'paced'):<10} overruns {fig[f'{tag}overruns']}")
    lines.append(f"paced / back-to-back: frame p50 {fig['paced_over_b2b_frame_p50']:.2f}x, "
                 f"step p99 {fig['paced_over_b2b_step_p99']:.2f}x")
    if "torch_over_onnx_frame_p99" in fig:
        lines.append(f"torch eager / onnxruntime at {FPS} Hz: frame p99 {fig['torch_over_onnx_frame_p99']:.2f}x, "
                     f"step p99 {fig['torch_over_onnx_step_p99']:.2f}x")
    return lines


def main(args: argparse.Namespace, presets=None, baseline=None) -> int:
    """The bench. presets: see resolve_model. baseline(model, checkpoint, threads) -> a model
    stand-in stepped by PyTorch for the `torch` pass (export/bench_torch.py), or None: no such pass."""
    check_args(args)
    from engine import features, sampler
    from engine.model import DancerModel
    from engine.music import make_stimulus

    if args.pin_cpu is not None:
        os.sched_setaffinity(0, {args.pin_cpu})
    realtime = None
    if args.realtime:
        from engine.loop import set_realtime
        why = set_realtime()
        if why is not None:
            raise UsageError(f"--realtime: cannot switch to SCHED_FIFO ({why})")
        realtime = "SCHED_FIFO"
    log = (lambda text: print(f"bench: {text}", file=sys.stderr, flush=True))
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="dancer-bench-") as workdir:
        path, checkpoint, description = resolve_model(args, workdir, presets)
        model = DancerModel(path, threads=args.threads)
    features.warm_up()
    sampler.warm_up()
    torch_model = None
    if not args.no_torch and baseline is not None:
        torch_model = baseline(model, checkpoint, args.threads)
    song = make_stimulus(SONG, seconds=max(10.0, min(args.seconds, 60.0)), seed=0)
    fig = {"model": description, "hidden": list(model.hidden), "dancers": args.dancers, "threads": args.threads,
           "prewarm_ms": float(args.prewarm_ms), "pin_cpu": args.pin_cpu, "scheduler": realtime or "normal", "seconds": float(args.seconds),
           "cpus": len(os.sched_getaffinity(0)), "torch_baseline": torch_model is not None,
           "load_avg_1m_before": load_before}
    fig.update(run_passes(model, song, args.dancers, args.seconds, args.prewarm_ms, torch_model, log))
    fig["load_avg_1m_after"] = os.getloadavg()[0]
    stream = sys.stderr if args.json else sys.stdout
    for line in report_lines(fig):
        print(line, file=stream)
    if args.json:
        print(json.dumps(fig), flush=True)
    return 0
