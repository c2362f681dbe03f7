"""A growing 16-bit PCM WAV whose sizes are rewritten in place: readable at any moment.

The same scheme as engine/recorder.py's .npy files: samples are appended and written, and only
then are the RIFF and data chunk sizes in the 44-byte header rewritten, so a file cut off at any
moment (SIGKILL) is a valid WAV holding every sample of its last header update.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from engine.errors import UsageError

WAV_HEADER_BYTES = 44  # RIFF + fmt (16 bytes of PCM format) + data chunk header
PCM_BITS = 16
PCM_FULL_SCALE = 32768  # int16 steps per 1.0: audio read from a 16-bit file (k / 32768) maps back to k exactly
_RIFF_SIZE_AT, _DATA_SIZE_AT = 4, 40  # byte offsets of the two sizes in the header


def wav_header(sample_rate: int, channels: int, data_bytes: int) -> bytes:
    """The canonical 44-byte PCM WAV header for data_bytes of 16-bit samples."""
    block = channels * PCM_BITS // 8
    return (b"RIFF" + struct.pack("<I", WAV_HEADER_BYTES - 8 + data_bytes) + b"WAVE"
            + b"fmt " + struct.pack("<IHHIIHH", 16, 1, channels, sample_rate, sample_rate * block, block, PCM_BITS)
            + b"data" + struct.pack("<I", data_bytes))


def to_pcm16(block: np.ndarray) -> bytes:
    """float audio (n, C) in [-1, 1] (clipped to int16's range; NaN -> 0) -> interleaved little-endian int16 bytes."""
    a = np.nan_to_num(np.asarray(block, np.float64), nan=0.0, posinf=1.0, neginf=-1.0)
    return np.clip(np.round(a * PCM_FULL_SCALE), -PCM_FULL_SCALE, PCM_FULL_SCALE - 1).astype("<i2").tobytes()


class WavAppender:
    """append(block (n, C) float) buffers; flush() writes the samples, then the header's sizes."""

    def __init__(self, path, sample_rate: int, channels: int, what: str = "--record"):
        self.path = os.fspath(path)
        self.sample_rate, self.channels = int(sample_rate), int(channels)
        self.samples = 0  # sample frames on disk
        self._pending: list[bytes] = []
        self._pending_samples = 0
        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise UsageError(f"{what} {self.path}: cannot write ({exc.strerror})") from None
        os.write(self.fd, wav_header(self.sample_rate, self.channels, 0))

    def append(self, block) -> None:
        block = np.asarray(block)
        block = block[:, None] if block.ndim == 1 else block
        if block.ndim != 2 or block.shape[1] != self.channels:
            return  # not this source's audio (the feature stream rejects it too)
        self._pending.append(to_pcm16(block))
        self._pending_samples += len(block)

    def flush(self) -> None:
        if not self._pending:
            return
        os.write(self.fd, b"".join(self._pending))
        self._pending.clear()
        self.samples += self._pending_samples
        self._pending_samples = 0
        data_bytes = self.samples * self.channels * PCM_BITS // 8
        os.pwrite(self.fd, struct.pack("<I", WAV_HEADER_BYTES - 8 + data_bytes), _RIFF_SIZE_AT)
        os.pwrite(self.fd, struct.pack("<I", data_bytes), _DATA_SIZE_AT)

    def close(self) -> None:
        if self.fd is not None:
            self.flush()
            os.close(self.fd)
            self.fd = None
