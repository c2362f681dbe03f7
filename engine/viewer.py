"""The live web viewer: one small page and a WebSocket stream of every emitted frame.

`Viewer(listen, allow).start()` serves, from its own thread and asyncio loop (websockets),
`GET /` -> engine/web/index.html and `/ws` -> the frame stream and the control channel. The
engine's frame thread never waits on it:

- `on_frame(engine, index, pose, features)` (an Engine listener, called once per emitted frame)
  returns at once when no client is connected; otherwise it encodes the frame once (FRAME_FLOATS
  float64, below) and appends it to a bounded deque. `poll(engine)` (an Engine poller, run
  between frames) wakes the asyncio loop if frames are waiting and no wake-up is pending, so the
  sends happen in the frame's idle time, never inside its compute. The loop copies each frame
  into every client's bounded queue; a client whose queue is full (it fell CLIENT_QUEUE_FRAMES
  behind) or whose socket fails is dropped.
- Control messages from the page, JSON `{"address": "/dancer/temperature", "args": [0.8]}`, go
  into a bounded thread-safe deque; `poll(engine)` (where ControlPort.poll runs) applies them through engine.control's CONTROL_TABLE, the same checks
  and handlers as OSC control. Errors come back as `{"type": "reply", "address":
  "/dancer/error", "args": [text]}`, `/dancer/status` as `{"type": "reply", "address":
  "/dancer/status", "args": [frame, fps, mode, temperature, sigma_temperature, overruns]}`, and
  after every accepted change all clients get `{"type": "state", ...}`.

Binary frame message, little-endian float64, HEADER_FLOATS + F + 66 values (F the model's feature
count, in the hello message's `features`; FRAME_FLOATS = 80 for a 3-feature model):
  [0] frame index, [1] engine fps, [2] step ms of the previous frame, [3] temperature,
  [4] sigma_temperature, [5] overruns, [6] paused (0/1), [7] mode (0 follow, 1 generate),
  [8] beat tempo (BPM), [9] beat phase (rad, 0 on a beat), [10] beat confidence (0..1) of the
  feature stream's beat tracker (0, -1, 0 when it does not run: the model hears no beat),
  [11:11+F] raw features, then the pose, metres, Z up, joint order of the contract.

Access: bound to 127.0.0.1 unless told; a non-loopback bind needs `allow` (the OSC control
port's rule, engine.control.parse_allow); connections from outside the allow-list get 403, and a
WebSocket whose Origin is not this server's own page gets 403 (no cross-site control). Every
request's Host header must name this server (DNS rebinding: a page whose name re-binds to
127.0.0.1 is same-origin with itself, so the Origin check alone lets it in): the bound address,
localhost, 127.0.0.1, [::1], the name given in --view, or an address inside the allow-list,
with this server's port; anything else gets 403.
"""

from __future__ import annotations

import asyncio
import collections
import ipaddress
import json
import logging
import socket
import threading
from pathlib import Path

import numpy as np

from engine.contract import ADDR_ERROR, DEFAULT_VIEW, FEATURE_NAMES, MODES, OSC_PREFIX, POSE_DIM
from engine.errors import UsageError

WEB_DIR = Path(__file__).resolve().parent / "web"
WS_PATH = "/ws"
HEADER_FLOATS = 11  # 8 engine values + the beat's tempo, phase, confidence
FRAME_FLOATS = HEADER_FLOATS + len(FEATURE_NAMES) + POSE_DIM  # for a 3-feature model: header, features, pose
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")  # Host names always accepted (with our port)
PENDING_FRAMES = 8  # frames handed over but not yet fanned out (the loop keeps up in practice)
CLIENT_QUEUE_FRAMES = 60  # 2 s of frames: a client this far behind is dropped
MAX_CLIENTS = 32
# Kernel send buffer per client. Fixed, not autotuned (up to megabytes), so a client that stops
# reading is found within seconds: ~2x this (the kernel doubles it) + WRITE_LIMIT_BYTES +
# CLIENT_QUEUE_FRAMES frames, about 6 s of frames at 30 Hz.
SEND_BUFFER_BYTES = 32 * 1024
WRITE_LIMIT_BYTES = 16 * 1024  # websockets' own buffer before send() waits
CONTROL_QUEUE = 256  # control messages waiting for the frame thread; the oldest are dropped
CONTROL_PER_TICK = 16  # applied per frame at most, so a flood costs a bounded slice of a frame
MAX_MESSAGE_BYTES = 4096  # a control message is a few dozen bytes
START_TIMEOUT_S = 5.0
CLOSE_TIMEOUT_S = 0.5  # closing handshake wait per client, so stopping stays well under a second
MODE_CODES = {mode: float(code) for code, mode in enumerate(MODES)}  # follow 0, generate 1

