"""Recordings of what the engine emitted: growing .npy files (`dancer run --record`) or memory (`dancer demo`).

`Recorder(OUT)` writes the emitted poses as OUT.npy, float32 (T, 22, 3) metres, and the features
the steps used as OUT.features.npy, float32 (T, F), F the model's feature count (3, or 5 with the
beat). Each file's header is rewritten in place (fixed size, padded) after its frames are
appended and flushed, once a second and at exit: a file cut off at any moment is still a valid
.npy holding the frames of its last header update.
"""

from __future__ import annotations

import os
import time

import numpy as np

from engine.contract import JOINT_SHAPE
from engine.errors import UsageError

RECORD_FLUSH_S = 1.0  # seconds between .npy header updates
NPY_HEADER_BYTES = 128  # fixed header size of the recordings, room for any frame count


class NpyAppender:
    """A growing float32 .npy of shape (T, *row_shape): append rows, header rewritten in place."""

    def __init__(self, path: str | os.PathLike, row_shape: tuple[int, ...]):
        self.path = str(path)
        self.row_shape = tuple(row_shape)
        self.count = 0
        self.written = 0
        try:
            self.file = open(self.path, "wb")
        except OSError as exc:
            raise UsageError(f"--record {self.path}: cannot write ({exc.strerror})") from None
        self._pending: list[bytes] = []
        self._write_header()

    def _write_header(self) -> None:
        shape = (self.written,) + self.row_shape
        text = "{'descr': '<f4', 'fortran_order': False, 'shape': %r, }" % (shape,)
        body = text.ljust(NPY_HEADER_BYTES - 10 - 1) + "\n"
        header = b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body.encode("latin1")
        assert len(header) == NPY_HEADER_BYTES
        self.file.seek(0)
        self.file.write(header)
        self.file.seek(0, os.SEEK_END)

    def append(self, row) -> None:
        self._pending.append(np.asarray(row, "<f4").reshape(self.row_shape).tobytes())
        self.count += 1

    def flush(self) -> None:
        if self._pending:
            self.file.write(b"".join(self._pending))
            self._pending.clear()
            self.file.flush()
            self.written = self.count
            self._write_header()  # only after the data it describes is on disk
            self.file.flush()

    def close(self) -> None:
        self.flush()
        self.file.close()


class Recorder:
    """Poses (T, 22, 3) metres to OUT.npy and features (T, F) to OUT.features.npy (F: the model's, 3 or 5)."""

    def __init__(self, path: str, n_features: int = 3):
        path = path if path.endswith(".npy") else path + ".npy"
        self.path = path
        self.features_path = path[:-4] + ".features.npy"
        self._start(NpyAppender(path, JOINT_SHAPE), NpyAppender(self.features_path, (int(n_features),)))

    def _start(self, poses, feats, *others) -> None:
        """The appenders: poses and feats get a row per frame; all (others too) are flushed together."""
        self.poses, self.feats = poses, feats
        self._files = (poses, feats, *others)
        self._last_flush = time.monotonic()

    def append(self, pose, feats) -> None:
        """pose (66,) metres, feats (F,) raw: one emitted frame."""
        self.poses.append(pose)
        self.feats.append(feats)
        now = time.monotonic()
        if now - self._last_flush >= RECORD_FLUSH_S:
            self.flush()
            self._last_flush = now

    def flush(self) -> None:
        for f in self._files:
            f.flush()

    def close(self) -> None:
        for f in self._files:
            f.close()


class MemoryRecorder:
    """The emitted frames kept in memory: .poses [(66,) float32 metres], .features [(F,) float32]."""

    def __init__(self):
        self.poses, self.features = [], []

    def append(self, pose, feats) -> None:
        self.poses.append(np.asarray(pose, np.float32).copy())
        self.features.append(np.asarray(feats, np.float32).copy())
