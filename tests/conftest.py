"""Shared fixtures. Heavy ones (torch, ONNX export) import lazily and are built once per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

# A timing-marked test measures this machine's wall clock; a shared machine can stall for 100 ms
# once in a while (seen in CI: one 99 ms gap in a 60 s flood, every other frame within 1.2 ms).
# Such a test gets one rerun: a machine hiccup does not repeat, a slow engine fails both tries.
TIMING_RERUNS = 1


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("timing") and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=TIMING_RERUNS, reruns_delay=1))


@pytest.fixture(scope="session")
def random_checkpoint_dict():
    """A small-preset checkpoint dict with random weights and a 300-frame prime (export.onnx.export.random_checkpoint)."""
    pytest.importorskip("torch")
    from export.onnx.export import random_checkpoint

    return random_checkpoint("small", seed=0)


COMMITTED_MODEL = Path(__file__).resolve().parent / "data" / "random_small.onnx"


@pytest.fixture(scope="session")
def random_model_path(tmp_path_factory):
    """Path of a small random-weight fp32 ONNX model (hidden 256/128/64, K 3) with metadata and a prime:
    a copy of the committed tests/data/random_small.onnx, so engine tests need no torch. It is what
    `export.onnx.export.export_checkpoint(random_checkpoint("small", seed=0), PATH)` writes (checked by
    tests/export/test_onnx_export.py; tests/README.md says how to rebuild it)."""
    path = tmp_path_factory.mktemp("models") / "random_small.onnx"
    shutil.copyfile(COMMITTED_MODEL, path)
    return path


@pytest.fixture(scope="session")
def random_int8_model_path(tmp_path_factory, random_checkpoint_dict):
    """The same small random model exported with --int8 (its parity and motion checks passed)."""
    from export.onnx.export import export_checkpoint

    path = tmp_path_factory.mktemp("models") / "random_small_int8.onnx"
    export_checkpoint(random_checkpoint_dict, path, int8=True)
    return path


@pytest.fixture(scope="session")
def random_paper_model_path(tmp_path_factory):
    """Paper-size (1024/512/256) random-weight fp32 ONNX model, ~34 MB. Created only when a test asks
    for it (a few seconds: export plus a 100-step parity check)."""
    pytest.importorskip("torch")
    from export.onnx.export import export_checkpoint, random_checkpoint

    path = tmp_path_factory.mktemp("models") / "random_paper.onnx"
    export_checkpoint(random_checkpoint("paper", seed=0), path, parity_steps=100)
    return path


@pytest.fixture()
def no_gc():
    """No cyclic garbage collection in this process for the test (cli_helpers.no_gc_pauses): for
    tests whose measurement is the arrival time of frames in a receiver thread here."""
    from cli_helpers import no_gc_pauses
    with no_gc_pauses():
        yield
