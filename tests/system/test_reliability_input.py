"""The bad-input suite: malformed OSC, bad audio blocks, bad model files, bad config files.

Each case goes into a running engine through the real path (loopback UDP into the ControlPort,
audio blocks through Engine.tick, files through DancerModel / load_config) and must give a clear
error, change nothing that was running, and never put NaN on the wire. CASES_TRIED counts the
cases per kind (printed at the end with -s / -rA).

Already covered elsewhere, not repeated: 8 malformed control messages with their reply texts and
a 1.5 s in-process flood (tests/system/test_control_port.py); NaN / 1e30 / 5-channel / 3-D / string audio
blocks (test_engine_loop.py); text, missing, truncated, metadata-less, bad-JSON, missing-key,
wrong-name, wrong-hidden-size and bad-range models (test_engine_model.py); bad CLI values and an
unknown config key through `dancer run` (test_cli_run.py).
"""

from __future__ import annotations

import argparse
import socket
import struct
from collections import Counter

import numpy as np
import pytest

from engine.control import CONTROL_TABLE, ControlPort
from engine.errors import UsageError
from engine.loop import Engine
from engine.model import DancerModel, ModelError
from engine.osc_out import encode_message, osc_string
from engine.sampler import MixtureSampler
from engine.sources import ArraySource, NoiseSource

FPS = 30
CASES_TRIED: Counter = Counter()


@pytest.fixture(scope="module")
def model(random_model_path):
    return DancerModel(random_model_path)


def _pose_bounds(model):
    """The engine's divergence limit in metres: engine.normalise.range_margin_m beyond the training range."""
    from engine.normalise import range_margin_m
    margin = range_margin_m(model.pose_min, model.pose_max)
    return model.pose_min - margin - 1e-6, model.pose_max + margin + 1e-6


# ---------------------------------------------------------------------------------------------
# OSC

def _raw(address: str, tags: str, payload: bytes) -> bytes:
    return osc_string(address) + osc_string("," + tags) + payload


