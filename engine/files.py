"""Output files that appear whole or not at all."""

from __future__ import annotations

import contextlib
import os
import tempfile

from engine.errors import UsageError


@contextlib.contextmanager
def atomic_output(path: str, what: str = "--out"):
    """Yields a temporary path in path's folder; on success it is renamed onto path (os.replace),
    on any error it is removed. An unwritable folder is a UsageError naming path."""
    folder = os.path.dirname(os.path.abspath(path))
    suffix = os.path.splitext(path)[1]
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=suffix + ".tmp", dir=folder)
        os.close(fd)
    except OSError as exc:
        raise UsageError(f"{what} {path}: cannot write ({exc.strerror or exc})") from None
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a written file should read like any other
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise UsageError(f"{what} {path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        _remove(tmp)
        raise


def beside(path: str, suffix: str) -> str:
    """The file that goes with a BVH: take.bvh -> take<suffix> (take.wav, take.features.npy); a name
    without .bvh gets the suffix appended."""
    return (path[:-4] if path.lower().endswith(".bvh") else path) + suffix


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)
