"""Security and the control port under attack: loopback by default, --allow for anything else,
nothing over OSC names a file, primes by index, and a >= 5 000 packets/s garbage flood from
another process against a running `dancer run` (frame gaps measured by a real receiver)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from engine.contract import DEFAULT_OSC_IN
from engine.control import CONTROL_TABLE, ControlPort, parse_packet
from engine.osc_out import encode_message
from cli_helpers import DANCER, ENV, FrameReceiver, free_port, start_engine  # noqa: E402

PERIOD_S = 1 / 30
FLOOD_PPS = 5000
BASE_S = 10.0
FLOOD_S = float(os.environ.get("DANCER_FLOOD_S", 60.0))  # the 60 s


def test_control_port_is_loopback_by_default():
    from engine.run import DEFAULTS
    assert DEFAULT_OSC_IN.startswith("127.0.0.1:") and DEFAULTS["osc_in"].startswith("127.0.0.1:")
    port = ControlPort("127.0.0.1:0")
    assert port.address[0] == "127.0.0.1"
    port.close()


def test_binding_elsewhere_without_allow_exits_2(random_model_path):
    run = subprocess.run(DANCER + ["run", "--model", str(random_model_path), "--osc-in", f"0.0.0.0:{free_port()}", "--seconds", "0.1"],
                         env=ENV, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--allow" in run.stderr


def test_no_control_message_takes_a_path():
    """Every address, given a path string, is refused; the only string argument is /mode's name."""
    for suffix, (check, _) in CONTROL_TABLE.items():
        with pytest.raises(ValueError):
            check(["/etc/passwd"])


def _prime_engine(model_path, tmp_path, n=3):
    from engine.loop import Engine
    from engine.model import DancerModel
    from engine.primes import PrimeBank, load_primes
    from engine.sampler import MixtureSampler
    model = DancerModel(model_path)
    folder = tmp_path / "primes"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        base = (model.pose_min + model.pose_max) / 2
        np.save(folder / f"{i:02d}.npy", base + 0.05 * rng.standard_normal((20, 66)) + 0.1 * i)
    eng = Engine(model, MixtureSampler(seed=0), sigma_temperature=1e-4)
    eng.set_primes(PrimeBank(eng, load_primes(str(folder))))
    return eng, folder


def test_prime_is_chosen_by_index_and_out_of_range_is_an_error(random_model_path, tmp_path):
    eng, folder = _prime_engine(random_model_path, tmp_path)
    port = ControlPort("127.0.0.1:0")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.settimeout(2.0)
    try:
        own = eng.prime_poses.copy()
        for msg in (encode_message("/dancer/prime", [1]), encode_message("/dancer/prime", [2.0])):
            tx.sendto(msg, port.address)
            time.sleep(0.02)
            assert port.poll(eng) == 1 and port.stats["errors"] == 0, port.stats
        np.testing.assert_allclose(eng.prime_poses, np.load(folder / "02.npy"))  # sorted name order
        assert eng.primes.current == 2 and own.shape != eng.prime_poses.shape
        np.testing.assert_array_equal(eng.model.state[0], eng.primes.entries[2].snapshot[0][0])
        for args, needle in (([3], "out of range"), ([-1], "integer >= 0"), (["/etc/passwd"], "number")):
            tx.sendto(encode_message("/dancer/prime", args), port.address)
            time.sleep(0.02)
            port.poll(eng)
            (addr, _, (text,)), = parse_packet(tx.recv(65536))
            assert addr == "/dancer/error" and needle in text
        assert eng.primes.current == 2
        for k in range(5):
            eng.tick(k / 30)
        assert np.isfinite(eng.last_pose).all()
    finally:
        tx.close()
        port.close()


FLOODER = r"""
import json, socket, sys, time, random
port, seconds, pps = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setblocking(False)
rnd = random.Random(0)
junk = [b"\x00garbage", b"/dancer/temperature\x00,f\x00\x00\x7f\xc0\x00\x00", b"#bundle\x00short", b"/x",
        b"/dancer/nope\x00\x00\x00\x00,\x00\x00\x00", bytes(rnd.randrange(256) for _ in range(400)),
        b"/dancer/prime\x00\x00\x00,s\x00\x00/etc/passwd\x00"]
sent = replies = 0
t0 = time.perf_counter()
while True:
    now = time.perf_counter() - t0
    if now >= seconds:
        break
    due = int(now * pps) + 1
    while sent < due:
        try:
            s.sendto(junk[sent % len(junk)], ("127.0.0.1", port))
        except (BlockingIOError, ConnectionRefusedError):
            pass
        sent += 1
    try:
        while True:
            if s.recv(65536).startswith(b"/dancer/error"):
                replies += 1
    except (BlockingIOError, ConnectionRefusedError):
        pass
    time.sleep(0.0005)
print(json.dumps({"sent": sent, "seconds": time.perf_counter() - t0, "replies": replies}))
"""


