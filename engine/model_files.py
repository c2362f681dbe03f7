"""Where the model file comes from: the one given, else the shipped one.

The shipped model is engine/shipped/default.onnx in an installed wheel (setup.py copies
models/default.onnx there at build time), else models/default.onnx in a checkout or an
editable install.
"""

from __future__ import annotations

from pathlib import Path

from engine.errors import UsageError


def default_model_path() -> str:
    """The shipped model's path; UsageError saying how to make one when there is none."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "shipped" / "default.onnx", here.parent / "models" / "default.onnx"):
        if candidate.is_file():
            return str(candidate)
    raise UsageError("no --model given and models/default.onnx is missing; make one with "
                     "`dancer synth-data`, `dancer train`, `dancer export --out models/default.onnx`")


def load_model(path: str | None = None, threads: int = 1):
    """path (None: the shipped model) -> engine.model.DancerModel with `threads` intra-op threads."""
    from engine.model import DancerModel
    return DancerModel(path or default_model_path(), threads=threads)
