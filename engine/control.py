"""The control surface: one table of OSC addresses, each with its argument check and handler.

The loop calls `ControlPort.poll(engine)` between frames: the socket is non-blocking and at most
`MAX_PACKETS_PER_TICK` datagrams are read per frame, so a flood on the control port costs a
bounded slice of each frame and never delays one (the kernel drops the excess). No thread, so no
GIL contention with the frame step (docs/performance-notes.md).

| address                     | arguments             | effect                                  |
|-----------------------------|-----------------------|-----------------------------------------|
| /dancer/temperature         | f > 0 (i accepted)    | mixture-weight temperature              |
| /dancer/sigma_temperature   | f >= 0 (i accepted)   | spread temperature                      |
| /dancer/pause, /resume      | none                  | stop / restart emitting, state kept     |
| /dancer/reset               | none                  | LSTM state back to the prime snapshot   |
| /dancer/mode                | s follow|generate     |                                         |
| /dancer/features            | F f finite (model's)  | features used when the source is `osc`  |
| /dancer/prime               | i >= 0 (integral f ok) | switch to prime i of `--primes DIR`     |
| /dancer/status              | none                  | reply /dancer/status i f s f f i:       |
|                             |                       | frame, fps, mode, temperature,          |
|                             |                       | sigma_temperature, overruns             |

Anything malformed (unparseable packet, wrong type tags or count, NaN/Inf, out of range,
unknown address) gets `/dancer/error s` naming the problem, sent to the sender's address, and
changes nothing. Error replies are rate-limited to `ERROR_REPLIES_PER_S`.
"""

from __future__ import annotations

import ipaddress
import math
import socket
import struct
import time
from typing import Callable

from engine.contract import ADDR_ERROR, ADDR_STATUS, DEFAULT_OSC_IN, MODES, OSC_PREFIX
from engine.errors import UsageError
from engine.osc_out import encode_message, parse_hostport

MAX_PACKETS_PER_TICK = 64
ERROR_REPLIES_PER_S = 20.0
MAX_PACKET_BYTES = 65_536


class OscParseError(ValueError):
    """The packet is not valid OSC."""


# ---------------------------------------------------------------------------------------------
# Decoding (python-osc's parser raises on too many cases and is slow; this one is small)

def _read_string(data: bytes, pos: int) -> tuple[str, int]:
    end = data.find(b"\x00", pos)
    if end < 0:
        raise OscParseError("unterminated OSC string")
    try:
        text = data[pos:end].decode("ascii")
    except UnicodeDecodeError:
        raise OscParseError("non-ASCII OSC string") from None
    return text, (end + 4) & ~3


def parse_message(data: bytes) -> tuple[str, str, list]:
    """Bytes of one OSC message -> (address, type tags without ',', arguments)."""
    address, pos = _read_string(data, 0)
    if not address.startswith("/"):
        raise OscParseError(f"address {address!r} does not start with /")
    if pos >= len(data):
        return address, "", []  # very old senders omit the type tag string
    tags, pos = _read_string(data, pos)
    if not tags.startswith(","):
        raise OscParseError("missing type tag string")
    tags = tags[1:]
    args: list = []
    for tag in tags:
        if tag in "if":
            if pos + 4 > len(data):
                raise OscParseError("truncated argument")
            args.append(struct.unpack_from(">i" if tag == "i" else ">f", data, pos)[0])
            pos += 4
        elif tag in "hdt":
            if pos + 8 > len(data):
                raise OscParseError("truncated argument")
            args.append(struct.unpack_from({"h": ">q", "d": ">d", "t": ">Q"}[tag], data, pos)[0])
            pos += 8
        elif tag in "sS":
            text, pos = _read_string(data, pos)
            args.append(text)
        elif tag == "b":
            if pos + 4 > len(data):
                raise OscParseError("truncated blob")
            size = struct.unpack_from(">i", data, pos)[0]
            if size < 0 or pos + 4 + size > len(data):
                raise OscParseError("bad blob size")
            args.append(bytes(data[pos + 4:pos + 4 + size]))
            pos += 4 + size + (-size % 4)
        elif tag in "TFNI":
            args.append({"T": True, "F": False, "N": None, "I": math.inf}[tag])
        elif tag in "cmr":
            pos += 4
            args.append(None)
        else:
            raise OscParseError(f"unknown type tag {tag!r}")
    return address, tags, args


