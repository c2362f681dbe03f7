"""The live engine at its real cadence (random small model unless DANCER_BENCH_MODEL is set).

- per-frame compute (audio hop through the features + step + sample + OSC bundle and send),
  paced at 30 Hz, against the same tick back to back (the cache-warm baseline, same run);
- emission timing: deviation of each send from the grid t0 + k / 30, over DANCER_BENCH_SECONDS
  (default 30 s; the acceptance figure asks for 30-60 s);
- `dancer run`: start to first OSC frame, and resident memory while running, against a Python
  process that imports what the engine imports plus torch (which the live engine never loads), same run.

Asserted: paced per-frame compute p50 <= PACED_MAX_RATIO x the back-to-back p50 (same run); `dancer
run`'s resident memory below that process's (and no libtorch mapped). Budgets, absolute by nature and said so:
each send within its own 33 ms period (emission lateness p99 < 1/30 s), overruns <= 1 % of the
frames (at least 1 allowed), the first frame within START_BUDGET_S of the process start.

Run: NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_engine.py -q -s
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from engine.loop import FPS, TIMING_FRAMES, Engine
from engine.model import DancerModel
from engine.osc_out import FrameEncoder, OscSender
from engine.sampler import MixtureSampler
from engine.sources import NoiseSource

SECONDS = float(os.environ.get("DANCER_BENCH_SECONDS", "30"))
PACED_MAX_RATIO = 4.0  # paced / back-to-back frame p50: cold caches at the cadence cost (1.5-2.5x measured), not this much
START_BUDGET_S = 10.0  # budget: `dancer run` to its first frame (1.1 s measured with a warm numba cache)
# the baseline process: the engine's own heavy imports plus torch, which the live engine never loads
TORCH_PROBE = ("import sys, numpy, scipy.signal, numba, onnxruntime, torch; print('ready', flush=True); sys.stdin.readline()")


@pytest.fixture(scope="module")
def model_path(bench_models):
    if os.environ.get("DANCER_BENCH_MODEL"):
        return os.environ["DANCER_BENCH_MODEL"]
    return str(bench_models("small")[1])  # random weights, seed 0 (bench/conftest.py)


def _engine(path, sink):
    from engine import features, sampler
    features.warm_up()
    sampler.warm_up()
    return Engine(DancerModel(path), MixtureSampler(seed=0), source=NoiseSource(seed=0),
                  sender=OscSender([sink.getsockname()]), encoder=FrameEncoder())


def test_frame_compute_and_emission_timing_at_30hz(benchmark, model_path):
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)

    # baseline: the same tick back to back (warm caches), 300 frames
    eng = _engine(model_path, sink)
    for k in range(300):
        eng.tick(k / FPS)
    back_to_back = eng.step_ms[:300].copy()

    eng = _engine(model_path, sink)
    n = min(int(SECONDS * FPS), TIMING_FRAMES)
    benchmark.pedantic(lambda: eng.run(seconds=n / FPS), rounds=1, iterations=1)
    paced = eng.step_ms[:n]
    emit = eng.emit_times[:n] - eng.clock.t0
    dev_ms = (emit - np.arange(n) / FPS) * 1e3  # lateness of each send after its deadline
    figures = {
        "frames": n, "overruns": eng.clock.overruns,
        "paced_ms_p50": float(np.percentile(paced, 50)), "paced_ms_p99": float(np.percentile(paced, 99)),
        "b2b_ms_p50": float(np.percentile(back_to_back, 50)), "b2b_ms_p99": float(np.percentile(back_to_back, 99)),
        "paced_over_b2b_p50": float(np.percentile(paced, 50) / np.percentile(back_to_back, 50)),
        "emit_dev_ms_p50": float(np.percentile(dev_ms, 50)), "emit_dev_ms_p99": float(np.percentile(dev_ms, 99)),
        "emit_dev_ms_max": float(dev_ms.max()),
    }
    benchmark.extra_info.update(figures)
    print("\n" + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in figures.items()))
    sink.close()
    assert figures["paced_over_b2b_p50"] <= PACED_MAX_RATIO, figures
    # budgets: the 30 Hz clock itself
    assert figures["emit_dev_ms_p99"] < 1e3 / FPS, figures
    assert eng.clock.overruns <= max(1, n // 100), figures


def _rss_mb(pid) -> float:
    with open(f"/proc/{pid}/status") as fh:
        return int([line for line in fh if line.startswith("VmRSS")][0].split()[1]) / 1024


def test_run_start_to_first_frame_and_rss(benchmark, model_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(30)
    ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctl.bind(("127.0.0.1", 0))
    ctl_port = ctl.getsockname()[1]
    ctl.close()
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", ".numba_cache"))
    result = {}

    def once():
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "engine.cli", "run", "--model", model_path, "--audio", "noise",
                                 "--seconds", "3", "--osc-out", f"127.0.0.1:{rx.getsockname()[1]}",
                                 "--osc-in", f"127.0.0.1:{ctl_port}"], env=env, stderr=subprocess.DEVNULL)
        rx.recv(65536)
        result["first_frame_s"] = time.perf_counter() - t0
        time.sleep(1.0)
        result["rss_mb"] = _rss_mb(proc.pid)
        result["torch_loaded"] = any("libtorch" in line for line in open(f"/proc/{proc.pid}/maps"))
        proc.wait(10)
        result["exit_code"] = proc.returncode

    benchmark.pedantic(once, rounds=1, iterations=1)
    # the baseline, same run: a Python with the engine's imports plus torch
    probe = subprocess.Popen([sys.executable, "-c", TORCH_PROBE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert probe.stdout.readline().strip() == "ready"
        result["torch_import_rss_mb"] = _rss_mb(probe.pid)
    finally:
        probe.communicate("\n", timeout=30)
    result["rss_over_torch_import"] = result["rss_mb"] / result["torch_import_rss_mb"]
    benchmark.extra_info.update(result)
    print(f"\nstart_to_first_frame_s={result['first_frame_s']:.2f} rss_mb={result['rss_mb']:.0f} "
          f"(the same imports plus torch: {result['torch_import_rss_mb']:.0f} MB)")
    rx.close()
    assert result["exit_code"] == 0 and not result["torch_loaded"], result
    assert result["rss_mb"] < result["torch_import_rss_mb"], result
    assert result["first_frame_s"] < START_BUDGET_S, result  # budget, see START_BUDGET_S
