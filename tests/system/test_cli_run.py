"""`dancer run` as a process, received by independent OSC implementations (liblo's oscdump, pyliblo3)."""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest
import soundfile as sf

from engine.skeleton import JOINTS
from cli_helpers import DANCER, ENV, free_port, no_gc_pauses  # noqa: E402

from peers import need_module, need_program  # noqa: E402


@pytest.fixture()
def oscdump_and_pyliblo3():
    """The two independent OSC receivers (only the tests that receive need them, not the bad-input cases)."""
    need_program("oscdump", "liblo-tools")
    return need_module("pyliblo3", "pip install 'dancer[dev]'")


def parse_oscdump(text: str) -> list[dict]:
    """oscdump -L lines -> one dict per bundle (bundles share the timetag column): address -> (tags, values)."""
    bundles, current = [], None
    for line in text.splitlines():
        parts = line.split()
        if len(parts) < 2 or not parts[1].startswith("/"):
            continue
        if parts[1].endswith("/frame"):
            current = {}
            bundles.append(current)
        if current is not None:
            current[parts[1]] = (parts[2] if len(parts) > 2 else "", [float(v) for v in parts[3:]])
    return bundles


@pytest.fixture(scope="module")
def wav(tmp_path_factory):
    path = tmp_path_factory.mktemp("audio") / "clicks.wav"
    t = np.arange(int(4 * 44_100)) / 44_100
    sf.write(path, 0.3 * np.sin(2 * np.pi * 330 * t) * (np.sin(2 * np.pi * 2 * t) > 0.9), 44_100)
    return path


class LibloReceiver:
    def __init__(self, pyliblo3, port):
        self.frames = []
        self.server = pyliblo3.ServerThread(port)
        self.server.add_method(None, None, self._on)
        self.server.start()

    def _on(self, path, args, types, src):
        if path == "/dancer/frame":
            self.frames.append({"t": time.perf_counter()})
        if self.frames:
            self.frames[-1][path] = (types, args)

    def stop(self):
        self.server.stop()
        self.server.free()


@pytest.mark.timing
@pytest.mark.slow
def test_run_on_a_wav_file_streams_complete_bundles_and_records_after_sigterm(random_model_path, wav, tmp_path,
                                                                              oscdump_and_pyliblo3):
    dump_port, liblo_port = free_port(), free_port()
    dump_out = open(tmp_path / "dump.txt", "w")
    dump = subprocess.Popen(["oscdump", "-L", str(dump_port)], stdout=dump_out)
    liblo = LibloReceiver(oscdump_and_pyliblo3, liblo_port)
    record = tmp_path / "rec.npy"
    proc = subprocess.Popen(DANCER + ["run", "--model", str(random_model_path), "--audio", str(wav),
                                      "--osc-out", f"127.0.0.1:{dump_port}", "--osc-out", f"127.0.0.1:{liblo_port}",
                                      "--osc-in", f"127.0.0.1:{free_port()}", "--sigma-temperature", "1e-4",
                                      "--record", str(record)], env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        with no_gc_pauses():  # the receiver's arrival times are the measurement
            deadline = time.monotonic() + 60
            while len(liblo.frames) < 75 and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=5)
        stop_s = time.monotonic() - t_term
        stderr = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        time.sleep(0.2)
        liblo.stop()
        dump.terminate()
        dump.wait(5)
        dump_out.close()
    assert proc.returncode == 0, stderr
    assert stop_s < 1.0  # the contract: SIGTERM stops `run` within a second
    assert "event=stop" in stderr
    start = next(line for line in stderr.splitlines() if line.startswith("event=start"))
    assert start.split("features=")[1].split()[0] == "pulse_clarity,flux_low,flux_high"  # what /dancer/features carries

    frames = liblo.frames
    assert len(frames) >= 75
    for f in frames:  # every bundle complete: frame, 66-float pose, 22 joints, features
        assert f["/dancer/frame"][0] == "i" and f["/dancer/pose"][0] == "f" * 66
        assert all(f[f"/dancer/joint/{n}"][0] == "fff" for n in JOINTS) and f["/dancer/features"][0] == "fff"
        assert np.isfinite(f["/dancer/pose"][1]).all()
    idx = [f["/dancer/frame"][1][0] for f in frames]
    assert idx == list(range(idx[0], idx[0] + len(idx)))  # nothing lost on loopback
    gaps = np.diff([f["t"] for f in frames])
    # 30 Hz: mean interval within 3 %, and no gap of 3 frames even on a loaded shared CPU
    assert abs(gaps.mean() - 1 / 30) < 0.001 and gaps.max() < 0.1
    assert np.median(np.abs(gaps - 1 / 30)) < 0.004

    bundles = parse_oscdump((tmp_path / "dump.txt").read_text())
    assert len(bundles) >= len(frames) - 2  # liblo's own parser saw the same stream
    for b in bundles[:-1]:
        assert len(b) == 2 + 22 + 1 and b["/dancer/pose"][0] == "f" * 66 and len(b["/dancer/pose"][1]) == 66
    by_frame = {int(b["/dancer/frame"][1][0]): b for b in bundles}
    f0 = frames[5]
    np.testing.assert_allclose(by_frame[f0["/dancer/frame"][1][0]]["/dancer/pose"][1], f0["/dancer/pose"][1],
                               atol=2e-6)  # oscdump prints 6 decimals

    poses = np.load(record)
    feats = np.load(str(record)[:-4] + ".features.npy")
    assert poses.shape[1:] == (22, 3) and feats.shape == (len(poses), 3)
    assert len(poses) == idx[-1] + 1  # every emitted frame is in the recording
    np.testing.assert_allclose(poses[idx[-1]].reshape(-1), frames[-1]["/dancer/pose"][1], atol=1e-6)
    assert feats[:, 0].max() > 0  # the file's clicks made pulse clarity


