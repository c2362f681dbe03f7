"""The control port against a running engine: real model, real loopback sockets, python-osc and oscsend.

In tests/system: the `live` engine runs at its 30 Hz clock in a thread, and several tests count
its frames against the wall clock (marked `timing`)."""

from __future__ import annotations

import socket
import subprocess
import threading
import time

import numpy as np
import pytest
from pythonosc.udp_client import SimpleUDPClient

from engine.control import ControlPort, parse_allow, parse_packet
from engine.errors import UsageError
from engine.loop import Engine
from engine.model import DancerModel
from engine.osc_out import FrameEncoder, OscSender
from engine.sampler import MixtureSampler
from engine.sources import NoiseSource
from peers import need_program  # noqa: E402

SIGMA_LOW, SIGMA_HIGH = 1e-5, 1e-2  # both keep the random model's draws inside the training range


def _udp(timeout=0.5):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(timeout)
    return s


def collect(sock, seconds):
    """-> list of (arrival time, {address: args}) for each frame bundle within `seconds`."""
    out, end = [], time.perf_counter() + seconds
    while time.perf_counter() < end:
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        out.append((time.perf_counter(), {a: v for a, _, v in parse_packet(data)}))
    return out


def drain(sock):
    sock.settimeout(0.0)
    try:
        while True:
            sock.recv(65536)
    except (BlockingIOError, socket.timeout):
        pass
    sock.settimeout(0.5)


class Live:
    def __init__(self, model_path, allow=None):
        self.frames = _udp()
        self.replies = _udp()
        self.control = ControlPort("127.0.0.1:0", allow=allow)
        self.port = self.control.address[1]
        self.engine = Engine(DancerModel(model_path), MixtureSampler(seed=0), source=NoiseSource(seed=1),
                             sender=OscSender([self.frames.getsockname()]), encoder=FrameEncoder(),
                             control=self.control, sigma_temperature=SIGMA_LOW)
        self.stop = False
        self.thread = threading.Thread(target=self.engine.run, kwargs={"should_stop": lambda: self.stop}, daemon=True)
        self.thread.start()

    def send(self, address, *args):
        # python-osc client from the reply socket, so replies come back to us
        client = SimpleUDPClient("127.0.0.1", self.port)
        client._sock.close()
        client._sock = self.replies
        client.send_message(address, list(args))

    def reply(self):
        return parse_packet(self.replies.recv(65536))

    def close(self):
        self.stop = True
        self.thread.join(2)
        self.control.close()


@pytest.fixture(scope="module")
def live(random_model_path):
    lv = Live(random_model_path)
    collect(lv.frames, 0.3)  # past start-up
    yield lv
    lv.close()


