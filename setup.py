"""Build hook: put the repository's shipped model into the wheel.

Everything else is in pyproject.toml. The shipped model lives at models/default.onnx (the contract:
models/ holds the shipped models), outside the Python packages, so package data cannot name it.
This copies the file that is at models/default.onnx *when the wheel is built* to
engine/shipped/default.onnx inside the wheel, where engine.model_files.default_model_path finds it in an
installed (non-editable) copy. A checkout or an editable install reads models/default.onnx itself.
"""

from __future__ import annotations

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

MODEL = Path("models") / "default.onnx"  # relative to the project root, where setuptools runs
PACKAGED = Path("engine") / "shipped" / "default.onnx"  # inside the wheel


class BuildPyWithModel(build_py):
    def run(self):
        super().run()
        if self.editable_mode:  # an editable install reads models/default.onnx in place
            return
        if not MODEL.is_file():
            raise SystemExit(f"{MODEL} is missing: a wheel without the shipped model cannot run `dancer demo`")
        target = Path(self.build_lib) / PACKAGED
        self.mkpath(str(target.parent))
        self.copy_file(str(MODEL), str(target), preserve_mode=False)

    def get_outputs(self, include_bytecode=True):
        outputs = super().get_outputs(include_bytecode)
        if not self.editable_mode:
            outputs.append(str(Path(self.build_lib) / PACKAGED))
        return outputs


setup(cmdclass={"build_py": BuildPyWithModel})
