"""The wheel: built without a warning, it carries the browser page and the shipped model, and an
install of it finds that model outside a checkout (docs/contract.md, "Layout").

The wheel is built by pip (no build isolation, no network: the test venv's setuptools) from a
copy of the project, so nothing is written into the working tree.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import socket
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from project_files import ROOT, project_files

MODEL = ROOT / "models" / "default.onnx"
PAGE = ROOT / "engine" / "web" / "index.html"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(path of the wheel, pip's whole output) for a wheel built from a copy of the project."""
    if not MODEL.is_file():
        pytest.fail("models/default.onnx is missing: the wheel would have no default model")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for path in project_files():
        target = src / path.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "-w", str(tmp / "dist"), str(src)],
                          capture_output=True, text=True, timeout=180, env=env)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    wheels = list((tmp / "dist").glob("dancer-*.whl"))
    assert len(wheels) == 1, output
    return wheels[0], output


def test_wheel_builds_without_a_warning(built):
    _, output = built
    lines = [line for line in output.splitlines() if re.search(r"warn|deprecat", line, re.I)]
    assert not lines, output


def test_wheel_carries_the_page_and_the_model_it_was_built_with(built):
    wheel, _ = built
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        assert sha256(zf.read("engine/web/index.html")) == sha256(PAGE.read_bytes())
        assert sha256(zf.read("engine/shipped/default.onnx")) == sha256(MODEL.read_bytes())
        top = {name.split("/")[0] for name in names}
        assert top == {"engine", "export", wheel.name.split("-py3")[0] + ".dist-info"}, top
        assert "engine/cli.py" in names and "export/train/cli.py" in names
        meta = zf.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
        entry = zf.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    assert "dancer = engine.cli:main" in entry
    assert re.search(r"^Requires-Python: >=3\.11$", meta, re.M), meta
    required = {re.split(r"[<>=!~; \[]", line.split(":", 1)[1].strip())[0].lower()
                for line in meta.splitlines() if line.startswith("Requires-Dist:") and "extra ==" not in line}
    assert {"numpy", "onnxruntime", "numba", "sounddevice", "soundfile"} <= required
    assert not required & {"torch", "onnx", "python-osc", "pytest"}, required  # the live engine needs none


def test_an_installed_wheel_finds_its_model_outside_a_checkout(built, tmp_path):
    wheel, _ = built
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                    "--target", str(site), str(wheel)], check=True, capture_output=True, timeout=120)
    code = ("import engine, engine.model_files as r; print(engine.__file__); print(r.default_model_path())")
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    engine_file, model_path = out.stdout.split()
    assert Path(engine_file).is_relative_to(site), engine_file  # the installed copy, not the checkout
    assert Path(model_path) == site / "engine" / "shipped" / "default.onnx"
    assert sha256(Path(model_path).read_bytes()) == sha256(MODEL.read_bytes())


@pytest.mark.slow  # ~32 s: a fresh venv, the wheel installed, a 20 s demo
def test_dancer_demo_runs_from_an_installed_wheel_in_another_directory(built, tmp_path):
    """An install (not a checkout): `dancer demo` from an unrelated folder dances with the model
    inside the package and writes its pictures there."""
    wheel, _ = built
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                    "--target", str(site), str(wheel)], check=True, capture_output=True, timeout=120)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(120)  # a fresh install compiles its numba kernels before the first frame (~10 s)
    env = dict(os.environ, PYTHONPATH=str(site))
    try:
        proc = subprocess.Popen([sys.executable, "-m", "engine.cli", "demo", "--seconds", "2", "--no-view",
                                 "--osc-out", f"127.0.0.1:{sink.getsockname()[1]}"],
                                cwd=elsewhere, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = sink.recv(65536)  # a frame bundle reached a real socket while it danced
        out, err = proc.communicate(timeout=180)
    finally:
        sink.close()
    assert proc.returncode == 0, err
    assert first.startswith(b"#bundle\x00")
    motion = np.load(elsewhere / "demo-out" / "motion.npy")
    assert motion.ndim == 3 and len(motion) >= 50 and np.isfinite(motion).all()
    assert (elsewhere / "demo-out" / "dance.gif").stat().st_size > 0
    assert "wrote demo-out/trajectories.png" in out and "examples" not in out  # the wheel has no examples/
