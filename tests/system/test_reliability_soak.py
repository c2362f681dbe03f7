"""Soak: the engine built by `dancer run` (engine.run.engine_from_options: noise source, control port, real UDP
sender, recorder) run by Engine.run for a long stretch of frames on an accelerated clock (no
sleeping: frame k is at clock time k/30 but comes as fast as the CPU allows).

CI runs the full hour, SOAK_FRAMES = 108 000 frames (93 s here; DANCER_SOAK_FRAMES=9000 for a
quick 5-minute one). Checked: RSS flat, no NaN, frame count exact, the
free-running dance still moving at the end and within the divergence bounds, per-frame compute
not growing. DANCER_SOAK_REALTIME_S=600 adds a real-time soak (skipped by default).
"""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np
import pytest

from engine.normalise import range_margin_m

SOAK_FRAMES = int(os.environ.get("DANCER_SOAK_FRAMES", 108_000))  # one hour at 30 Hz
RSS_GROWTH_LIMIT_KB = 8 * 1024  # after warm-up; a leak of one 264-byte pose per frame alone is 28 MB over the hour


def rss_kb() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


class AcceleratedClock:
    """FrameClock's interface without waiting: every deadline is met at once."""

    def __init__(self):
        self.k = 0
        self.overruns = 0
        self.period_s = 1 / 30

    def restart(self):
        self.k = 0

    def clock(self):
        return self.k * self.period_s

    def deadline(self, k):
        return k * self.period_s

    def wait_next(self):
        self.k += 1
        return self.k


def _opts(model_path, **extra):
    from engine.run import DEFAULTS
    opts = dict(DEFAULTS)
    opts.update(model=str(model_path), osc_in="127.0.0.1:0", sigma_temperature=1e-3, **extra)
    return opts


@pytest.mark.slow  # 93-136 s on 2 cores
def test_accelerated_soak_no_growth_no_nan_still_dancing(random_model_path, tmp_path):
    from engine.recorder import Recorder
    from engine.run import engine_from_options
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    received = [0]
    stop = threading.Event()

    def drain():  # a real receiver, so the sends are real and the socket buffer never fills
        rx.settimeout(0.2)
        while not stop.is_set():
            try:
                rx.recv(65536)
                received[0] += 1
            except socket.timeout:
                pass

    t = threading.Thread(target=drain, daemon=True)
    t.start()
    engine = engine_from_options(_opts(random_model_path, osc_out=[f"127.0.0.1:{rx.getsockname()[1]}"]))
    engine.set_recorder(Recorder(str(tmp_path / "soak.npy")))
    engine.clock = AcceleratedClock()
    engine.prewarmer = None
    engine.source.start()
    rss, step_ms = [], []

    def report(eng):  # every REPORT_S of clock time
        if eng.frame % 1500 < 15:
            rss.append(rss_kb())
            n = min(eng.frame, 1000)
            step_ms.append(float(np.median(eng.step_ms[[(eng.frame - 1 - i) % len(eng.step_ms) for i in range(n)]])))

    try:
        engine.run(seconds=SOAK_FRAMES / 30, report=report)
    finally:
        engine.control.close()
        engine.recorder.close()
        stop.set()
        t.join(2)
        rx.close()
    assert engine.frame == SOAK_FRAMES
    poses = np.load(tmp_path / "soak.npy", mmap_mode="r")
    feats = np.load(tmp_path / "soak.features.npy", mmap_mode="r")
    assert len(poses) == len(feats) == SOAK_FRAMES  # frame count exact, every frame recorded
    assert np.isfinite(poses).all() and np.isfinite(feats).all()
    assert received[0] >= 0.95 * SOAK_FRAMES  # loopback UDP at full speed may drop a few
    growth = rss[-1] - rss[1]  # rss[0] is still warm-up (first onnxruntime arenas, numba)
    print(f"\nsoak {SOAK_FRAMES} frames: RSS {rss[1]} -> {rss[-1]} kB (growth {growth} kB), "
          f"median step ms first {step_ms[1]:.3f} last {step_ms[-1]:.3f}, resets {engine.stats['resets']}")
    assert growth < RSS_GROWTH_LIMIT_KB
    assert step_ms[-1] < 2.5 * step_ms[1] + 0.5  # no slow-down (generous: the CPU is shared)
    model = engine.model
    margin = range_margin_m(model.pose_min, model.pose_max)  # the engine's divergence rule
    lo, hi = model.pose_min - margin - 1e-6, model.pose_max + margin + 1e-6
    flat = np.asarray(poses[-3000:]).reshape(-1, 66)
    assert (flat >= lo).all() and (flat <= hi).all()
    # still moving: in the last 100 s, mean frame-to-frame motion at least a tenth of the first 100 s
    first = np.abs(np.diff(np.asarray(poses[:3000]).reshape(-1, 66), axis=0)).mean()
    last = np.abs(np.diff(flat, axis=0)).mean()
    assert last > 0.1 * first and last > 1e-4
    assert np.asarray(feats[:, 1]).std() > 0  # the noise kept feeding the features


REALTIME_S = float(os.environ.get("DANCER_SOAK_REALTIME_S") or 0)


@pytest.mark.slow
@pytest.mark.timing
@pytest.mark.skipif(not REALTIME_S, reason="set DANCER_SOAK_REALTIME_S=600 to run")
@pytest.mark.timeout(REALTIME_S + 300)  # its own length plus the suite's 300 s for set-up and checks
def test_real_time_soak(random_model_path, tmp_path):
    from engine.recorder import Recorder
    from engine.run import engine_from_options
    seconds = REALTIME_S
    engine = engine_from_options(_opts(random_model_path, osc_out=["127.0.0.1:9"]))
    engine.set_recorder(Recorder(str(tmp_path / "rt.npy")))
    engine.source.start()
    rss = []  # (frame, RSS kB) at every status callback (every 0.5 s)
    t0 = time.perf_counter()
    engine.run(seconds=seconds, report=lambda e: rss.append((e.frame, rss_kb())))
    elapsed = time.perf_counter() - t0
    engine.control.close()
    engine.recorder.close()
    n = int(round(seconds * 30))
    assert elapsed >= 0.99 * seconds, elapsed  # real time: it ran its whole length
    assert engine.frame >= n - engine.clock.overruns * 3
    after_warm_up = next((kb for frame, kb in rss if frame >= 300), rss[0][1])  # from 10 s on
    assert rss[-1][1] - after_warm_up < RSS_GROWTH_LIMIT_KB
    poses = np.load(tmp_path / "rt.npy")
    assert np.isfinite(poses).all()