def bad_osc_cases() -> list[tuple[str, bytes]]:
    """(kind, datagram) for every malformed case; none of them may change the engine."""
    cases = []
    valid = [encode_message("/dancer/temperature", [0.5]), encode_message("/dancer/mode", ["follow"]),
             encode_message("/dancer/features", [0.1, 0.2, 0.3]), encode_message("/dancer/prime", [0]),
             encode_message("/dancer/sigma_temperature", [0.5])]
    for msg in valid:  # every cut short of the full message that is not itself a complete message
        for n in range(1, len(msg)):
            cut = msg[:n]
            if n % 4 == 0 and cut.endswith(b"\x00") and cut.count(b",") == 0:
                continue  # address alone, padded: an old-style message without type tags (valid form)
            cases.append(("truncated", cut))
    for suffix in ("/temperature", "/sigma_temperature", "/features", "/prime"):
        addr = "/dancer" + suffix
        for tags, payload in [("s", osc_string("/etc/passwd")), ("b", struct.pack(">i", 4) + b"abcd"),
                              ("T", b""), ("N", b""), ("c", struct.pack(">i", 65)),
                              ("x", b"\x00" * 4), ("ss", osc_string("a") + osc_string("b"))]:
            cases.append(("wrong type tags", _raw(addr, tags, payload)))
    for suffix, (check, _) in CONTROL_TABLE.items():
        for count in range(0, 5):
            msg = encode_message("/dancer" + suffix, [0.5] * count)
            try:
                check([0.5] * count)
            except ValueError:
                cases.append(("wrong argument count", msg))
    for value in (float("nan"), float("inf"), float("-inf"), -1e38, 0.0, -0.0):
        cases.append(("NaN/Inf/huge", encode_message("/dancer/temperature", [value])))
    for value in (float("nan"), float("inf"), float("-inf")):  # any finite feature is legal
        for i in range(3):
            cases.append(("NaN/Inf/huge", encode_message("/dancer/features", [value if j == i else 1.0 for j in range(3)])))
    for value in (float("nan"), float("inf"), -1e-30, -1e38):
        cases.append(("NaN/Inf/huge", encode_message("/dancer/sigma_temperature", [value])))
    for value in (-1, 2**31 - 1, 1.5, float("nan"), 1e38):
        cases.append(("NaN/Inf/huge", encode_message("/dancer/prime", [value])))
    for addr in ("/dancer", "/dancer/", "/dancer/Temperature", "/dancer/temperature/x", "/other/temperature",
                 "/dancerx/pause", "/dancer/../../etc/passwd", "/dancer/exec", "/" + "a" * 1000, "/dancer/prime/0"):
        cases.append(("unknown address", encode_message(addr, [1.0])))
    cases.append(("oversized datagram", _raw("/dancer/temperature", "f" * 16_000, b"\x00" * 64_000)[:65_000]))
    cases.append(("oversized datagram", encode_message("/dancer/mode", ["f" * 65_000])))
    cases.append(("oversized datagram", b"/" + b"x" * 65_506))
    cases.append(("bad bundle", b"#bundle\x00" + b"\x00" * 4))
    cases.append(("bad bundle", b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", 1000) + b"/x\x00\x00"))
    cases.append(("bad bundle", b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", -4)))
    nested = encode_message("/dancer/pause", [])
    for _ in range(12):
        nested = b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", len(nested)) + nested
    cases.append(("bad bundle", nested))
    rng = np.random.default_rng(0)
    for _ in range(1500):
        n = int(rng.integers(1, 600))
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        if rng.random() < 0.5:
            data = b"/dancer/" + data  # past the first check, into the parser
        cases.append(("random bytes", data))
    return cases


def test_malformed_osc_is_answered_and_changes_nothing(model):
    """Every malformed datagram: one more error counted, the engine's settings unchanged, every
    frame finite and in range; errors answered with /dancer/error, at a bounded rate."""
    eng = Engine(model, MixtureSampler(seed=0), source=NoiseSource(seed=1), sigma_temperature=1e-4)
    port = ControlPort("127.0.0.1:0")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    tx.settimeout(0.0)
    lo, hi = _pose_bounds(model)
    before = (eng.temperature, eng.sigma_temperature, eng.mode, eng.paused, eng.stats["control_resets"])
    kinds = Counter()
    k = 0
    try:
        for i, (kind, data) in enumerate(bad_osc_cases()):
            errors = port.stats["errors"]
            tx.sendto(data, port.address)
            assert port.poll(eng) == 1, kind
            assert port.stats["errors"] > errors, (kind, data[:80])
            assert (eng.temperature, eng.sigma_temperature, eng.mode, eng.paused,
                    eng.stats["control_resets"]) == before, (kind, data[:80])
            kinds[kind] += 1
            if i % 25 == 0:
                eng.tick(k / FPS)
                k += 1
                assert np.isfinite(eng.last_pose).all() and (eng.last_pose >= lo).all() and (eng.last_pose <= hi).all()
        replies = []
        while True:
            try:
                replies.append(tx.recv(65536))
            except BlockingIOError:
                break
    finally:
        tx.close()
        port.close()
    assert eng.frame == k
    assert all(r.startswith(b"/dancer/error\x00") for r in replies)
    # the token bucket: at most ERROR_REPLIES_PER_S (20) a second plus the bucket's 20, and the
    # suite runs in a few seconds, so far fewer replies than errors
    assert 20 <= len(replies) < 20 + 20 * 30 and port.stats["error_replies_dropped"] > 1000
    CASES_TRIED.update({f"osc: {kind}": n for kind, n in kinds.items()})
    assert sum(kinds.values()) > 1700 and len(kinds) == 8  # every kind ran


def test_huge_but_valid_settings_keep_the_output_finite(model):
    """1e38 is a legal temperature; the dance may become wild or frozen but never NaN."""
    eng = Engine(model, MixtureSampler(seed=0), source=NoiseSource(seed=1))
    port = ControlPort("127.0.0.1:0")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lo, hi = _pose_bounds(model)
    try:
        for i, msg in enumerate([encode_message("/dancer/temperature", [3e38]),
                                 encode_message("/dancer/sigma_temperature", [3e38]),
                                 encode_message("/dancer/temperature", [1e-38]),
                                 encode_message("/dancer/sigma_temperature", [0.0]),
                                 encode_message("/dancer/features", [1e38, -1e38, 3e38])]):
            tx.sendto(msg, port.address)
            port.poll(eng)
            for k in range(10):
                eng.tick((i * 10 + k) / FPS)
                assert np.isfinite(eng.last_pose).all() and (eng.last_pose >= lo).all() and (eng.last_pose <= hi).all()
            CASES_TRIED["osc: huge valid settings"] += 1
    finally:
        tx.close()
        port.close()
    assert eng.frame == 50


# ---------------------------------------------------------------------------------------------
# Audio blocks

SR = 44_100
rng = np.random.default_rng(1)
LOUD = (rng.standard_normal((1470, 1)) * 0.3).astype(np.float32)
AUDIO_SEQUENCES = {
    "clipping": [np.sign(LOUD) * 1.0, LOUD * 100.0, np.full((1470, 1), 1.0, np.float32)],
    "silence": [np.zeros((1470, 1), np.float32)] * 40,
    "NaN/Inf inside": [np.where(np.arange(1470)[:, None] % 7 == 0, np.nan, LOUD), np.full((1470, 1), np.inf),
                       np.full((1470, 1), -np.inf)],
    "channel count changes": [LOUD, np.repeat(LOUD, 2, 1), LOUD, np.zeros((1470, 8)), np.zeros((1470, 0))],
    "empty and tiny": [np.zeros((0, 1), np.float32), LOUD[:1], LOUD[:3], np.zeros((0, 1), np.float32)],
    "other dtypes": [(LOUD * 32767).astype(np.int16), LOUD.astype(np.float64), (LOUD > 0)],
    "huge block": [np.tile(LOUD, (60, 1))],
}


@pytest.mark.parametrize("kind", list(AUDIO_SEQUENCES))
def test_bad_audio_blocks_keep_the_dance_going(model, kind):
    blocks = AUDIO_SEQUENCES[kind] + [LOUD] * 3  # and real audio afterwards is heard again

    class Feed(ArraySource):
        def __init__(self):
            super().__init__(np.zeros(10), SR)
            self.queue = list(blocks)

        def read_new(self, t_s):
            return self.queue.pop(0) if self.queue else LOUD

    eng = Engine(model, MixtureSampler(seed=0), source=Feed(), sigma_temperature=1e-4)
    lo, hi = _pose_bounds(model)
    for k in range(len(blocks) + 2):
        eng.tick(k / FPS)
        assert np.isfinite(eng.features).all() and np.isfinite(eng.last_pose).all()
        assert (eng.last_pose >= lo).all() and (eng.last_pose <= hi).all()
    assert eng.frame == len(blocks) + 2  # no frame skipped
    CASES_TRIED["audio: " + kind] += len(AUDIO_SEQUENCES[kind])


# ---------------------------------------------------------------------------------------------
# Model files

@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.5, 0.9, 0.999])
def test_truncated_model_files_are_one_line_model_errors(tmp_path, random_model_path, fraction):
    data = random_model_path.read_bytes()
    path = tmp_path / "cut.onnx"
    path.write_bytes(data[:int(len(data) * fraction)])
    with pytest.raises(ModelError) as info:
        DancerModel(path)
    text = str(info.value)
    assert "cut.onnx" in text and "\n" not in text.strip()
    CASES_TRIED["model: truncated"] += 1


def test_a_model_of_another_shape_is_a_model_error(tmp_path, random_model_path):
    """A valid ONNX graph of the wrong shape (an Identity) with the right metadata."""
    onnx = pytest.importorskip("onnx")
    src = onnx.load(str(random_model_path))
    x = onnx.helper.make_tensor_value_info("frame", onnx.TensorProto.FLOAT, [1, 69])
    y = onnx.helper.make_tensor_value_info("out", onnx.TensorProto.FLOAT, [1, 69])
    graph = onnx.helper.make_graph([onnx.helper.make_node("Identity", ["frame"], ["out"])], "g", [x], [y])
    other = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)])
    other.ir_version = src.ir_version
    for prop in src.metadata_props:
        other.metadata_props.add(key=prop.key, value=prop.value)
    path = tmp_path / "identity.onnx"
    onnx.save(other, str(path))
    with pytest.raises(ModelError, match="identity.onnx"):
        DancerModel(path)
    CASES_TRIED["model: other shape"] += 1


