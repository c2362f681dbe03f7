"""The frame bundle's bytes, axis/unit conversion and the sender's resilience (no model needed)."""

from __future__ import annotations

import socket
import struct

import numpy as np
import pytest
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from engine.control import parse_packet
from engine.errors import UsageError
from engine.osc_out import FrameEncoder, OscSender, encode_message, parse_hostport
from engine.skeleton import JOINTS


def _pythonosc_bundle(frame, pose, feats, prefix="/dancer", joints=True) -> bytes:
    def msg(address, values, kind):
        m = OscMessageBuilder(address=address)
        for v in values:
            m.add_arg(v, kind)
        return m.build()

    b = OscBundleBuilder(IMMEDIATELY)
    b.add_content(msg(f"{prefix}/frame", [frame], "i"))
    b.add_content(msg(f"{prefix}/pose", [float(x) for x in pose], "f"))
    if joints:
        for j, name in enumerate(JOINTS):
            b.add_content(msg(f"{prefix}/joint/{name}", [float(x) for x in pose[3 * j:3 * j + 3]], "f"))
    b.add_content(msg(f"{prefix}/features", [float(x) for x in feats], "f"))
    return b.build().dgram


@pytest.mark.parametrize("joints", [True, False])
@pytest.mark.parametrize("prefix", ["/dancer", "/dancer/3"])
def test_bundle_bytes_equal_python_osc_builders(joints, prefix):
    rng = np.random.default_rng(1)
    pose = rng.normal(0, 0.5, 66)
    feats = np.array([0.4, 12.5, 0.003])
    ours = FrameEncoder(prefix=prefix, joints=joints).bundle(1234, pose, feats)
    assert ours == _pythonosc_bundle(1234, pose, feats, prefix, joints)


def test_bundle_holds_frame_pose_joints_features_in_contract_order():
    pose = np.arange(66, dtype=np.float64) / 100
    msgs = parse_packet(FrameEncoder().bundle(7, pose, np.array([1.0, 2.0, 3.0])))
    assert [m[0] for m in msgs] == (["/dancer/frame", "/dancer/pose"] + [f"/dancer/joint/{n}" for n in JOINTS]
                                     + ["/dancer/features"])
    assert msgs[0][1:] == ("i", [7])
    assert msgs[1][1] == "f" * 66 and np.allclose(msgs[1][2], pose, atol=1e-6)
    assert np.allclose(msgs[2 + JOINTS.index("l_hand")][2], pose[15:18], atol=1e-6)
    assert msgs[-1][1:] == ("fff", [1.0, 2.0, 3.0])


def test_y_up_and_millimetres_convert_every_joint():
    pose = np.tile([0.1, 0.2, 0.3], 22)
    msgs = parse_packet(FrameEncoder(up="y", units="mm").bundle(0, pose, np.zeros(3)))
    # Z-up (x, y, z) -> Y-up right-handed (x, z, -y), then metres -> millimetres
    assert np.allclose(msgs[1][2], np.tile([100.0, 300.0, -200.0], 22), rtol=1e-6)
    with pytest.raises(UsageError):
        FrameEncoder(up="x")


def test_sender_counts_refused_destination_and_keeps_sending():
    # a bound-then-closed port on loopback answers with ICMP port unreachable
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    dead = probe.getsockname()
    probe.close()
    live = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    live.bind(("127.0.0.1", 0))
    live.settimeout(1.0)
    sender = OscSender([dead, live.getsockname()])
    data = encode_message("/x", [1])
    for _ in range(20):
        sender.send(data)
    received = 0
    live.settimeout(0.2)
    try:
        while True:
            live.recv(100)
            received += 1
    except socket.timeout:
        pass
    assert received == 20  # the live destination got every packet
    assert sender.stats["refused"] >= 1  # the dead one was noticed, not fatal
    sender.close()
    live.close()


def test_encode_message_types_and_padding():
    data = encode_message("/dancer/status", [3, 29.5, "generate", 1.0, 0.5, 0])
    assert len(data) % 4 == 0
    assert parse_packet(data) == [("/dancer/status", "ifsffi", [3, 29.5, "generate", 1.0, 0.5, 0])]
    assert struct.unpack(">i", data[-4:]) == (0,)


@pytest.mark.parametrize("bad", ["nohost", "host:", ":9000", "127.0.0.1:0", "127.0.0.1:70000", "127.0.0.1:abc",
                                 "no.such.host.invalid:9000"])
def test_bad_hostport_is_a_usage_error(bad):
    with pytest.raises(UsageError):
        parse_hostport(bad)
