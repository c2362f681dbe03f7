"""dancer's realtime side: features, onnxruntime step, sampler, audio in, OSC, clock, CLI.

Never imports torch: a live daemon needs only onnxruntime, numpy, scipy, numba, sounddevice and
soundfile. It encodes and decodes OSC itself (osc_out, control); python-osc is a test tool only.
"""

import os as _os
import sys as _sys
import tempfile as _tempfile
from pathlib import Path as _Path


def numba_cache_dir() -> str:
    """Where numba caches the compiled kernels when NUMBA_CACHE_DIR is not set: the checkout's
    .numba_cache when this package runs from a writable checkout (pyproject.toml beside it), else a
    per-user folder in the temporary directory (an installed, read-only package)."""
    root = _Path(__file__).resolve().parent.parent
    if (root / "pyproject.toml").is_file() and _os.access(root, _os.W_OK):
        return str(root / ".numba_cache")
    return _os.path.join(_tempfile.gettempdir(), f"dancer-numba-{_os.getuid()}")


if not _os.environ.get("NUMBA_CACHE_DIR"):
    # set before any engine module imports numba; child processes (the capture child) inherit it
    _os.environ["NUMBA_CACHE_DIR"] = numba_cache_dir()
    if "numba" in _sys.modules:  # imported before engine: its config has been read already
        _sys.modules["numba"].config.CACHE_DIR = _os.environ["NUMBA_CACHE_DIR"]