def parse_packet(data: bytes, depth: int = 0) -> list[tuple[str, str, list]]:
    """A datagram (message or bundle, nested) -> its messages in order."""
    if depth > 8:
        raise OscParseError("bundles nested too deep")
    if data.startswith(b"#bundle\x00"):
        if len(data) < 16:
            raise OscParseError("truncated bundle")
        pos, out = 16, []
        while pos < len(data):
            if pos + 4 > len(data):
                raise OscParseError("truncated bundle element")
            size = struct.unpack_from(">i", data, pos)[0]
            if size <= 0 or size % 4 or pos + 4 + size > len(data):
                raise OscParseError("bad bundle element size")
            out.extend(parse_packet(data[pos + 4:pos + 4 + size], depth + 1))
            pos += 4 + size
        return out
    if len(data) % 4 or not data.startswith(b"/"):
        raise OscParseError("not an OSC packet")
    return [parse_message(data)]


# ---------------------------------------------------------------------------------------------
# Argument checks: each returns the converted arguments or raises ValueError with the reason.

def _number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite")
    return value


def _check_none(args: list) -> tuple:
    if args:
        raise ValueError(f"takes no arguments, got {len(args)}")
    return ()


def _check_positive(args: list) -> tuple:
    if len(args) != 1:
        raise ValueError(f"takes 1 float, got {len(args)} arguments")
    value = _number(args[0], "value")
    if value <= 0:
        raise ValueError(f"must be > 0, got {value:g}")
    return (value,)


def _check_non_negative(args: list) -> tuple:
    if len(args) != 1:
        raise ValueError(f"takes 1 float, got {len(args)} arguments")
    value = _number(args[0], "value")
    if value < 0:
        raise ValueError(f"must be >= 0, got {value:g}")
    return (value,)


def _check_mode(args: list) -> tuple:
    if len(args) != 1 or not isinstance(args[0], str):
        raise ValueError("takes 1 string: follow or generate")
    if args[0] not in MODES:
        raise ValueError(f"mode {args[0]!r} is not follow or generate")
    return (args[0],)


def _check_features(args: list) -> tuple:
    # the count is the model's (3, or 5 with the beat): the engine checks it (Engine.set_osc_features)
    if not args:
        raise ValueError("takes the model's feature floats (3, or 5 with the beat), got none")
    return tuple(_number(v, f"feature {i}") for i, v in enumerate(args))


def _check_index(args: list) -> tuple:
    # Pd's [oscformat] sends floats, so an integral float is an index too
    if len(args) != 1:
        raise ValueError(f"takes 1 int, got {len(args)} arguments")
    value = _number(args[0], "index")
    if value != int(value) or value < 0:
        raise ValueError(f"index must be an integer >= 0, got {value:g}")
    return (int(value),)


# address suffix -> (argument check, handler(engine, *checked_args)): each handler is one public
# Engine method. /status is answered by handle_message (the reply goes to the sender).
CONTROL_TABLE: dict[str, tuple[Callable[[list], tuple], Callable | None]] = {
    "/temperature": (_check_positive, lambda engine, value: engine.set_temperature(value)),
    "/sigma_temperature": (_check_non_negative, lambda engine, value: engine.set_sigma_temperature(value)),
    "/pause": (_check_none, lambda engine: engine.pause()),
    "/resume": (_check_none, lambda engine: engine.resume()),
    "/reset": (_check_none, lambda engine: engine.reset_to_prime()),
    "/mode": (_check_mode, lambda engine, mode: engine.set_mode(mode)),
    "/features": (_check_features, lambda engine, *values: engine.set_osc_features(values)),
    "/prime": (_check_index, lambda engine, index: engine.select_prime(index)),
    ADDR_STATUS: (_check_none, None),
}


