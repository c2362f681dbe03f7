"""Faults the live engine must survive: the audio server dies and comes back, the OSC destination
is unreachable, the process is killed mid-recording, the loop is starved of CPU.

Real parts throughout: a JACK dummy server started and stopped by the test, loopback UDP, a
`dancer run` process, a CPU hog process.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from engine.clock import FrameClock
from engine.loop import Engine
from engine.model import DancerModel
from engine.osc_out import FrameEncoder, OscSender
from engine.sampler import MixtureSampler
from engine.sources import DEVICE_STALL_S, NoiseSource
from cli_helpers import DANCER, FrameReceiver, free_port, start_engine, stop_process  # noqa: E402
from cli_helpers import ENV as BASE_ENV  # noqa: E402
from peers import need_program  # noqa: E402

ENV = dict(BASE_ENV, JACK_NO_AUDIO_RESERVATION="1")
PERIOD_S = 1 / 30
PLAY_S = 6.0


# ---------------------------------------------------------------------------------------------
# The audio server disappears and comes back

# What was found: when jackd stops under an open client, PortAudio neither calls
# finished_callback nor clears `active` reliably: the callbacks just stop; closing that stream
# then hangs in Pa_CloseStream, and Pa_Terminate asserts in pa_jack.c (aborting the process). So
# the capture runs in a child process (engine/capture.py) that the engine kills when no audio has
# come for DEVICE_STALL_S, and replaces with backoff until the server is back.

def _jackd():
    proc = subprocess.Popen(["jackd", "--no-realtime", "-d", "dummy", "-r", "48000", "-p", "1024"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    for _ in range(100):
        if subprocess.run(["jack_lsp"], capture_output=True, env=ENV).returncode == 0:
            return proc
        time.sleep(0.1)
    proc.kill()
    pytest.fail("jackd did not come up in 10 s")


def _play_noise(tmp_path, seconds: float):
    """aplay of loud white noise into PortAudio's JACK input port, through ALSA's jack plugin."""
    import soundfile as sf
    wav = tmp_path / "noise.wav"
    if not wav.exists():
        rng = np.random.default_rng(0)
        sf.write(wav, 0.3 * rng.standard_normal(int(seconds * 48_000)), 48_000, subtype="PCM_16")
        (tmp_path / "asoundrc").write_text('pcm.topa { type jack  playback_ports { 0 "PortAudio:in_0" } }\n')
    env = dict(ENV, ALSA_CONFIG_PATH=f"/usr/share/alsa/alsa.conf:{tmp_path / 'asoundrc'}")
    return subprocess.Popen(["aplay", "-q", "-D", "plug:topa", str(wav)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.mark.peers
@pytest.mark.timing
@pytest.mark.slow  # ~33 s: the server stopped, restarted and reconnected
def test_the_microphone_goes_and_comes_back_while_the_frames_go_on(random_model_path, tmp_path, no_gc):
    """`dancer run --audio mic` on a JACK dummy server: the server is stopped and started again.

    Frames never stop (no gap over 2 periods); the features follow the played noise before the
    fault, fall to silence while the server is gone, and follow the noise again after it is back,
    in the same process; the log says audio_lost and audio_back; SIGTERM still exits 0.
    """
    need_program("jackd", "jackd2")
    need_program("aplay", "alsa-utils")
    server = _jackd()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    proc = subprocess.Popen(DANCER + ["run", "--model", str(random_model_path), "--audio", "mic",
                                      "--device", "system", "--osc-out", f"127.0.0.1:{rx.getsockname()[1]}",
                                      "--osc-in", f"127.0.0.1:{free_port()}", "--no-joints"],
                            env=ENV, stderr=subprocess.PIPE, text=True)
    frames: list[tuple[float, float]] = []  # (arrival, flux_high)
    players = []

    def flux_between(t0, t1):
        return np.array([f for t, f in frames if t0 <= t < t1])

    receiver = FrameReceiver(rx, lambda t, msgs: frames.append((t, msgs["/dancer/features"][2]))).start()
    try:
        end = time.monotonic() + 60
        while not frames and time.monotonic() < end:
            time.sleep(0.1)
        assert frames, "no frames from the engine"
        players.append(_play_noise(tmp_path, PLAY_S))
        t_play = time.perf_counter()
        time.sleep(PLAY_S)  # the 5 s feature window fills with noise
        stop_process(server)  # the microphone is gone
        t_down = time.perf_counter()
        time.sleep(2.5)
        server = _jackd()
        t_up = time.perf_counter()
        time.sleep(3.0)  # reconnects within REOPEN_BACKOFF_S
        players.append(_play_noise(tmp_path, PLAY_S))
        t_play2 = time.perf_counter()
        time.sleep(2.5)
    finally:
        for p in players:
            p.kill()
        stop_process(proc, 10)
        stop_process(server)
        receiver.stop()
        rx.close()
    err = proc.stderr.read()
    assert proc.returncode == 0, err[-2000:]
    t = np.array([a for a, _ in frames])
    gaps = np.diff(t[t > t_play])
    assert gaps.max() < 2 * PERIOD_S, gaps.max()  # the stream never paused, through the fault
    # flux_high is the mean short-frame flux over the last 5 s: noise holds it up, silence entering
    # the window can only lower it, noise coming back raises it again
    full = flux_between(t_play + 5.4, t_down)
    down = flux_between(t_down + DEVICE_STALL_S + 0.3, t_up)
    after = flux_between(t_play2 + 0.3, t_play2 + 2.5)
    assert len(full) > 5 and len(down) > 30 and len(after) > 40
    assert full.min() > 0
    assert np.all(np.diff(down) <= 1e-9) and down[-1] < 0.8 * full.max()  # silence, not frozen
    assert after[-1] > 1.3 * after[0]  # heard again, in the same process
    assert "event=audio_lost" in err and "event=audio_back" in err, err[-2000:]
    stop = [line for line in err.splitlines() if line.startswith("event=stop")][-1]
    assert "audio_lost=1 " in stop and "audio_reopens=1 " in stop, stop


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
@pytest.mark.slow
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

@pytest.mark.timing
@pytest.mark.slow
def test_cpu_starvation_is_counted_and_recovers_without_a_burst(random_model_path, no_gc):
    """A hog process pinned to the engine's CPU, plus SIGSTOP for 0.3 s (a hard starve), while the
    engine runs in a child: overruns are counted and the frames after the stall keep the 30 Hz grid
    (no catch-up burst: no two frames closer than a third of a period after the stall)."""
    proc, rx, ctl = start_engine(random_model_path, "--sigma-temperature", "1e-4", env=ENV)
    arrivals: list[tuple[float, int]] = []
    from engine.control import parse_packet
    receiver = FrameReceiver(rx, lambda t, msgs: arrivals.append((t, msgs["/dancer/frame"][0]))).start()

    hog = None
    try:
        end = time.monotonic() + 60
        while not arrivals and time.monotonic() < end:
            time.sleep(0.2)
        time.sleep(0.5)
        cpu = sorted(os.sched_getaffinity(0))[0]
        hog = subprocess.Popen([sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpu}}})\nwhile True: pass"])
        os.sched_setaffinity(proc.pid, {cpu})
        time.sleep(1.0)
        t_stall = time.perf_counter()
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.3)
        proc.send_signal(signal.SIGCONT)
        time.sleep(1.5)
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
        receiver.stop()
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


@pytest.mark.timing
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