@pytest.mark.timing
def test_run_on_noise_from_a_toml_config_with_y_up_and_no_joints(random_model_path, tmp_path, oscdump_and_pyliblo3):
    port = free_port()
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'model = "{random_model_path}"\naudio = "noise"\nosc_out = ["127.0.0.1:{port}"]\n'
                   f'osc_in = "127.0.0.1:{free_port()}"\nno_joints = true\nup = "y"\nunits = "mm"\nseconds = 1.5\n'
                   'sigma_temperature = 0.0001\n')
    with open(tmp_path / "dump.txt", "w") as out:
        dump = subprocess.Popen(["oscdump", "-L", str(port)], stdout=out)
        try:
            run = subprocess.run(DANCER + ["run", "--config", str(cfg)], env=ENV, capture_output=True, text=True,
                                 timeout=60)
            time.sleep(0.1)
        finally:
            dump.terminate()
            dump.wait(5)
    assert run.returncode == 0, run.stderr
    bundles = parse_oscdump((tmp_path / "dump.txt").read_text())
    assert 44 <= len(bundles) <= 46  # 1.5 s at 30 Hz
    assert all(set(b) == {"/dancer/frame", "/dancer/pose", "/dancer/features"} for b in bundles)
    pose = np.array(bundles[10]["/dancer/pose"][1]).reshape(22, 3)
    # millimetres: the random model's poses span metres around the origin, so values reach hundreds
    assert np.abs(pose).max() > 50


@pytest.mark.parametrize("argv,needle", [
    (["--osc-out", "localhost"], "HOST:PORT"),
    (["--audio", "/no/such/file.wav"], "file.wav"),
    (["--model", "__bad_model__"], "bad.onnx"),
    (["--temperature", "0"], "temperature"),
    (["--config", "__cfg__"], "unknown key 'colour'"),
    (["--prime", "__bad_prime__"], "prime.npy"),
    (["--audio", "mic", "--device", "no-such-microphone"], "no-such-microphone"),  # said by the capture child
])
def test_bad_input_exits_2_with_one_line(random_model_path, tmp_path, argv, needle):
    bad_model = tmp_path / "bad.onnx"
    bad_model.write_bytes(b"not a model")
    cfg = tmp_path / "bad.toml"
    cfg.write_text('colour = "blue"\n')
    prime = tmp_path / "prime.npy"
    np.save(prime, np.zeros((5, 7)))
    argv = [str(bad_model) if a == "__bad_model__" else str(cfg) if a == "__cfg__" else str(prime)
            if a == "__bad_prime__" else a for a in argv]
    if "--model" not in argv:
        argv = ["--model", str(random_model_path)] + argv
    run = subprocess.run(DANCER + ["run", "--seconds", "0.5", "--osc-in", f"127.0.0.1:{free_port()}"] + argv,
                         env=ENV, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dancer run: error:") and needle.split("/")[-1] in lines[0]