def handle_message(engine, address: str, args: list, prefix: str = OSC_PREFIX, tags: str | None = None):
    """One control message through CONTROL_TABLE: check, then apply. Shared by the OSC port and the viewer.

    -> None when the message was applied, else the reply (address, args): `/status` values, or
    `/error` naming the problem (nothing changed).
    """
    where = address if tags is None else f"{address} ,{tags}"
    entry = CONTROL_TABLE.get(address[len(prefix):]) if address.startswith(prefix + "/") else None
    if entry is None:
        return prefix + ADDR_ERROR, [f"unknown address {address}"]
    check, handler = entry
    try:
        checked = check(list(args))
        if handler is None:
            return prefix + ADDR_STATUS, list(engine.status())
        handler(engine, *checked)  # may still refuse a well-formed value (e.g. no such prime)
    except ValueError as exc:
        return prefix + ADDR_ERROR, [f"{where}: {exc}"]
    return None


def parse_allow(text: str | None) -> list:
    """'CIDR[,CIDR]' -> list of ip_network; UsageError on a bad entry."""
    if not text:
        return []
    nets = []
    for part in str(text).split(","):
        try:
            nets.append(ipaddress.ip_network(part.strip(), strict=False))
        except ValueError:
            raise UsageError(f"--allow {part.strip()!r}: not an address or CIDR block") from None
    return nets


class ControlPort:
    """The non-blocking control socket; each message goes through handle_message.

    listen: 'HOST:PORT'. A non-loopback address needs `allow` (list of networks); packets from
    senders outside it are dropped and counted. On loopback, only loopback senders are accepted.
    """

    def __init__(self, listen: str = DEFAULT_OSC_IN, allow: list | None = None, prefix: str = OSC_PREFIX):
        host, port = parse_hostport(listen, "--osc-in", allow_zero=True)
        ip = ipaddress.ip_address(socket.gethostbyname(host))
        self.allow = list(allow or [])
        if not ip.is_loopback and not self.allow:
            raise UsageError(f"--osc-in {listen}: a non-loopback address needs --allow CIDR[,CIDR]")
        if ip.is_loopback and not self.allow:
            self.allow = [ipaddress.ip_network("127.0.0.0/8")]
        self.prefix = prefix.rstrip("/")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((str(ip), port))
        except OSError as exc:
            self.sock.close()
            raise UsageError(f"--osc-in {listen}: cannot listen ({exc.strerror or exc})") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.stats = {"packets": 0, "messages": 0, "errors": 0, "denied": 0, "error_replies_dropped": 0}
        self._tokens = ERROR_REPLIES_PER_S
        self._token_time = time.monotonic()

    def _allowed(self, host: str) -> bool:
        ip = ipaddress.ip_address(host)
        return any(ip in net for net in self.allow)

    def reply(self, sender, address: str, args: list) -> None:
        try:
            self.sock.sendto(encode_message(address, args), sender)
        except OSError:
            pass  # an unreachable sender must not disturb the frames

    def _error(self, sender, text: str) -> None:
        self.stats["errors"] += 1
        now = time.monotonic()
        self._tokens = min(ERROR_REPLIES_PER_S, self._tokens + (now - self._token_time) * ERROR_REPLIES_PER_S)
        self._token_time = now
        if self._tokens < 1.0:
            self.stats["error_replies_dropped"] += 1
            return
        self._tokens -= 1.0
        self.reply(sender, self.prefix + ADDR_ERROR, [text[:200]])

    def poll(self, engine, max_packets: int = MAX_PACKETS_PER_TICK) -> int:
        """Read and handle at most `max_packets` waiting datagrams; returns how many were read."""
        n = 0
        while n < max_packets:
            try:
                data, sender = self.sock.recvfrom(MAX_PACKET_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # e.g. ICMP from an earlier reply; nothing to read
            n += 1
            self.stats["packets"] += 1
            if not self._allowed(sender[0]):
                self.stats["denied"] += 1
                continue
            self.handle(engine, data, sender)
        return n

    def handle(self, engine, data: bytes, sender) -> None:
        try:
            messages = parse_packet(data)
        except OscParseError as exc:
            self._error(sender, f"unparseable packet: {exc}")
            return
        for address, tags, args in messages:
            self.stats["messages"] += 1
            reply = handle_message(engine, address, args, self.prefix, tags)
            if reply is None:
                continue
            if reply[0] == self.prefix + ADDR_ERROR:
                self._error(sender, reply[1][0])
            else:
                self.reply(sender, *reply)

    def close(self) -> None:
        self.sock.close()
