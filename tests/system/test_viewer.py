"""The live web viewer: a real engine (random small ONNX model, noise audio) streaming to real
WebSocket clients and to headless Chromium (Debian /usr/bin/chromium, driven by playwright)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import socket
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from engine.control import ControlPort, encode_message, parse_allow, parse_packet
from engine.errors import UsageError
from engine.loop import Engine
from engine.model import DancerModel
from engine.sampler import MixtureSampler
from engine.sources import NoiseSource
from engine.viewer import CLIENT_QUEUE_FRAMES, FRAME_FLOATS, Viewer
from peers import need_module, need_peer  # noqa: E402

CHROMIUM = shutil.which("chromium")  # Debian's package (scripts/setup.sh --dev installs it)
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
FPS = 30
RATE_TOLERANCE = 0.15  # frames per second within 15 % of 30: loaded CI machine, 2 s windows
FIRST_DRAW_MAX_MS = 1000.0  # the target, page load to first drawn frame on loopback
SIGMA = 1e-2  # small spread keeps the random model's draws in range; follow mode still moves
SHOTS = Path(os.environ.get("DANCER_VIEWER_SHOTS", "")) if os.environ.get("DANCER_VIEWER_SHOTS") else None


class Live:
    """Engine in its own thread at 30 Hz (follow mode, so the pose keeps changing), an OSC control
    port for /dancer/status, and a viewer on a free loopback port."""

    def __init__(self, model_path):
        self.control = ControlPort("127.0.0.1:0")
        self.engine = Engine(DancerModel(model_path), MixtureSampler(seed=0), source=NoiseSource(seed=1),
                             control=self.control, mode="follow", sigma_temperature=SIGMA)
        self.viewer = Viewer("127.0.0.1:0").start().attach(self.engine)
        self.stop = False
        self.thread = threading.Thread(target=self.engine.run, kwargs={"should_stop": lambda: self.stop}, daemon=True)
        self.thread.start()
        self.ws_url = f"ws://127.0.0.1:{self.viewer.address[1]}/ws"

    def osc_status(self) -> list:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
        try:
            s.sendto(encode_message("/dancer/status", []), self.control.address)
            while True:
                (address, _, args), = parse_packet(s.recv(65536))
                if address == "/dancer/status":
                    return args
        finally:
            s.close()

    def close(self):
        self.stop = True
        self.thread.join(2)
        self.viewer.close()
        self.control.close()


@pytest.fixture(scope="module")
def live(random_model_path):
    lv = Live(random_model_path)
    yield lv
    lv.close()


def connect(url, **kw):
    """A sync WebSocket client that gives up on a closing handshake quickly (dropped clients)."""
    return ws_connect(url, open_timeout=2, close_timeout=0.2, **kw)


def recv_json(ws, want_type=None, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = ws.recv(timeout=max(0.01, end - time.monotonic()))
        if isinstance(msg, str):
            data = json.loads(msg)
            if want_type is None or data.get("type") == want_type:
                return data
    raise AssertionError(f"no {want_type} message within {timeout} s")


# ----- server without a browser ------------------------------------------------------------------

def test_non_loopback_bind_needs_allow_like_the_control_port():
    with pytest.raises(UsageError, match="--allow"):
        Viewer("0.0.0.0:0")
    Viewer("0.0.0.0:0", allow=parse_allow("10.0.0.0/8"))  # constructing binds nothing


def test_bad_address_and_busy_port_are_usage_errors():
    with pytest.raises(UsageError, match="--view"):
        Viewer("no-port-here")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(UsageError, match="cannot listen"):
            Viewer(f"127.0.0.1:{s.getsockname()[1]}").start()


def test_page_is_served_self_contained_and_other_paths_are_404(live):
    base = f"http://127.0.0.1:{live.viewer.address[1]}"
    with urllib.request.urlopen(base + "/", timeout=2) as r:
        assert r.status == 200 and r.headers["Content-Type"].startswith("text/html")
        page = r.read().decode()
    assert "<canvas" in page and "/ws" in page
    for needle in ('src="http', "src='http", 'href="http', "@import", "//cdn"):
        assert needle not in page, f"the page must fetch nothing from outside ({needle})"
    with pytest.raises(urllib.error.HTTPError) as exc:
        urllib.request.urlopen(base + "/nope", timeout=2)
    assert exc.value.code == 404


def test_no_client_means_no_work(random_model_path):
    engine = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), mode="follow")
    viewer = Viewer("127.0.0.1:0").start().attach(engine)
    try:
        for k in range(10):
            engine.tick(k / FPS)
        assert engine.frame == 10
        assert viewer.stats["frames"] == 0 and len(viewer._pending) == 0  # nothing encoded or queued
    finally:
        viewer.close()


@pytest.mark.timing  # frames counted in 1 s of wall clock
def test_frames_stream_in_order_to_several_clients(live):
    with contextlib.ExitStack() as stack:
        clients = [stack.enter_context(connect(live.ws_url)) for _ in range(3)]
        hellos = [recv_json(ws, "hello") for ws in clients]
        assert all(len(h["joints"]) == 22 and len(h["bones"]) == 21 for h in hellos)
        indices = [[] for _ in clients]
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            for ws, got in zip(clients, indices):
                try:
                    msg = ws.recv(timeout=0.05)
                except TimeoutError:
                    continue
                if isinstance(msg, bytes):
                    f = np.frombuffer(msg, "<f8")
                    assert f.shape == (FRAME_FLOATS,) and np.isfinite(f).all()
                    got.append(int(f[0]))
    for got in indices:
        assert len(got) >= 0.7 * FPS, f"only {len(got)} frames in 1 s"
        assert np.all(np.diff(got) == 1), "frames must arrive in order, none lost"


def test_slow_client_is_dropped_and_dead_client_removed_while_others_keep_up(random_model_path):
    engine = Engine(DancerModel(random_model_path), MixtureSampler(seed=0), mode="follow", sigma_temperature=SIGMA)
    viewer = Viewer("127.0.0.1:0").start().attach(engine)
    url = f"ws://127.0.0.1:{viewer.address[1]}/ws"
    got, stop = [], threading.Event()
    with contextlib.ExitStack() as stack:
        stack.callback(viewer.close)
        slow_sock = socket.socket()
        slow_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fills fast; it never reads
        slow_sock.connect(viewer.address)
        stack.enter_context(connect(url, sock=slow_sock))
        dead = stack.enter_context(connect(url))
        fast = stack.enter_context(connect(url))

        def read_fast():
            while not stop.is_set():
                try:
                    msg = fast.recv(timeout=0.1)
                except TimeoutError:
                    continue
                except Exception:
                    return
                if isinstance(msg, bytes):
                    got.append(int(np.frombuffer(msg, "<f8")[0]))

        reader = threading.Thread(target=read_fast, daemon=True)
        reader.start()
        stack.callback(reader.join, 1)
        stack.callback(stop.set)
        deadline = time.monotonic() + 5
        while viewer.stats["clients"] < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        dead.socket.shutdown(socket.SHUT_RDWR)  # gone without a closing handshake
        # frames faster than real time (300 Hz), so the slow client's bounded buffers fill in ~1 s
        n = 0
        while viewer.stats["dropped_slow"] == 0 and time.monotonic() < deadline + 10:
            engine.tick(n / FPS)
            viewer.poll(engine)  # what Engine.run does between frames: hands the frame over
            n += 1
            time.sleep(1 / 300)
        assert viewer.stats["dropped_slow"] == 1, viewer.stats
        for _ in range(CLIENT_QUEUE_FRAMES):
            engine.tick(n / FPS)
            viewer.poll(engine)  # what Engine.run does between frames: hands the frame over
            n += 1
            time.sleep(1 / 300)
        time.sleep(0.3)
        assert viewer.stats["clients"] == 1, viewer.stats  # only the fast one is left
        assert len(got) >= n - 2 and np.all(np.diff(got) == 1), "the fast client lost frames"


def test_cross_origin_websocket_is_refused(live):
    with pytest.raises(InvalidStatus) as exc:
        connect(live.ws_url, origin="http://evil.example")
    assert exc.value.response.status_code == 403


def test_control_messages_use_the_osc_checks_and_handlers(live):
    engine = live.engine
    with connect(live.ws_url) as ws:
        recv_json(ws, "hello")
        for bad, text in [({"address": "/dancer/temperature", "args": [-1]}, "> 0"),
                          ({"address": "/dancer/temperature", "args": ["hot"]}, "number"),
                          ({"address": "/dancer/mode", "args": ["sleep"]}, "follow or generate"),
                          ({"address": "/dancer/nope", "args": []}, "unknown address")]:
            before = engine.temperature, engine.mode
            ws.send(json.dumps(bad))
            reply = recv_json(ws, "reply")
            assert reply["address"] == "/dancer/error" and text in reply["args"][0], reply
            assert (engine.temperature, engine.mode) == before
        ws.send("{not json")
        assert "bad control message" in recv_json(ws, "reply")["args"][0]
        ws.send(json.dumps({"address": "/dancer/sigma_temperature", "args": [0.005]}))
        state = recv_json(ws, "state")
        assert state["sigma_temperature"] == 0.005 and engine.sigma_temperature == 0.005
        ws.send(json.dumps({"address": "/dancer/status", "args": []}))
        reply = recv_json(ws, "reply")
        assert reply["address"] == "/dancer/status" and reply["args"][2] == "follow"
        assert reply["args"][4] == 0.005
        ws.send(json.dumps({"address": "/dancer/sigma_temperature", "args": [SIGMA]}))
        recv_json(ws, "state")


# ----- headless Chromium -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def browser():
    need_peer("Chromium (chromium on PATH)", CHROMIUM is not None, "apt-get install chromium")
    sync_api = need_module("playwright.sync_api", "pip install 'dancer[dev]'")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture()
def page(browser, live):
    pg = browser.new_page(viewport={"width": 1000, "height": 640})
    pg.errors = []
    pg.on("console", lambda m: pg.errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    pg.on("pageerror", lambda e: pg.errors.append(f"page error: {e}"))
    pg.goto(f"http://127.0.0.1:{live.viewer.address[1]}/")
    yield pg
    pg.close()


def canvas_pixels(pg, name=None) -> np.ndarray:
    from PIL import Image
    png = pg.locator("#scene").screenshot()
    if SHOTS is not None and name:
        SHOTS.mkdir(parents=True, exist_ok=True)
        (SHOTS / f"{name}.png").write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def changed_pixels(a, b) -> int:
    return int((np.abs(a - b).max(axis=2) > 24).sum())


@pytest.mark.timing
def test_page_loads_clean_draws_within_a_second_and_gets_30_frames_per_second(page):
    page.wait_for_function("window.dancerViewer && window.dancerViewer.firstDrawMs !== null", timeout=3000)
    first_draw_ms = page.evaluate("window.dancerViewer.firstDrawMs")  # ms since navigation start
    assert first_draw_ms <= FIRST_DRAW_MAX_MS
    start = page.evaluate("[window.dancerViewer.frames, window.dancerViewer.lastIndex, performance.now()]")
    page.wait_for_timeout(2000)
    end = page.evaluate("[window.dancerViewer.frames, window.dancerViewer.lastIndex, performance.now()]")
    rate = (end[0] - start[0]) / ((end[2] - start[2]) / 1000)
    assert abs(rate - FPS) <= RATE_TOLERANCE * FPS, f"{rate:.1f} frames/s"
    assert end[0] - start[0] == end[1] - start[1], "frames lost on the way to the page"
    assert page.locator("#s-mode").inner_text() == "follow"
    if SHOTS is not None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "viewer_page.png"))
    assert float(page.locator("#s-fps").inner_text()) > 0
    assert page.errors == []


def test_drawn_figure_moves_between_screenshots(page):
    page.wait_for_function("window.dancerViewer.draws > 2", timeout=3000)
    a = canvas_pixels(page, "viewer_a")
    page.wait_for_timeout(500)
    b = canvas_pixels(page, "viewer_b")
    background = np.array([0x14, 0x16, 0x1A])
    drawn = int((np.abs(a - background).max(axis=2) > 24).sum())
    assert drawn > 2000, f"only {drawn} pixels differ from the background: no figure drawn"
    assert changed_pixels(a, b) > 200, "the figure did not move in 0.5 s"
    assert page.errors == []


def test_temperature_slider_changes_the_engine_temperature_seen_over_osc(page, live):
    page.wait_for_function("window.dancerViewer.connected && window.dancerViewer.frames > 0", timeout=3000)
    try:
        page.locator("#temperature").fill("0.5")
        deadline = time.monotonic() + 2
        while live.osc_status()[3] != pytest.approx(0.5) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert live.osc_status()[3] == pytest.approx(0.5)
        page.wait_for_function("document.getElementById('s-temp').textContent === '0.50'", timeout=2000)
    finally:
        live.engine.temperature = 1.0
    assert page.errors == []


def test_pause_button_stops_frames_and_mouse_drag_orbits_the_camera(page, live):
    page.wait_for_function("window.dancerViewer.frames > 2", timeout=3000)
    try:
        page.locator("#pause").click()
        page.wait_for_function("document.getElementById('pause').textContent === 'resume'", timeout=2000)
        assert live.engine.paused
        n = page.evaluate("window.dancerViewer.frames")
        page.wait_for_timeout(300)
        assert page.evaluate("window.dancerViewer.frames") - n <= 1  # one may have been in flight
        a = canvas_pixels(page, "viewer_paused")
        box = page.locator("#scene").bounding_box()
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 150, y + 40, steps=5)
        page.mouse.up()
        page.wait_for_timeout(100)
        b = canvas_pixels(page, "viewer_orbited")
        assert changed_pixels(a, b) > 500, "dragging did not move the camera"
        page.locator("#pause").click()
        page.wait_for_function("document.getElementById('pause').textContent === 'pause'", timeout=2000)
        deadline = time.monotonic() + 2
        while live.engine.paused and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not live.engine.paused
        page.wait_for_function(f"window.dancerViewer.frames > {n + 3}", timeout=2000)  # frames flow again
    finally:
        live.engine.paused = False
    assert page.errors == []


# ----- the command line --------------------------------------------------------------------------

@pytest.mark.slow
def test_run_view_serves_frames_and_non_loopback_view_needs_allow(random_model_path):
    import subprocess
    import sys

    from engine.cli import main as cli_main
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        common = ["run", "--model", str(random_model_path), "--osc-out", f"127.0.0.1:{sink.getsockname()[1]}",
                  "--osc-in", "127.0.0.1:0"]
        assert cli_main(common + ["--seconds", "1", "--view", "0.0.0.0:0"]) == 2
        proc = subprocess.Popen([sys.executable, "-m", "engine.cli"] + common + ["--seconds", "4", "--view", "127.0.0.1:0"],
                                stderr=subprocess.PIPE, text=True)
        try:
            url = None
            for line in proc.stderr:
                if line.startswith("event=view url="):
                    url = line.split("url=", 1)[1].strip()
                    break
            assert url and url.startswith("http://127.0.0.1:")
            with connect(url.replace("http://", "ws://") + "ws") as ws:
                assert recv_json(ws, "hello")["joints"][0] == "head"
                frame = next(m for m in iter(lambda: ws.recv(timeout=3), None) if isinstance(m, bytes))
                assert np.frombuffer(frame, "<f8").shape == (FRAME_FLOATS,)
            proc.stderr.read()
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()


# ----- Host header (DNS rebinding), the beat, a finite frame rate ---------------------------------

def raw_request(port: int, host: str | None, path: str = "/", origin: str | None = None, upgrade: bool = False) -> str:
    """One HTTP/1.1 request over a raw socket with exactly these headers -> the status line."""
    lines = [f"GET {path} HTTP/1.1"]
    if host is not None:
        lines.append(f"Host: {host}")
    if origin is not None:
        lines.append(f"Origin: {origin}")
    if upgrade:
        lines += ["Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
                  "Sec-WebSocket-Version: 13"]
    with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        data = b""
        while b"\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    return data.split(b"\r\n", 1)[0].decode()


def test_forged_host_is_refused_dns_rebinding(live):
    """A page at evil.test whose name re-binds to 127.0.0.1 is same-origin with itself: its Host
    header is the only thing that gives it away."""
    port = live.viewer.address[1]
    evil = f"evil.test:{port}"
    assert " 403 " in raw_request(port, evil, "/ws", origin=f"http://{evil}", upgrade=True)
    assert " 403 " in raw_request(port, evil, "/")
    assert " 403 " in raw_request(port, f"127.0.0.1:{port + 1 if port < 65535 else 1}", "/")  # another port
    assert " 403 " in raw_request(port, None, "/")  # no Host at all
    for good in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}"):
        assert " 200 " in raw_request(port, good, "/"), good
    assert " 101 " in raw_request(port, f"localhost:{port}", "/ws", origin=f"http://localhost:{port}", upgrade=True)
    assert live.viewer.host_allowed(f"127.0.0.1:{port}") and not live.viewer.host_allowed(f"127.0.0.1.evil.test:{port}")


def test_allow_listed_addresses_and_the_view_name_are_accepted_hosts():
    v = Viewer("127.0.0.1:0", allow=parse_allow("127.0.0.0/8,192.168.1.0/24")).start()
    try:
        port = v.address[1]
        assert v.host_allowed(f"192.168.1.20:{port}") and not v.host_allowed(f"192.168.2.20:{port}")
        assert not v.host_allowed(f"dancer.local:{port}")
    finally:
        v.close()
    v = Viewer("localhost:0").start()
    try:
        assert v.host_allowed(f"localhost:{v.address[1]}")
    finally:
        v.close()


@pytest.fixture(scope="module")
def beat_live(tmp_path_factory):
    """An engine with a random 5-feature (beat) model dancing to a looped 120 BPM click track."""
    from engine.audio_io import write_wav
    from engine.sources import FileSource
    from export.onnx.export import export_checkpoint, random_checkpoint

    folder = tmp_path_factory.mktemp("beat_view")
    path = folder / "beat.onnx"
    export_checkpoint(random_checkpoint(seed=1, beat=True), path, parity_steps=5)
    t = np.arange(8 * 44_100) / 44_100
    write_wav(folder / "clicks.wav", np.where((t % 0.5) < 0.005, 0.5 * np.sin(2 * np.pi * 2000 * t), 0.0), 44_100)
    engine = Engine(DancerModel(path), MixtureSampler(seed=0), source=FileSource(str(folder / "clicks.wav"), loop=True),
                    mode="follow", sigma_temperature=SIGMA)
    viewer = Viewer("127.0.0.1:0").start().attach(engine)
    state = {"stop": False}
    thread = threading.Thread(target=engine.run, kwargs={"should_stop": lambda: state["stop"]}, daemon=True)
    thread.start()
    yield engine, viewer
    state["stop"] = True
    thread.join(2)
    viewer.close()


@pytest.mark.slow
def test_view_shows_every_model_feature_and_a_pulse_on_each_beat(browser, beat_live):
    engine, viewer = beat_live
    with connect(f"ws://127.0.0.1:{viewer.address[1]}/ws") as ws:
        hello = recv_json(ws, "hello")
        assert hello["features"] == ["pulse_clarity", "flux_low", "flux_high", "beat_sin", "beat_cos"]
        frame = next(m for m in iter(lambda: ws.recv(timeout=3), None) if isinstance(m, bytes))
        f = np.frombuffer(frame, "<f8")
        assert f.shape == (hello["frame_floats"],) == (11 + 5 + 66,) and np.isfinite(f).all()
    pg = browser.new_page(viewport={"width": 1000, "height": 640})
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        pg.goto(f"http://127.0.0.1:{viewer.address[1]}/")
        assert pg.locator("#features .feat").count() == 5 or pg.wait_for_function(
            "document.querySelectorAll('#features .feat').length === 5", timeout=3000)
        # the tracker locks within a few seconds of the looped clicks; then a pulse per beat (0.5 s)
        pg.wait_for_function("window.dancerViewer.beats >= 4", timeout=15000)
        b0, t0 = pg.evaluate("[window.dancerViewer.beats, performance.now()]")
        pg.wait_for_timeout(3000)
        b1, t1 = pg.evaluate("[window.dancerViewer.beats, performance.now()]")
        rate = (b1 - b0) / ((t1 - t0) / 1000)
        assert 1.5 <= rate <= 2.5, f"{rate:.2f} beats/s for 120 BPM"
        bpm = float(pg.locator("#s-bpm").inner_text().split()[0])
        assert bpm == pytest.approx(120.0, rel=0.02)
        assert pg.locator("#fv-3").inner_text() not in ("–", "")
    finally:
        pg.close()
    assert errors == []


def test_frame_rate_readout_stays_finite_when_frames_arrive_in_a_burst(page):
    page.wait_for_function("window.dancerViewer.frames > 3", timeout=3000)
    # a burst: every arrival at the same instant (headless Chromium's virtual time), or too close
    assert page.evaluate("window.dancerViewer.rate([5, 5, 5, 5])") == "–"
    assert page.evaluate("window.dancerViewer.rate([0, 1, 2])") == "–"
    assert page.evaluate("window.dancerViewer.rate([])") == "–"
    assert float(page.evaluate("window.dancerViewer.rate(Array.from({length: 31}, (_, i) => 1000 * i / 30))")) == 30.0
    page.evaluate("window.dancerViewer.arrivals = Array(31).fill(performance.now())")
    page.wait_for_timeout(200)
    for sel in ("#s-rx", "#s-fps"):
        text = page.locator(sel).inner_text()
        assert "Infinity" not in text and "NaN" not in text, (sel, text)
    assert page.errors == []