# ---------------------------------------------------------------------------------------------
# Config files

@pytest.mark.parametrize("text,needle", [
    ('colour = "blue"\n', "unknown key 'colour'"),
    ('Temperature = 1.0\n', "unknown key 'Temperature'"),
    ('temperature = "hot"\n', "'temperature' has the wrong type"),
    ('temperature = true\n', "'temperature' has the wrong type"),
    ('seed = 1.5\n', "'seed' has the wrong type"),
    ('threads = "2"\n', "'threads' has the wrong type"),
    ('osc_out = 9000\n', "'osc_out' has the wrong type"),
    ('osc_out = [9000]\n', "'osc_out' must be a list"),
    ('no_joints = 1\n', "'no_joints' has the wrong type"),
    ('primes = 3\n', "'primes' has the wrong type"),
    ('[run]\nseed = 1\n', "unknown key 'run'"),
    ('seed = \n', "not valid TOML"),
    ('temperature = -1.0\n', "--temperature"),
    ('mode = "dance"\n', "mode 'dance'"),
])
def test_bad_config_files_are_one_line_usage_errors(tmp_path, text, needle):
    from engine.run import add_arguments, resolve
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(UsageError) as info:
        resolve(parser.parse_args(["--config", str(cfg)]))
    assert needle in str(info.value) and "\n" not in str(info.value)
    CASES_TRIED["config: unknown key / wrong type"] += 1


