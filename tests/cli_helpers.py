"""What the tests that start `dancer` as a process share: the command, its environment, free ports."""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DANCER = [sys.executable, "-m", "engine.cli"]  # the same interpreter as the tests, whatever venv that is
ENV = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache")))


def free_port() -> int:
    """A UDP port on 127.0.0.1 that nothing was bound to a moment ago."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def stop_process(proc, timeout_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL if it has not gone after timeout_s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)


def start_engine(model_path, *extra, env=None):
    """`dancer run` on noise streaming to a fresh receiving socket.

    -> (process, receiving socket (0.2 s timeout), control port). stderr is piped as text.
    """
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    ctl = free_port()
    proc = subprocess.Popen(DANCER + ["run", "--model", str(model_path), "--audio", "noise",
                                      "--osc-out", f"127.0.0.1:{rx.getsockname()[1]}", "--osc-in", f"127.0.0.1:{ctl}",
                                      *extra], env=env or ENV, stderr=subprocess.PIPE, text=True)
    return proc, rx, ctl


@contextlib.contextmanager
def no_gc_pauses():
    """While a test takes arrival times in this process: no cyclic garbage collection.

    A full collection of pytest's heap (torch and every earlier test's objects) stops whichever
    thread triggers it, a receiver's callback included, for ~0.1-0.2 s: seen in CI as a 173 ms
    "gap" in a stream whose sender never paused. Reference counting still frees everything.
    """
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


class FrameReceiver:
    """Datagrams from `rx` on a thread of its own, each stamped with time.perf_counter() on arrival.

    on_packet(t, messages) gets the arrival time and {address: args} of the packet (bundles
    flattened). The thread asks for SCHED_FIFO so that its own wake-ups do not add to the timing it
    measures (with a flooder and an engine on two cores a normal thread wakes up to ~1 ms late);
    `precise` says whether it got it. Use with no_gc_pauses / the `no_gc` fixture.
    """

    def __init__(self, rx, on_packet):
        self.rx, self.on_packet = rx, on_packet
        self.precise = None
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        from engine.control import parse_packet
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))  # this thread only (Linux)
            self.precise = True
        except (AttributeError, OSError):
            self.precise = False
        while not self._done.is_set():
            try:
                data = self.rx.recv(65536)
            except socket.timeout:
                continue
            t = time.perf_counter()
            self.on_packet(t, {a: v for a, _, v in parse_packet(data)})

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._done.set()
        self._thread.join(2)
