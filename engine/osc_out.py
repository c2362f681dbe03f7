"""The frame stream out: one OSC bundle per frame, built by hand, sent over non-blocking UDP.

Per frame, in this order (contract, "The engine's OSC interface"), inside one bundle with the
timetag "immediately":

    <prefix>/frame          i      frame index since start
    <prefix>/pose           66 f   22 joints x (x, y, z), joint order of engine.skeleton.JOINTS
    <prefix>/joint/<name>   3 f    one message per joint (22; `joints=False` leaves them out)
    <prefix>/features       F f    the raw features the step used (the model's: 3, or 5 with the beat)

Only plain `i` and `f` arguments: liblo, Pd's oscparse and Max reject OSC arrays and blobs.
The bytes are packed with `struct` (every message here has a fixed size, so the layout is
precomputed once); they are byte-identical to python-osc's builders (tests/engine/test_osc_out.py).
`prefix` is configurable ("/dancer" or "/dancer/<i>" for several dancers).
"""

from __future__ import annotations

import errno
import socket
import struct

import numpy as np

from engine.contract import (ADDR_FEATURES, ADDR_FRAME, ADDR_JOINT, ADDR_POSE, FEATURE_NAMES, JOINT_SHAPE,
                             N_COORDS, N_JOINTS, OSC_PREFIX, POSE_DIM)
from engine.errors import UsageError

BUNDLE_HEAD = b"#bundle\x00" + struct.pack(">Q", 1)  # NTP timetag 1 = "immediately"
MM_PER_M = 1000.0
FLOAT_BYTES = 4  # an OSC `f` argument


def osc_string(text: str) -> bytes:
    """OSC-string: ASCII, NUL-terminated, padded with NULs to a multiple of 4 bytes."""
    raw = text.encode("ascii") + b"\x00"
    return raw + b"\x00" * (-len(raw) % 4)


def encode_message(address: str, args: list) -> bytes:
    """One OSC message from plain Python values (int -> i, float -> f, str -> s)."""
    tags, payload = ",", []
    for value in args:
        if isinstance(value, bool) or isinstance(value, (int, np.integer)):
            tags += "i"
            payload.append(struct.pack(">i", int(value)))
        elif isinstance(value, (float, np.floating)):
            tags += "f"
            payload.append(struct.pack(">f", float(value)))
        elif isinstance(value, str):
            tags += "s"
            payload.append(osc_string(value))
        else:
            raise TypeError(f"no OSC type for {type(value).__name__}")
    return osc_string(address) + osc_string(tags) + b"".join(payload)