log = logging.getLogger("dancer.viewer")


def _host_ip(listen: str) -> tuple[str, int]:
    from engine.osc_out import parse_hostport
    host, port = parse_hostport(listen, "--view", allow_zero=True)
    try:
        return socket.gethostbyname(host), port
    except OSError:
        raise UsageError(f"--view {listen}: unknown host {host!r}") from None


class _Client:
    def __init__(self, ws):
        self.ws = ws
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=CLIENT_QUEUE_FRAMES)
        self.dropped = False


class Viewer:
    """listen 'HOST:PORT' (port 0: any free one); allow: list of ip_network or None.

    After start(): .address (host, port), .url; .stats counters. close() stops within ~1 s.
    """

    def __init__(self, listen: str = DEFAULT_VIEW, allow: list | None = None):
        self.listen = listen
        ip, self.port = _host_ip(listen)
        self.host = ip
        self.listen_name = listen.rsplit(":", 1)[0].strip("[]").lower()  # the name given in --view
        self.allow = list(allow or [])
        if not ipaddress.ip_address(ip).is_loopback and not self.allow:
            raise UsageError(f"--view {listen}: a non-loopback address needs --allow CIDR[,CIDR]")
        if not self.allow:
            self.allow = [ipaddress.ip_network("127.0.0.0/8")]
        self.page = (WEB_DIR / "index.html").read_bytes()
        self.address: tuple[str, int] | None = None
        self.stats = {"clients": 0, "connected": 0, "dropped_slow": 0, "dropped_error": 0, "denied": 0,
                      "frames": 0, "control": 0, "control_dropped": 0}
        self._clients: list[_Client] = []  # mutated only on the asyncio thread; read (len) anywhere
        self._pending: collections.deque = collections.deque(maxlen=PENDING_FRAMES)
        self._wake_pending = False
        self._control: collections.deque = collections.deque(maxlen=CONTROL_QUEUE)
        self._buf = np.zeros(FRAME_FLOATS, "<f8")  # resized to the model's feature count on the first frame
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._engine = None  # read from the asyncio thread only for the hello message

    # ----- life cycle (any thread) ------------------------------------------------------------

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}/"

    def start(self) -> "Viewer":
        self._thread = threading.Thread(target=self._run, name="dancer-viewer", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise UsageError(f"--view {self.listen}: the viewer did not start")
        if self._error is not None:
            exc = self._error
            reason = getattr(exc, "strerror", None) or str(exc)
            raise UsageError(f"--view {self.listen}: cannot listen ({reason})")
        return self

    def attach(self, engine) -> "Viewer":
        """Hook into an Engine: frames out (listeners), control in (pollers)."""
        self._engine = engine
        engine.listeners.append(self.on_frame)
        engine.pollers.append(self.poll)
        return self

    def close(self) -> None:
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None and thread.is_alive():
            try:
                loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass  # loop already closed
            thread.join(2 * CLOSE_TIMEOUT_S + 0.5)

    # ----- the frame thread -------------------------------------------------------------------

    def on_frame(self, engine, index: int, pose, features) -> None:
        """Engine listener: pose (66,) metres, features (F,) raw (the model's). Never blocks."""
        if not self._clients:
            return
        n_feat = len(features)
        if self._buf.shape[0] != HEADER_FLOATS + n_feat + POSE_DIM:
            self._buf = np.zeros(HEADER_FLOATS + n_feat + POSE_DIM, "<f8")
        buf = self._buf
        n = engine.frame
        buf[0] = index
        buf[1] = engine.fps()
        buf[2] = engine.step_ms[(n - 1) % len(engine.step_ms)] if n else 0.0
        buf[3] = engine.temperature
        buf[4] = engine.sigma_temperature
        buf[5] = engine.clock.overruns
        buf[6] = 1.0 if engine.paused else 0.0
        buf[7] = MODE_CODES.get(engine.mode, -1.0)
        beat = engine.beat_now()
        buf[8:11] = beat if beat is not None else (0.0, -1.0, 0.0)
        buf[HEADER_FLOATS:HEADER_FLOATS + n_feat] = features
        buf[HEADER_FLOATS + n_feat:] = pose
        self._pending.append(buf.tobytes())
        self.stats["frames"] += 1
        # No wake-up here: waking the loop is a syscall that drops the GIL, and the asyncio
        # thread would then run its sends inside this frame's compute. poll() wakes it instead,
        # after the frame is out, so the fan-out runs in the frame's idle time.

    def poll(self, engine, max_messages: int = CONTROL_PER_TICK) -> int:
        """Engine poller, between frames: hand the frames over to the asyncio thread, then apply
        up to max_messages queued page controls; returns how many controls."""
        if self._pending and not self._wake_pending:
            self._wake_pending = True
            try:
                self._loop.call_soon_threadsafe(self._fan_out)
            except RuntimeError:
                pass  # the loop is closing
        n = 0
        changed = False
        while n < max_messages and self._control:
            client, address, args = self._control.popleft()
            n += 1
            self.stats["control"] += 1
            reply, did_change = viewer_command(engine, address, args)
            changed |= did_change
            if reply is not None:
                self._send_text(client, json.dumps({"type": "reply", "address": reply[0], "args": reply[1]}))
        if changed:
            self._send_text(None, json.dumps(state_message(engine)))
        return n

    def _send_text(self, client, text: str) -> None:
        try:
            self._loop.call_soon_threadsafe(self._queue_text, client, text)
        except RuntimeError:
            pass

    # ----- the asyncio thread -----------------------------------------------------------------

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to start() or logged
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                log.exception("viewer thread failed")

    async def _main(self) -> None:
        from websockets.asyncio.server import serve
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            server = await serve(self._handler, self.host, self.port, process_request=self._process_request,
                                 compression=None, max_size=MAX_MESSAGE_BYTES, close_timeout=CLOSE_TIMEOUT_S,
                                 write_limit=WRITE_LIMIT_BYTES,
                                 logger=log, reuse_address=True)
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self.address = server.sockets[0].getsockname()[:2]
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            server.close()
            try:
                await asyncio.wait_for(server.wait_closed(), 2 * CLOSE_TIMEOUT_S)
            except asyncio.TimeoutError:
                pass

    def _allowed(self, remote) -> bool:
        try:
            ip = ipaddress.ip_address(remote[0])
        except (TypeError, ValueError, IndexError):
            return False
        return any(ip in net for net in self.allow)

    def host_allowed(self, host: str | None) -> bool:
        """A request's Host header names this server: loopback names, the bound address, the --view
        name or an allow-listed address, with this server's port (DNS rebinding defence)."""
        if not host or self.address is None:
            return False
        host = host.strip().lower()
        if host.startswith("["):  # [v6]:port
            name, _, rest = host[1:].partition("]")
            port = rest[1:] if rest.startswith(":") else ""
        else:
            name, _, port = host.rpartition(":") if ":" in host else (host, "", "")
        if port != str(self.address[1]):
            return False
        if name in LOOPBACK_NAMES or name == self.address[0] or name == self.listen_name:
            return True
        try:
            ip = ipaddress.ip_address(name)
        except ValueError:
            return False
        return any(ip in net for net in self.allow)

    def _process_request(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        def respond(code, reason, body=b"", content_type="text/plain; charset=utf-8"):
            headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(body))),
                               ("Cache-Control", "no-store"), ("Connection", "close")])
            return Response(code, reason, headers, body)

        if not self._allowed(connection.remote_address):
            self.stats["denied"] += 1
            return respond(403, "Forbidden", b"not in the --allow list\n")
        if not self.host_allowed(request.headers.get("Host")):
            self.stats["denied"] += 1
            return respond(403, "Forbidden", b"unknown Host: this viewer answers to its own address only\n")
        path = request.path.split("?", 1)[0]
        if path == WS_PATH:
            origin = request.headers.get("Origin")
            host = request.headers.get("Host")
            if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
                self.stats["denied"] += 1
                return respond(403, "Forbidden", b"cross-origin viewer connections are refused\n")
            if len(self._clients) >= MAX_CLIENTS:
                return respond(503, "Service Unavailable", b"too many viewers\n")
            return None  # go on with the WebSocket handshake
        if path in ("/", "/index.html"):
            return respond(200, "OK", self.page, "text/html; charset=utf-8")
        if path == "/favicon.ico":
            return respond(204, "No Content")
        return respond(404, "Not Found", b"not found\n")

    def _fan_out(self) -> None:
        self._wake_pending = False  # before draining: a frame appended from now on wakes us again
        pending = self._pending
        while pending:
            message = pending.popleft()
            for client in self._clients:
                if client.dropped:
                    continue
                try:
                    client.queue.put_nowait(message)
                except asyncio.QueueFull:
                    self._drop(client, slow=True)

    def _queue_text(self, client, text: str) -> None:
        for c in self._clients if client is None else [client]:
            if c.dropped:
                continue
            try:
                c.queue.put_nowait(text)
            except asyncio.QueueFull:
                self._drop(c, slow=True)

    def _drop(self, client: _Client, slow: bool) -> None:
        if client.dropped:
            return
        client.dropped = True
        self.stats["dropped_slow" if slow else "dropped_error"] += 1
        if client in self._clients:
            self._clients = [c for c in self._clients if c is not client]  # readers see a whole list
            self.stats["clients"] = len(self._clients)
        # abort without a closing handshake: a slow client would make us wait for it
        transport = getattr(client.ws, "transport", None)
        if transport is not None:
            transport.abort()

    async def _handler(self, ws) -> None:
        client = _Client(ws)
        sock = ws.transport.get_extra_info("socket") if ws.transport is not None else None
        if sock is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        hello = hello_message(self._engine)
        if self._engine is not None:
            hello["state"] = state_message(self._engine)
        await ws.send(json.dumps(hello))
        self._clients = self._clients + [client]
        self.stats["clients"] = len(self._clients)
        self.stats["connected"] += 1
        sender = asyncio.create_task(self._sender(client))
        try:
            async for message in ws:
                self._receive(client, message)
        except Exception:  # noqa: BLE001 - a broken client is dropped, nothing else
            pass
        finally:
            sender.cancel()
            if client in self._clients:
                self._clients = [c for c in self._clients if c is not client]
                self.stats["clients"] = len(self._clients)

    async def _sender(self, client: _Client) -> None:
        try:
            while True:
                await client.ws.send(await client.queue.get())
        except asyncio.CancelledError:
            raise
        except Exception:  # noqa: BLE001 - closed or broken socket
            self._drop(client, slow=False)

    def _receive(self, client: _Client, message) -> None:
        try:
            if isinstance(message, bytes):
                raise ValueError("control messages are JSON text")
            data = json.loads(message)
            if not isinstance(data, dict) or not isinstance(data.get("address"), str):
                raise ValueError('expected {"address": "/dancer/...", "args": [...]}')
            args = data.get("args", [])
            if not isinstance(args, list):
                raise ValueError("args must be a list")
        except ValueError as exc:
            self._queue_text(client, json.dumps({"type": "reply", "address": OSC_PREFIX + ADDR_ERROR,
                                                 "args": [f"bad control message: {exc}"[:200]]}))
            return
        if len(self._control) == self._control.maxlen:
            self.stats["control_dropped"] += 1
        self._control.append((client, data["address"], args))


