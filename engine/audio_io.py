"""Audio files in and out, via soundfile (libsndfile: WAV, FLAC, OGG/Vorbis, MP3 where libsndfile has it).

`load_audio` turns every way a file can be unusable (missing, a directory, not audio, zero frames,
truncated or corrupt) into one `UsageError` naming the file, so the CLI exits 2 with one line.
"""

from __future__ import annotations

import os

import numpy as np
import soundfile

from engine.errors import UsageError

WAV_SUBTYPE = "PCM_16"  # what write_wav stores: 16-bit PCM, the common denominator of audio tools


def load_audio(path) -> tuple[np.ndarray, int]:
    """Read an audio file. Returns (audio, sample_rate): float64 in [-1, 1], (N,) for mono or (N, C)."""
    name = os.fspath(path)
    if not os.path.exists(name):
        raise UsageError(f"{name}: no such file")
    if os.path.isdir(name):
        raise UsageError(f"{name}: is a directory, not an audio file")
    if os.path.getsize(name) == 0:
        raise UsageError(f"{name}: empty file (0 bytes), not audio")
    try:
        with soundfile.SoundFile(name) as f:
            sample_rate = int(f.samplerate)
            audio = f.read(dtype="float64", always_2d=True)
    except soundfile.LibsndfileError as exc:
        reason = str(exc).splitlines()[0] if str(exc) else "unknown format"
        reason = reason.split("': ", 1)[-1].rstrip(".")  # libsndfile repeats the path; keep the cause
        raise UsageError(f"{name}: not a readable audio file ({reason})") from None
    except (RuntimeError, OSError, ValueError) as exc:
        raise UsageError(f"{name}: cannot read audio ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    if audio.shape[0] == 0:
        raise UsageError(f"{name}: audio file has 0 frames")
    if sample_rate <= 0:
        raise UsageError(f"{name}: invalid sample rate {sample_rate}")
    if audio.shape[1] == 1:
        audio = audio[:, 0]
    return np.ascontiguousarray(audio), sample_rate


def write_wav(path, audio, sample_rate: int, subtype: str = WAV_SUBTYPE) -> None:
    """Write (N,) or (N, C) float audio in [-1, 1] as a WAV file (16-bit PCM unless subtype says
    otherwise, e.g. "FLOAT" for lossless float32). Values outside [-1, 1] are clipped first."""
    a = np.asarray(audio, dtype=np.float64)
    if a.ndim not in (1, 2) or a.shape[0] == 0:
        raise ValueError(f"audio must be non-empty (N,) or (N, C), got shape {a.shape}")
    if subtype.startswith("PCM"):
        a = np.clip(a, -1.0, 1.0)
    soundfile.write(os.fspath(path), a, int(sample_rate), subtype=subtype, format="WAV")