def _cases_expected(item) -> Counter:
    """The cases a selected test of this module must have tried, counted from its definition here."""
    name, params = item.originalname, getattr(getattr(item, "callspec", None), "params", {})
    if name == "test_malformed_osc_is_answered_and_changes_nothing":
        return Counter(f"osc: {kind}" for kind, _ in bad_osc_cases())
    if name == "test_huge_but_valid_settings_keep_the_output_finite":
        return Counter({"osc: huge valid settings": 5})
    if name == "test_bad_audio_blocks_keep_the_dance_going":
        return Counter({"audio: " + params["kind"]: len(AUDIO_SEQUENCES[params["kind"]])})
    if name == "test_truncated_model_files_are_one_line_model_errors":
        return Counter({"model: truncated": 1})
    if name == "test_a_model_of_another_shape_is_a_model_error":
        import importlib.util
        return Counter({"model: other shape": 1}) if importlib.util.find_spec("onnx") else Counter()
    if name == "test_bad_config_files_are_one_line_usage_errors":
        return Counter({"config: unknown key / wrong type": 1})
    return Counter()


def test_zz_report_cases_tried(request):
    """Prints the number of cases per kind (visible with -s); every case test selected before this
    one ran all its cases: the counts per kind are exactly what the tests above define."""
    selected = [item for item in request.session.items
                if item.module is request.module and item.originalname != request.node.originalname]
    expected = sum((_cases_expected(item) for item in selected), Counter())
    if not expected:
        pytest.skip("no case test of this module was selected: nothing to report")
    print("\ncases tried per kind:")
    for kind, n in sorted(CASES_TRIED.items()):
        print(f"  {kind}: {n}")
    assert dict(CASES_TRIED) == dict(expected)
