"""Headless Pure Data controls a real `dancer run` through examples/control.pd and receives its stream.

One engine process (random model, noise audio) and one Pd process holding three patches:
examples/control.pd (its port rewritten), examples/receive.pd (ditto) and a driver patch written
here that fires control.pd's named receivers on a timeline, prints the poses it receives and
quits. The values Pd set are then read back independently with python-osc.
"""

from __future__ import annotations

import math
import socket
import subprocess
import time

import numpy as np
import pytest
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from cli_helpers import DANCER, ENV, free_port  # noqa: E402
from peers import need_program
from project_files import ROOT

EXAMPLES = ROOT / "examples"
PD = ["pd", "-nogui", "-noaudio", "-nomidi", "-nrt", "-noprefs", "-stderr"]
ENGINE_READY_S = 30.0  # onnxruntime + numba start-up on a loaded 2-core machine
PD_RUN_S = 20.0  # the driver quits after ~3.5 s of its own delays
POSE_FLOATS = 66
RTOL_PD = 1e-5  # Pd numbers are float32 printed with 6 significant digits
# what Pd sets, and the engine's start values (all different, so a change is visible)
TEMPERATURE, SIGMA_T, MODE = 0.5, 0.25, "follow"
START = ["--mode", "generate", "--temperature", "1", "--sigma-temperature", "1e-4"]

# Each step waits STEP_MS after the previous one: replies come within a frame (33 ms), the rest is
# slack for a busy machine. Pd's delays run on the wall clock without -batch (docs/performance-notes.md, "Real peers").
STEP_MS = 400
DRIVER_STEPS = [
    f"dancer-mode {MODE} \\; dancer-temperature {TEMPERATURE} \\; dancer-sigma-temperature {SIGMA_T}",
    "dancer-status bang",                                    # status 1: the values Pd set
    "dancer-temperature -1 \\; dancer-mode dance",           # two malformed: two errors, no change
    "dancer-status bang",                                    # status 2: unchanged
    "dancer-pause bang \\; dancer-reset bang",
    "dancer-status bang",                                    # status 3: paused
    "dancer-status bang \\; dancer-resume bang",             # status 4: same frame as 3
    "dancer-status bang",                                    # status 5: moving again
    "pd quit",
]


def driver_patch(pose_port: int) -> str:
    """A patch: [loadbang] -> a chain of [delay STEP_MS] each firing one message box of DRIVER_STEPS;
    beside it [netreceive -u -b pose_port] -> [oscparse] -> ... -> [print dancer-pose]."""
    lines = ["#N canvas 0 50 700 600 12;", "#X obj 10 10 loadbang;"]
    connects = []
    prev = 0
    for i, step in enumerate(DRIVER_STEPS):
        delay, msg = 1 + 2 * i, 2 + 2 * i
        lines.append(f"#X obj 10 {40 + 60 * i} delay {STEP_MS};")
        lines.append(f"#X msg 10 {70 + 60 * i} \\; {step};")
        connects += [f"#X connect {prev} 0 {delay} 0;", f"#X connect {delay} 0 {msg} 0;"]
        prev = delay
    first = 1 + 2 * len(DRIVER_STEPS)
    for j, obj in enumerate([f"netreceive -u -b {pose_port}", "oscparse", "list trim", "route dancer",
                             "route pose", "print dancer-pose"]):
        lines.append(f"#X obj 400 {10 + 40 * j} {obj};")
        if j:
            connects.append(f"#X connect {first + j - 1} 0 {first + j} 0;")
    return "\n".join(lines + connects) + "\n"


def osc_status(sock, port, timeout_s=0.5):
    """/dancer/status built and parsed by python-osc, sent from `sock` (replies come to the sender)."""
    # a reply to an earlier query that timed out (a loaded machine) must not pass for this one's
    sock.setblocking(False)
    while True:
        try:
            sock.recv(65536)
        except BlockingIOError:
            break
    sock.settimeout(timeout_s)
    sock.sendto(OscMessageBuilder("/dancer/status").build().dgram, ("127.0.0.1", port))
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            msg = OscMessage(sock.recv(65536))
        except socket.timeout:
            return None
        if msg.address == "/dancer/status":
            return msg.params
    return None


def pd_lines(stderr: str, name: str) -> list[list[str]]:
    return [line.split(":", 1)[1].split() for line in stderr.splitlines() if line.startswith(name + ":")]


def parse_status(fields: list[str]) -> tuple:
    frame, fps, mode, temp, sigma_t, overruns = fields
    return int(float(frame)), float(fps), mode, float(temp), float(sigma_t), int(float(overruns))