# ----- pure helpers ---------------------------------------------------------------------------

def viewer_command(engine, address: str, args: list) -> tuple[tuple[str, list] | None, bool]:
    """One control message from the page through engine.control.handle_message (the OSC port's
    checks and handlers) -> (reply (address, args) or None, whether the engine changed)."""
    from engine.control import handle_message
    reply = handle_message(engine, address, args, OSC_PREFIX)
    if reply is None:
        return None, True
    if reply[0] == OSC_PREFIX + ADDR_ERROR:
        reply = (reply[0], [reply[1][0][:200]])
    return reply, False


def state_message(engine) -> dict:
    return {"type": "state", "frame": int(engine.frame), "mode": engine.mode, "paused": bool(engine.paused),
            "temperature": float(engine.temperature), "sigma_temperature": float(engine.sigma_temperature)}


def hello_message(engine=None) -> dict:
    """The page's first message: skeleton, the model's feature names, the frame layout."""
    from engine.skeleton import BONES, JOINTS
    model = getattr(engine, "model", None)
    names = list(getattr(model, "features", None) or FEATURE_NAMES)
    return {"type": "hello", "joints": list(JOINTS), "bones": [list(map(int, b)) for b in BONES],
            "features": names, "frame_floats": HEADER_FLOATS + len(names) + POSE_DIM, "header_floats": HEADER_FLOATS,
            "modes": list(MODE_CODES)}
