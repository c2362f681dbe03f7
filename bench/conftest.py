"""Shared bench fixtures: random-weight models of the small and paper presets, fp32 and int8,
exported once per session (export.onnx.export.export_checkpoint, a short parity check)."""

from __future__ import annotations

import pytest

PARITY_STEPS = 20


@pytest.fixture(scope="session")
def bench_models(tmp_path_factory):
    """Builder: bench_models(preset, int8=False) -> (checkpoint dict, ONNX path), cached per session."""
    pytest.importorskip("torch")
    from export.onnx.export import export_checkpoint, random_checkpoint

    out = tmp_path_factory.mktemp("bench_models")
    checkpoints, paths = {}, {}

    def build(preset: str, int8: bool = False):
        if preset not in checkpoints:
            checkpoints[preset] = random_checkpoint(preset, seed=0)
        key = (preset, int8)
        if key not in paths:
            path = out / f"{preset}{'_int8' if int8 else ''}.onnx"
            export_checkpoint(checkpoints[preset], path, int8=int8, parity_steps=PARITY_STEPS)
            paths[key] = path
        return checkpoints[preset], paths[key]

    return build


@pytest.fixture(scope="session")
def bench_song():
    """10 s of the package's own music (engine.music), looped by every paced pass."""
    from engine.bench import SONG
    from engine.music import make_stimulus
    return make_stimulus(SONG, seconds=10.0, seed=0)


@pytest.fixture(scope="session", autouse=True)
def warm_kernels():
    from engine import features, sampler
    features.warm_up()
    sampler.warm_up()


@pytest.fixture
def realtime():
    """SCHED_FIFO for the test where the process may (engine.loop.set_realtime), normal after.
    Yields "SCHED_FIFO" or "normal": on a shared machine, neighbours' ~4 ms time slices otherwise
    set every p99."""
    import os

    from engine.loop import set_realtime
    why = set_realtime()
    yield "normal" if why else "SCHED_FIFO"
    if why is None:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
