"""The real peers the tests talk to (Pure Data, liblo's oscdump / oscsend, JACK and aplay, Chromium,
pyliblo3): one rule for when one is missing. Locally a missing peer skips its test, as it always
did; under CI (the environment variable CI set to true, 1 or yes, as CI services set it) it fails
the test with the peer's name and how to install it, so a green CI run has really run every peer."""

from __future__ import annotations

import importlib
import os
import shutil

import pytest


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def need_peer(name: str, available, install: str = "") -> None:
    """Skip the calling test (locally) or fail it (CI=true) when the peer `name` is not available.
    Call it inside the test, or in a fixture every test of a module uses."""
    if available:
        return
    why = f"real peer missing: {name}" + (f" ({install})" if install else "")
    if in_ci():
        pytest.fail(f"{why}; CI=true, so a missing peer is a failure, not a skip", pytrace=False)
    pytest.skip(why)


def need_program(program: str, package: str) -> str:
    """need_peer for a program on PATH; -> its path."""
    path = shutil.which(program)
    need_peer(program, path is not None, f"apt-get install {package}")
    return path


def need_module(module: str, install: str):
    """need_peer for a Python module; -> the module."""
    try:
        mod = importlib.import_module(module)
    except ImportError:
        mod = None
    need_peer(f"Python module {module}", mod is not None, install)
    return mod
