"""Faults the live engine must survive: the audio server dies and comes back, the OSC destination
is unreachable, the process is killed mid-recording, the loop is starved of CPU.

Real parts throughout: a JACK dummy server started and stopped by the test, loopback UDP, a
`dancer run` process, a CPU hog process.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from engine.clock import FrameClock
from engine.loop import Engine
from engine.model import DancerModel
from engine.osc_out import FrameEncoder, OscSender
from engine.sampler import MixtureSampler
from engine.sources import NoiseSource
from cli_helpers import DANCER, free_port, start_engine, stop_process  # noqa: E402
from cli_helpers import ENV as BASE_ENV  # noqa: E402

ENV = dict(BASE_ENV, JACK_NO_AUDIO_RESERVATION="1")
PERIOD_S = 1 / 30


# ---------------------------------------------------------------------------------------------
# The audio server disappears and comes back

# What was found (engine/sources.py, MicSource): when jackd stops under an open client, PortAudio
# neither calls finished_callback nor clears `active` reliably: the callbacks just stop. Closing
# that stream then hangs in Pa_CloseStream, and Pa_Terminate asserts in pa_jack.c (aborting the
# process), so an in-process reopen is impossible. The MicSource's watchdog (no callback for
# DEVICE_STALL_S) marks the device lost, hands out silence so the frames go on, never touches the
# dead stream again, and the process still exits cleanly; recovery is the supervisor's restart.
# The capture runs in a child so that a hang or abort fails the test instead of killing pytest;
# the test owns jackd, so no server outlives it.
JACK_CHILD = textwrap.dedent("""
    import json, sys, time
    import sounddevice as sd
    from engine.sources import MicSource
    mic = MicSource("system", hostapi="JACK")
    mic.start()
    def run(seconds, t0):
        n, k = 0, 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(1 / 30)
            k += 1
            n += len(mic.read_new(t0 + k / 30))
        return n
    out = {"rate": mic.sample_rate, "before": run(1.0, 0.0)}
    print("capturing", flush=True)
    sys.stdin.readline()  # the parent stopped the server
    out["down"] = run(1.5, 10.0)
    out.update(lost=mic.stats["lost"], unrecoverable=mic.stats.get("unrecoverable", 0))
    t = time.monotonic()
    mic.stop()
    out["stop_s"] = time.monotonic() - t
    print(json.dumps(out), flush=True)