@pytest.mark.peers
@pytest.mark.timing  # fps and frame counts over Pd's wall-clock delays
@pytest.mark.slow
def test_pd_sets_controls_reads_status_and_errors_and_receives_poses(random_model_path, tmp_path):
    need_program("pd", "puredata-core")
    control_port, pose_port, frame_port = free_port(), free_port(), free_port()
    control = tmp_path / "control.pd"
    text = (EXAMPLES / "control.pd").read_text()
    assert "connect 127.0.0.1 9001" in text
    control.write_text(text.replace("connect 127.0.0.1 9001", f"connect 127.0.0.1 {control_port}"))
    receive = tmp_path / "receive.pd"
    receive.write_text((EXAMPLES / "receive.pd").read_text()
                       .replace("netreceive -u -b 9000", f"netreceive -u -b {frame_port}"))
    driver = tmp_path / "driver.pd"
    driver.write_text(driver_patch(pose_port))

    query = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    query.bind(("127.0.0.1", 0))
    engine_err = open(tmp_path / "engine.err", "w+")
    engine = subprocess.Popen(DANCER + ["run", "--model", str(random_model_path), "--audio", "noise",
                                        "--osc-out", f"127.0.0.1:{pose_port}", "--osc-out", f"127.0.0.1:{frame_port}",
                                        "--osc-in", f"127.0.0.1:{control_port}", *START],
                              env=ENV, stdout=subprocess.DEVNULL, stderr=engine_err)
    pd = None
    try:
        before, deadline = None, time.monotonic() + ENGINE_READY_S
        while before is None and time.monotonic() < deadline and engine.poll() is None:
            before = osc_status(query, control_port)
        engine_err.seek(0)
        assert before is not None, f"engine did not answer /dancer/status: {engine_err.read()[-800:]}"
        assert before[2:5] == ["generate", 1.0, pytest.approx(1e-4)]

        pd = subprocess.Popen(PD + ["-open", str(control), "-open", str(receive), "-open", str(driver)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        pd_err = pd.communicate(timeout=PD_RUN_S)[1]
        after = osc_status(query, control_port, timeout_s=2.0)
    finally:
        if pd is not None and pd.poll() is None:
            pd.kill()
            pd.communicate()
        engine.terminate()
        try:
            engine.wait(5)
        except subprocess.TimeoutExpired:
            engine.kill()
            engine.wait()
        engine_err.close()
        query.close()
    assert pd.returncode == 0, pd_err[-800:]  # quit by the driver's [; pd quit(, not by the timeout

    # Pd's printed replies, through control.pd's [netsend] right outlet -> [oscparse] -> [route status error]
    statuses = [parse_status(f) for f in pd_lines(pd_err, "dancer-status")]
    assert len(statuses) == 5, pd_err[-1500:]
    for frame, fps, mode, temp, sigma_t, overruns in statuses:
        assert mode == MODE
        assert math.isclose(temp, TEMPERATURE, rel_tol=RTOL_PD) and math.isclose(sigma_t, SIGMA_T, rel_tol=RTOL_PD)
    frames = [s[0] for s in statuses]
    # fps is measured over the last 31 frames, so only before the pause is it the 30 Hz rate
    assert all(25 <= s[1] <= 35 for s in statuses[:2]), statuses
    # running between 1 and 2 (~12 frames in STEP_MS), paused between 3 and 4, running again after
    assert frames[1] > frames[0] and frames[2] > frames[1]
    assert frames[3] == frames[2] and frames[4] > frames[3]

    errors = [" ".join(f) for f in pd_lines(pd_err, "dancer-error")]
    assert len(errors) == 2, pd_err[-1500:]
    assert "/dancer/temperature" in errors[0] and "> 0" in errors[0] and "-1" in errors[0]
    assert "/dancer/mode" in errors[1] and "dance" in errors[1]
    # nothing else complained: oscparse, oscformat, netsend, the patches themselves
    others = [line for line in pd_err.splitlines() if "error" in line.lower() and not line.startswith("dancer-error:")]
    assert others == [], others

    # the engine itself, asked by python-osc after Pd quit: Pd's values, not the malformed ones
    assert after is not None
    assert after[2] == MODE and after[3] == pytest.approx(TEMPERATURE) and after[4] == pytest.approx(SIGMA_T)
    assert after[0] > frames[4]
    # the overrun count Pd read is the engine's: it never falls, Pd's last is at most what the engine
    # reports after, and the engine (small model, noise) kept its 30 Hz deadlines: under 1 in 10 missed
    overruns = [s[5] for s in statuses]
    assert overruns == sorted(overruns) and overruns[-1] <= after[5], (overruns, after)
    assert after[5] <= after[0] // 10, after

    # the stream as Pd parsed it: full 66-float poses (driver patch) and consecutive frames (receive.pd)
    poses = [[float(v) for v in f] for f in pd_lines(pd_err, "dancer-pose")]
    assert len(poses) >= 30, pd_err[-800:]  # > 1 s of 30 Hz over the driver's ~2.4 s of running
    assert all(len(p) == POSE_FLOATS for p in poses)
    assert np.isfinite(np.array(poses)).all()
    shown = [int(float(f[0])) for f in pd_lines(pd_err, "dancer-frame")]
    assert len(shown) >= 30 and shown == list(range(shown[0], shown[0] + len(shown)))
