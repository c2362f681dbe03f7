"""What the tests that start `dancer` as a process share: the command, its environment, free ports."""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import socket
import subprocess
import sys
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