def _rss_kb(pid):
    with open(f"/proc/{pid}/status") as fh:
        return int(next(line for line in fh if line.startswith("VmRSS:")).split()[1])


def _timing(arrivals):
    """[(t, frame index)] -> (late frames: gaps > 2 periods, p99 |deviation| from the 30 Hz grid in ms)."""
    t = np.array([a for a, _ in arrivals])
    idx = np.array([i for _, i in arrivals], np.float64)
    gaps = np.diff(t)
    dev = t - idx * PERIOD_S
    dev -= np.median(dev)
    return int((gaps > 2 * PERIOD_S).sum()), float(np.percentile(np.abs(dev), 99) * 1e3), float(gaps.max())


@pytest.mark.timing
@pytest.mark.slow  # 70-80 s: a 60 s flood
def test_garbage_flood_from_another_process_keeps_every_frame_on_time(random_model_path, no_gc):
    proc, rx, ctl = start_engine(random_model_path, "--sigma-temperature", "1e-4")
    arrivals = []
    phase = {"name": "start"}
    # the measuring instrument must not be what jitters: with the flooder and the engine on two
    # cores, a normal-priority receiver thread wakes up to ~1 ms late (measured: flood p99 1.45 vs
    # base 0.59 ms; with the receiver on SCHED_FIFO 0.54 vs 0.61 ms). The engine itself runs at
    # normal priority, as `dancer run` does without --realtime.
    receiver = FrameReceiver(rx, lambda t, msgs: arrivals.append((phase["name"], t, msgs["/dancer/frame"][0]))).start()
    try:
        end = time.monotonic() + 60
        while not arrivals and time.monotonic() < end:
            time.sleep(0.1)
        time.sleep(0.5)
        phase["name"] = "base"
        time.sleep(BASE_S)
        rss0 = _rss_kb(proc.pid)
        phase["name"] = "flood"
        flood = subprocess.run([sys.executable, "-c", FLOODER, str(ctl), str(FLOOD_S), str(FLOOD_PPS)],
                               capture_output=True, text=True, timeout=FLOOD_S + 30)
        phase["name"] = "after"
        rss1 = _rss_kb(proc.pid)
        time.sleep(0.3)
        assert proc.poll() is None
    finally:
        receiver.stop()
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        rx.close()
    assert flood.returncode == 0, flood.stderr
    report = json.loads(flood.stdout)
    rate = report["sent"] / report["seconds"]
    base = [(t, f) for p, t, f in arrivals if p == "base"]
    flooded = [(t, f) for p, t, f in arrivals if p == "flood"]
    late_b, p99_b, max_b = _timing(base)
    late_f, p99_f, max_f = _timing(flooded)
    print(f"\nflood {rate:.0f} packets/s for {report['seconds']:.1f} s, {report['replies']} error replies; "
          f"base: late {late_b} p99 {p99_b:.2f} ms max gap {max_b * 1e3:.1f} ms; "
          f"flood: late {late_f} p99 {p99_f:.2f} ms max gap {max_f * 1e3:.1f} ms; RSS {rss0} -> {rss1} kB")
    assert rate >= 0.95 * FLOOD_PPS
    assert len(flooded) >= 30 * FLOOD_S * 0.97
    frames = [f for _, f in flooded]
    assert frames == list(range(frames[0], frames[0] + len(frames)))  # none skipped
    # the targets: 0 late frames, p99 deviation within 1 ms of the same run's no-flood phase
    # (without a real-time receiver thread the receiver's own wake-ups add ~1 ms: allow 2)
    assert late_f == 0 and max_f < 2 * PERIOD_S
    assert p99_f < p99_b + (1.0 if receiver.precise else 2.0), receiver.precise
    # no drift: over the whole base + flood run the frames keep 30 Hz of this machine's clock
    both = [(t, f) for p, t, f in arrivals if p in ("base", "flood")]
    slope = np.polyfit([f for _, f in both], [t for t, _ in both], 1)[0]
    assert abs(slope / PERIOD_S - 1) < 1e-4, slope  # 0.36 s per hour
    assert report["replies"] <= 20 + 20 * report["seconds"] + 5  # ERROR_REPLIES_PER_S and its bucket
    assert report["replies"] >= 20
    assert rss1 - rss0 < 4096  # memory flat under the flood
