"""The `dancer` command: a table of subcommands, each a module with `add_arguments` and `main`.

Only the chosen subcommand's module is imported, so `dancer run` never loads torch and
`dancer --help` starts in milliseconds. Exit status: 0 success, 2 bad arguments or unusable
input (one line on stderr), 1 internal failure.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from engine.errors import UsageError

# name -> (module, one-line help). Each module defines add_arguments(parser) and main(args) -> int.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("engine.demo", "the main job with no set-up: shipped model, synthesised music, live OSC, pictures"),
    "run": ("engine.run", "the live engine: audio in, poses out over OSC at 30 Hz"),
    "generate": ("engine.generate", "render a dance to an audio file offline, as fast as possible"),
    "features": ("engine.features_cli", "compute the (J, 3) audio features of a file, (J, 5) with --beat"),
    "render": ("engine.render", "draw a motion file as keyframes (PNG) or an animation (GIF)"),
    "convert": ("export.data.convert", "a motion file as BVH (its music beside it as WAV) for Blender, MotionBuilder, ..."),
    # export.bench_torch runs engine.bench and adds the PyTorch baseline when torch is installed
    "bench": ("export.bench_torch", "measure the engine's real loop at the 30 Hz cadence"),
    "dataset": ("export.data.cli", "import your own recordings (mocap + music) into a dataset folder, and check one"),
    "synth-data": ("export.data.synth", "write the synthetic dance dataset (songs rendered from MIDI, dancers on the beat)"),
    "corpus": ("export.corpus.cli", "render the beat-annotated test corpus: 14 styles from MIDI with fluidsynth"),
    "train": ("export.train.cli", "train the LSTM-MDN on a dataset folder"),
    "export": ("export.onnx.export", "export a checkpoint as a single-step ONNX model"),
    "evaluate": ("export.evaluate.cli", "the paper's priming experiment, measured"),
}

TRAIN_COMMANDS = {"train", "export", "evaluate"}


def _usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: dancer COMMAND [options]   (dancer COMMAND --help for its options)", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def _fail(command: str, message: str) -> int:
    first_line = str(message).strip().splitlines()[0] if str(message).strip() else "error"
    print(f"dancer {command}: error: {first_line}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        return _fail("", f"unknown command {command!r}; choose from {', '.join(COMMANDS)}")
    module_name, text = COMMANDS[command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if command in TRAIN_COMMANDS and exc.name and exc.name.split(".")[0] in ("torch", "onnx", "onnxscript"):
            return _fail(command, f"needs the training extra ({exc.name} is missing): pip install 'dancer[train]'")
        raise
    parser = argparse.ArgumentParser(prog=f"dancer {command}", description=text)
    module.add_arguments(parser)
    try:
        args = parser.parse_args(rest)  # argparse itself exits 2 with a one-line reason
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        return int(module.main(args) or 0)
    except UsageError as exc:
        return _fail(command, str(exc))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
