"""examples/receive.pd in a headless Pure Data receives the engine's bundles (Pd's own OSC parser)."""

from __future__ import annotations

import socket
import subprocess
import time

import numpy as np
import pytest

from engine.osc_out import FrameEncoder
from peers import need_program
from project_files import ROOT

PATCH = ROOT / "examples" / "receive.pd"


@pytest.mark.peers
def test_pd_example_patch_parses_every_frame(tmp_path):
    need_program("pd", "puredata-core")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    patch = tmp_path / "receive.pd"
    patch.write_text(PATCH.read_text().replace("netreceive -u -b 9000", f"netreceive -u -b {port}"))
    pd = subprocess.Popen(["pd", "-nogui", "-noaudio", "-nomidi", "-nrt", "-noprefs", "-stderr", "-open", str(patch)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)  # Pd binds its port ~15 ms after launch; leave room on a loaded machine
        enc, tx = FrameEncoder(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(20):
            tx.sendto(enc.bundle(i, np.linspace(-1, 1, 66), np.array([0.5, 1.0, 2.0])), ("127.0.0.1", port))
            time.sleep(1 / 30)
        tx.close()
        time.sleep(0.5)
    finally:
        pd.terminate()
        err = pd.communicate(timeout=5)[1]
    frames = [int(float(line.split(":")[1])) for line in err.splitlines() if line.startswith("dancer-frame:")]
    assert frames == list(range(20)), err[-500:]
    assert "error" not in err.lower(), err[-500:]  # oscparse took every message (no arrays, no blobs)