def parse_hostport(text: str, what: str = "--osc-out", allow_zero: bool = False) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); UsageError naming the option otherwise. allow_zero: port 0
    (any free port) is accepted, for a listening socket."""
    host, sep, port_text = str(text).rpartition(":")
    if not sep or not host or not port_text.isdigit() or not (0 if allow_zero else 1) <= int(port_text) < 65536:
        raise UsageError(f"{what} {text!r}: expected HOST:PORT with a port 1-65535")
    host = host.strip("[]")
    try:
        socket.getaddrinfo(host, int(port_text), socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(f"{what} {text!r}: unknown host ({exc})") from None
    return host, int(port_text)


class FrameEncoder:
    """Builds the per-frame bundle bytes.

    prefix: address prefix without trailing slash. up: "z" (contract) or "y" (Y-up right-handed:
    (x, y, z) -> (x, z, -y)). units: "m" or "mm".
    """

    def __init__(self, prefix: str = OSC_PREFIX, joints: bool = True, up: str = "z", units: str = "m",
                 joint_names: tuple[str, ...] | None = None):
        if up not in ("z", "y"):
            raise UsageError(f"--up {up!r}: choose z or y")
        if units not in ("m", "mm"):
            raise UsageError(f"--units {units!r}: choose m or mm")
        if joint_names is None:
            from engine.skeleton import JOINTS
            joint_names = tuple(JOINTS)
        if len(joint_names) != N_JOINTS:
            raise ValueError(f"need {N_JOINTS} joint names, got {len(joint_names)}")
        self.prefix = prefix.rstrip("/")
        self.joints = joints
        self.up = up
        self.scale = MM_PER_M if units == "mm" else 1.0
        p = self.prefix
        self._frame_head = osc_string(p + ADDR_FRAME) + osc_string(",i")
        self._pose_head = osc_string(p + ADDR_POSE) + osc_string("," + "f" * POSE_DIM)
        self._joint_heads = [osc_string(f"{p}{ADDR_JOINT}{name}") + osc_string(",fff") for name in joint_names]
        # Every message has a fixed size, so each element's size prefix is a constant.
        self._frame_el = struct.pack(">i", len(self._frame_head) + 4) + self._frame_head
        self._pose_el = struct.pack(">i", len(self._pose_head) + FLOAT_BYTES * POSE_DIM) + self._pose_head
        self._joint_els = [struct.pack(">i", len(h) + FLOAT_BYTES * N_COORDS) + h for h in self._joint_heads]
        self._pose_struct = struct.Struct(f">{POSE_DIM}f")
        self._set_feature_count(len(FEATURE_NAMES))
        self._buf = np.empty(JOINT_SHAPE, np.float64)

    def _set_feature_count(self, n: int) -> None:
        """/features carries all the model's features: n floats (3, or 5 with the beat)."""
        self._n_features = n
        head = osc_string(self.prefix + ADDR_FEATURES) + osc_string("," + "f" * n)
        self._feat_el = struct.pack(">i", len(head) + FLOAT_BYTES * n) + head
        self._feat_struct = struct.Struct(f">{n}f")

    def convert(self, pose_m: np.ndarray) -> np.ndarray:
        """(66,) metres Z-up -> (66,) float64 in the output frame and units."""
        src = np.asarray(pose_m, np.float64).reshape(JOINT_SHAPE)
        out = self._buf
        if self.up == "y":
            out[:, 0] = src[:, 0]
            out[:, 1] = src[:, 2]
            out[:, 2] = -src[:, 1]
        else:
            out[:] = src
        if self.scale != 1.0:
            out *= self.scale
        return out.reshape(-1)

    def bundle(self, frame_index: int, pose_m: np.ndarray, features: np.ndarray) -> bytes:
        """pose_m (66,) metres, features (F,) raw (the model's, usually 3 or 5) -> the bundle bytes."""
        pose_bytes = self._pose_struct.pack(*self.convert(pose_m).tolist())
        parts = [BUNDLE_HEAD, self._frame_el, struct.pack(">i", int(frame_index) & 0x7FFFFFFF),
                 self._pose_el, pose_bytes]
        if self.joints:
            joint_bytes = FLOAT_BYTES * N_COORDS
            for j, head in enumerate(self._joint_els):
                parts.append(head)
                parts.append(pose_bytes[joint_bytes * j:joint_bytes * (j + 1)])
        f = np.asarray(features, np.float64).reshape(-1)
        if f.shape[0] != self._n_features:
            self._set_feature_count(f.shape[0])
        parts.append(self._feat_el)
        parts.append(self._feat_struct.pack(*f.tolist()))
        return b"".join(parts)


class OscSender:
    """Non-blocking UDP to one or more destinations; never raises on a send.

    One connected socket per destination, so Linux reports an ICMP "port unreachable" from a
    closed destination as ECONNREFUSED on the next send: counted in `stats["refused"]`, as are
    full socket buffers (`stats["dropped"]`), and the stream goes on.
    """

    def __init__(self, destinations: list[tuple[str, int]]):
        self.destinations = [(socket.gethostbyname(h), p) for h, p in destinations]
        self.socks = []
        for dest in self.destinations:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            sock.connect(dest)
            sock.setblocking(False)
            self.socks.append(sock)
        self.stats = {"sent": 0, "refused": 0, "dropped": 0, "errors": 0}

    def send(self, data: bytes) -> None:
        for sock in self.socks:
            try:
                sock.send(data)
                self.stats["sent"] += 1
            except ConnectionRefusedError:
                self.stats["refused"] += 1
            except BlockingIOError:
                self.stats["dropped"] += 1
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    self.stats["refused"] += 1
                else:
                    self.stats["errors"] += 1

    def close(self) -> None:
        for sock in self.socks:
            sock.close()