def wait_for(cond, timeout=3.0):
    """Control messages queue behind whatever is in the socket (64 packets per frame are read)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.02)
    return cond()


def _variation(frames):
    poses = np.array([f["/dancer/pose"] for _, f in frames])
    return np.abs(np.diff(poses, axis=0)).mean()


STALL_S = 0.2  # one frame's listener sleeps this long: 6 deadlines missed, one overrun counted


@pytest.mark.timing  # fps over the last second of frames
def test_status_reply_reports_what_was_set(live):
    stalled = []

    def stall_once(engine, frame, pose, feats):
        if not stalled:
            stalled.append(frame)
            time.sleep(STALL_S)
    live.engine.listeners.append(stall_once)
    assert wait_for(lambda: stalled, timeout=15.0)  # the engine thread may still be starting
    time.sleep(1.2)  # the stall has left fps's one-second window
    live.engine.listeners.remove(stall_once)
    live.send("/dancer/temperature", 0.7)
    live.send("/dancer/sigma_temperature", 3e-5)
    live.send("/dancer/mode", "follow")
    time.sleep(0.15)
    live.send("/dancer/status")
    (address, tags, args), = live.reply()
    assert address == "/dancer/status" and tags == "ifsffi"
    frame, fps, mode, temp, sigma_t, overruns = args
    assert mode == "follow" and temp == pytest.approx(0.7) and sigma_t == pytest.approx(3e-5)
    assert 25 <= fps <= 35 and stalled[0] + 30 < frame <= live.engine.frame
    # the engine's own overrun count, the stall in it: at least one, and at most what it is now
    assert 1 <= overruns <= live.engine.clock.overruns, (overruns, live.engine.clock.overruns)
    live.send("/dancer/mode", "generate")
    live.send("/dancer/temperature", 1)  # an int where a float is expected is accepted
    live.send("/dancer/sigma_temperature", SIGMA_LOW)
    time.sleep(0.1)
    assert live.engine.temperature == 1.0 and live.engine.mode == "generate"


def test_higher_sigma_temperature_raises_frame_to_frame_variation(live):
    drain(live.frames)
    low = collect(live.frames, 0.7)
    live.send("/dancer/sigma_temperature", SIGMA_HIGH)
    time.sleep(0.1)
    drain(live.frames)
    high = collect(live.frames, 0.7)
    live.send("/dancer/sigma_temperature", SIGMA_LOW)
    # Low: the random model's own dynamics move ~5 cm per frame. High adds draws of sd
    # sqrt(1e-2) * sigma(~1 unit) * span(0.8 m) = 8 cm per coordinate, E|diff| ~ 9 cm: expect ~2x.
    assert _variation(high) > 1.5 * _variation(low)


@pytest.mark.timing  # frames counted in 0.5 s of wall clock
def test_pause_stops_frames_and_resume_restarts_them(live):
    live.send("/dancer/pause")
    time.sleep(0.15)
    drain(live.frames)
    assert collect(live.frames, 0.5) == []
    before = live.engine.frame
    live.send("/dancer/resume")
    frames = collect(live.frames, 0.5)
    assert 12 <= len(frames) <= 17
    # the frame index carries on where it stopped: the state was kept
    assert frames[0][1]["/dancer/frame"][0] == before


def test_reset_restores_the_prime_snapshot(live):
    n = live.engine.stats["control_resets"]
    live.send("/dancer/reset")
    time.sleep(0.15)
    assert live.engine.stats["control_resets"] == n + 1


@pytest.mark.parametrize("address,args,needle", [
    ("/dancer/temperature", [0.0], "> 0"),
    ("/dancer/temperature", [float("nan")], "finite"),
    ("/dancer/temperature", ["hot"], "number"),
    ("/dancer/sigma_temperature", [-1.0], ">= 0"),
    ("/dancer/mode", ["dance"], "follow or generate"),
    ("/dancer/features", [1.0, 2.0], "3 floats"),
    ("/dancer/pause", [1], "no arguments"),
    ("/dancer/nope", [], "unknown address"),
])
def test_malformed_control_gets_an_error_and_changes_nothing(live, address, args, needle):
    before = (live.engine.temperature, live.engine.sigma_temperature, live.engine.mode, live.engine.paused)
    time.sleep(0.06)  # stay under the error-reply rate limit
    live.send(address, *args)
    (reply_address, tags, (text,)), = live.reply()
    assert reply_address == "/dancer/error" and tags == "s" and needle in text
    assert (live.engine.temperature, live.engine.sigma_temperature, live.engine.mode, live.engine.paused) == before


@pytest.mark.timing  # frame count and gaps over 1.5 s of wall clock
def test_garbage_flood_keeps_the_rhythm(live):
    drain(live.frames)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = threading.Event()
    junk = [b"\x00garbage", b"/dancer/temperature\x00,f\x00\x00\x7f\xc0\x00\x00", b"#bundle\x00short", b"/x"]

    def blast():
        i = 0
        while not stop.is_set():
            flood.sendto(junk[i % len(junk)], ("127.0.0.1", live.port))
            i += 1
            if i % 50 == 0:
                time.sleep(0.001)

    t = threading.Thread(target=blast, daemon=True)
    errors0 = live.control.stats["errors"]
    t.start()
    frames = collect(live.frames, 1.5)
    stop.set()
    t.join()
    flood.close()
    arrivals = np.array([a for a, _ in frames])
    assert 40 <= len(frames) <= 47  # 30/s kept (1.5 s)
    assert np.diff(arrivals).max() < 0.1  # no stall of three frames
    assert live.control.stats["errors"] - errors0 > 100  # the flood really arrived
    assert live.control.stats["error_replies_dropped"] > 0  # and the replies were rate-limited
    assert live.engine.temperature == 1.0  # NaN temperature in the flood changed nothing
    # let the loop drain what the flood left in the socket buffer before the next test
    last = [-1]

    def drained():
        n, last[0] = last[0], live.control.stats["packets"]
        return n == last[0]
    wait_for(lambda: (time.sleep(0.1), drained())[1], timeout=5.0)


@pytest.mark.peers
def test_oscsend_from_liblo_tools_sets_temperature(live):
    need_program("oscsend", "liblo-tools")
    subprocess.run(["oscsend", "127.0.0.1", str(live.port), "/dancer/temperature", "f", "0.25"], check=True, timeout=5)
    assert wait_for(lambda: live.engine.temperature == pytest.approx(0.25))
    subprocess.run(["oscsend", "127.0.0.1", str(live.port), "/dancer/temperature", "i", "1"], check=True, timeout=5)
    assert wait_for(lambda: live.engine.temperature == 1.0)


def test_osc_feature_source_uses_the_newest_features(random_model_path):
    from engine.sources import OscFeatureSource
    src = OscFeatureSource()
    eng = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), source=src, sigma_temperature=SIGMA_LOW)
    port = ControlPort("127.0.0.1:0")
    client = SimpleUDPClient("127.0.0.1", port.address[1])
    client.send_message("/dancer/features", [0.1, 2.0, 3.0])
    client.send_message("/dancer/features", [0.9, 5, 6.0])  # ints accepted
    time.sleep(0.05)
    port.poll(eng)
    eng.tick(0.0)
    np.testing.assert_allclose(eng.features, [0.9, 5.0, 6.0], rtol=1e-6)
    port.close()


def test_non_loopback_needs_an_allow_list_and_others_are_dropped(random_model_path):
    with pytest.raises(UsageError, match="--allow"):
        ControlPort("0.0.0.0:0")
    with pytest.raises(UsageError):
        parse_allow("10.0.0.0/33")
    port = ControlPort("127.0.0.1:0", allow=parse_allow("10.0.0.0/8"))  # loopback not in the list
    eng = type("E", (), {"temperature": 1.0})()
    SimpleUDPClient("127.0.0.1", port.address[1]).send_message("/dancer/temperature", [0.5])
    time.sleep(0.05)
    port.poll(eng)
    assert port.stats["denied"] == 1 and eng.temperature == 1.0
    port.close()
