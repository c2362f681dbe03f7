"""The files of the checkout: what git tracks plus new files it does not ignore (for tests that
read the source tree: tests/repository/)."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent  # the repository root
TEXT_SUFFIXES = {".py", ".md", ".sh", ".toml", ".txt", ".html", ".in", ".cfg", ".pd", ".service", ".json", ".csv", ""}
IGNORED_DIRS = {".git", ".venv", ".cache", "build", "data", "runs", "__pycache__", ".numba_cache", ".pytest_cache",
                ".benchmarks", "demo-out"}


def project_files() -> list[Path]:
    """The files git tracks, plus new ones not ignored; every file under ROOT outside a git checkout."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                             cwd=ROOT, capture_output=True, check=True, timeout=30).stdout
        names = [n for n in out.decode().split("\0") if n]
    except (OSError, subprocess.SubprocessError):
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                 if p.is_file() and not IGNORED_DIRS.intersection(p.relative_to(ROOT).parts)
                 and not any(part.endswith(".egg-info") for part in p.relative_to(ROOT).parts)]
    return [ROOT / n for n in names if (ROOT / n).is_file()]


def load_script(name: str):
    """scripts/NAME.py imported as a module (the scripts are not a package), for their tests."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def text_files() -> dict[Path, str]:
    texts = {}
    for path in project_files():
        if path.suffix not in TEXT_SUFFIXES:
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            texts[path] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return texts
