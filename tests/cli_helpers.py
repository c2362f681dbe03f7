"""What the tests that start `dancer` as a process share: the command, its environment, free ports."""

from __future__ import annotations

import os
import socket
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