""")


def _jackd():
    proc = subprocess.Popen(["jackd", "--no-realtime", "-d", "dummy", "-r", "48000", "-p", "1024"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    for _ in range(100):
        if subprocess.run(["jack_lsp"], capture_output=True, env=ENV).returncode == 0:
            return proc
        time.sleep(0.1)
    proc.kill()
    pytest.fail("jackd did not come up in 10 s")


@pytest.mark.peers
@pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd (jackd2) is not installed")
def test_mic_survives_the_jack_server_dying_and_the_process_still_exits():
    server = _jackd()
    child = subprocess.Popen([sys.executable, "-c", JACK_CHILD], env=ENV, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        assert child.stdout.readline().strip() == "capturing", child.stderr.read()[-2000:]
        stop_process(server)
        child.stdin.write("go\n")
        child.stdin.flush()
        out_text, err = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
        stop_process(server)
    assert child.returncode == 0, err[-2000:]  # no abort, no hang at exit
    out = json.loads(out_text.strip().splitlines()[-1])
    rate = out["rate"]
    assert out["before"] > 0.5 * rate  # it was capturing before the fault
    assert out["lost"] == 1 and out["unrecoverable"] == 1
    # while the server is gone the source hands out the elapsed time as silence (1.5 s of it,
    # less the DEVICE_STALL_S before the loss is noticed, during which nothing arrives)
    assert out["down"] > 0.7 * rate
    assert out["stop_s"] < 1.0


# ---------------------------------------------------------------------------------------------
# The OSC destination is unreachable

def test_unreachable_destinations_never_stop_the_frames(random_model_path):
    # a closed loopback port answers with ICMP port-unreachable (ECONNREFUSED on the next send);
    # 192.0.2.1 (TEST-NET-1) has no route here or is silently dropped; the live receiver must get
    # every frame regardless
    live = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    live.bind(("127.0.0.1", 0))
    live.settimeout(0.0)
    closed = free_port()
    dests = [("127.0.0.1", closed), live.getsockname()]
    try:
        dests.append(("192.0.2.1", 9))
        sender = OscSender(dests)
    except OSError:
        dests.pop()
        sender = OscSender(dests)
    eng = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), source=NoiseSource(seed=1),
                 sender=sender, encoder=FrameEncoder(), sigma_temperature=1e-5)
    for k in range(60):
        eng.tick(k / 30)
    got = 0
    while True:
        try:
            live.recv(65536)
            got += 1
        except BlockingIOError:
            break
    live.close()
    assert eng.frame == 60 and got == 60
    # each ICMP error is reported once, on the send after it, so about every other send to the
    # closed port is refused: seen and counted, never raised
    assert sender.stats["refused"] >= 25
    assert sender.stats["errors"] == 0


# ---------------------------------------------------------------------------------------------
# Killed mid-recording

def _wait_frames(path: str, n: int, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if len(np.load(path, mmap_mode="r")) >= n:
                return
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    raise AssertionError(f"{path}: fewer than {n} frames after {timeout_s} s")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_recording_stays_readable_when_the_process_is_signalled(random_model_path, tmp_path, sig):
    # SIGTERM: every emitted frame is flushed (the status log's last frame count is in the file).
    # SIGKILL: nothing can be flushed, but the file must still load, holding the frames of its
    # last header update (at most RECORD_FLUSH_S = 1 s, 30 frames, behind).
    rec = tmp_path / "rec.npy"
    proc = subprocess.Popen(DANCER + ["run", "--model", str(random_model_path), "--audio", "noise",
                                      "--osc-out", f"127.0.0.1:{free_port()}", "--osc-in", f"127.0.0.1:{free_port()}",
                                      "--sigma-temperature", "1e-4", "--record", str(rec)],
                            env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        _wait_frames(str(rec), 45, 60)
        time.sleep(0.4)  # land between header updates
        proc.send_signal(sig)
        proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
    stderr = proc.stderr.read()
    poses = np.load(rec)
    feats = np.load(str(rec)[:-4] + ".features.npy")
    assert poses.shape[1:] == (22, 3) and feats.shape[1:] == (3,) and len(poses) >= 45
    assert abs(len(poses) - len(feats)) <= 30
    assert np.isfinite(poses).all() and np.isfinite(feats).all()
    assert np.abs(np.diff(poses, axis=0)).max() > 0  # real frames, not zeros
    if sig == signal.SIGTERM:
        assert proc.returncode == 0, stderr
        stop = [line for line in stderr.splitlines() if line.startswith("event=stop")][-1]
        frames = int(stop.split("frame=")[1].split()[0])
        assert len(poses) == len(feats) == frames  # the last frames were flushed


# ---------------------------------------------------------------------------------------------
# Starved of CPU

def test_cpu_starvation_is_counted_and_recovers_without_a_burst(random_model_path):
    """A hog process pinned to the engine's CPU, plus SIGSTOP for 0.3 s (a hard starve), while the
    engine runs in a child: overruns are counted and the frames after the stall keep the 30 Hz grid
    (no catch-up burst: no two frames closer than a third of a period after the stall)."""
    proc, rx, ctl = start_engine(random_model_path, "--sigma-temperature", "1e-4", env=ENV)
    arrivals: list[tuple[float, int]] = []
    from engine.control import parse_packet

    def collect(seconds):
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            try:
                data = rx.recv(65536)
            except socket.timeout:
                continue
            msgs = {a: v for a, _, v in parse_packet(data)}
            arrivals.append((time.perf_counter(), msgs["/dancer/frame"][0]))

    hog = None
    try:
        end = time.monotonic() + 60
        while not arrivals and time.monotonic() < end:
            collect(0.2)
        collect(0.5)
        cpu = sorted(os.sched_getaffinity(0))[0]
        hog = subprocess.Popen([sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpu}}})\nwhile True: pass"])
        os.sched_setaffinity(proc.pid, {cpu})
        collect(1.0)
        t_stall = time.perf_counter()
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.3)
        proc.send_signal(signal.SIGCONT)
        collect(1.5)
        hog.kill()
        hog.wait()
        hog = None
        # the status reply: overruns counted
        q = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        q.settimeout(2.0)
        from engine.osc_out import encode_message
        q.sendto(encode_message("/dancer/status", []), ("127.0.0.1", ctl))
        (_, _, status), = parse_packet(q.recv(65536))
        q.close()
    finally:
        if hog is not None:
            hog.kill()
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        rx.close()
    overruns = status[5]
    assert overruns >= 1  # the 0.3 s stop is 9 missed deadlines, counted as (at least) one overrun
    t = np.array([a for a, _ in arrivals])
    idx = np.array([i for _, i in arrivals])
    assert (np.diff(idx) == 1).all()  # a stall skips time, never frames: the index stays consecutive
    after = t[t > t_stall + 0.5]  # the engine's own recovery, after the stall's backlog
    assert len(after) >= 25
    gaps = np.diff(after)
    assert gaps.min() > PERIOD_S / 3, gaps.min()  # no burst of catch-up frames
    assert abs(gaps.mean() - PERIOD_S) < 0.004  # back on 30 Hz while still sharing its CPU with the hog


def test_clock_overrun_jumps_to_the_next_future_deadline():
    """The clock itself: a 0.2 s stall counts one overrun and the next frames are a period apart."""
    clock = FrameClock(30)
    clock.restart()
    clock.wait_next()
    time.sleep(0.2)
    k1 = clock.wait_next()
    t1 = time.perf_counter()
    k2 = clock.wait_next()
    t2 = time.perf_counter()
    assert clock.overruns == 1 and k1 >= 7 and k2 == k1 + 1
    assert t2 - t1 == pytest.approx(PERIOD_S, abs=0.01)
