"""Rendering MIDI to audio with the fluidsynth command line and the GM soundfont.

fluidsynth's fast render (-F) plays the file as fast as the CPU allows and writes 32-bit float
(-O float), so nothing is dithered or clipped on the way; the same MIDI gives the same samples
(checked by tests/export/test_corpus.py). The stereo result is mixed to mono, cut or padded to
the song's exact length and peak-normalised to PEAK_DBFS, then stored as 16-bit PCM.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import soundfile

from engine.contract import SAMPLE_RATE
from engine.errors import UsageError

SOUNDFONT_PATH = Path("/usr/share/sounds/sf2/FluidR3_GM.sf2")  # Debian's fluid-soundfont-gm (MIT)
SAMPLE_RATE_HZ = SAMPLE_RATE  # Hz: the engine's own rate (engine.contract), so the clean files need no resampling
FLUIDSYNTH_GAIN = 0.5  # fluidsynth's master gain; the float output is normalised afterwards anyway
PEAK_DBFS = -1.0  # the clean file's peak, dB re full scale


def fluidsynth_path() -> str | None:
    return shutil.which("fluidsynth")


def check_tools() -> None:
    """UsageError naming what is missing (fluidsynth, the soundfont) and how to get it."""
    if fluidsynth_path() is None:
        raise UsageError("fluidsynth is not installed: apt-get install fluidsynth fluid-soundfont-gm (or bash scripts/setup.sh)")
    if not SOUNDFONT_PATH.is_file():
        raise UsageError(f"soundfont {SOUNDFONT_PATH} is missing: apt-get install fluid-soundfont-gm")


def render_midi(midi_path: Path, n_samples: int, sample_rate: int = SAMPLE_RATE_HZ) -> np.ndarray:
    """Render a MIDI file. Returns (n_samples,) float64 mono at `sample_rate`, un-normalised."""
    check_tools()
    with tempfile.TemporaryDirectory(prefix="corpus-render-") as tmp:
        out = os.path.join(tmp, "out.wav")
        cmd = [fluidsynth_path(), "-n", "-i", "-q", "-g", str(FLUIDSYNTH_GAIN), "-r", str(sample_rate),
               "-T", "wav", "-O", "float", "-F", out, str(SOUNDFONT_PATH), str(midi_path)]
        proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0 or not os.path.exists(out):
            raise RuntimeError(f"fluidsynth failed on {midi_path} (rc {proc.returncode}): {proc.stderr.strip()[:300]}")
        audio, sr = soundfile.read(out, dtype="float64", always_2d=True)
    if sr != sample_rate:
        raise RuntimeError(f"fluidsynth wrote {sr} Hz, asked for {sample_rate}")
    mono = audio.mean(axis=1)
    if len(mono) >= n_samples:
        return mono[:n_samples]
    return np.concatenate([mono, np.zeros(n_samples - len(mono))])


def normalise_peak(audio: np.ndarray, peak_dbfs: float = PEAK_DBFS) -> np.ndarray:
    """Scale so that max |audio| is `peak_dbfs` (silence stays silence)."""
    peak = float(np.max(np.abs(audio))) if audio.size else 0.0
    return audio if peak == 0.0 else audio * (10.0 ** (peak_dbfs / 20.0) / peak)
