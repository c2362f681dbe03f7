"""A tiny contract-format dataset folder for the training tests (written by the test, no synth needed).

Each recording: `frames` frames of a 22-joint figure whose arms swing with an amplitude that follows
the loudness of its own WAV (a click track with loud and quiet halves), so the audio carries
information about the motion. Audio: mono 16-bit WAV at 44.1 kHz, as long as the motion.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import soundfile as sf

SAMPLE_RATE = 44_100
FPS = 30
JOINTS = ["head", "neck", "l_shoulder", "l_elbow", "l_wrist", "l_hand", "r_shoulder", "r_elbow", "r_wrist",
          "r_hand", "t10", "root", "l_hip", "l_knee", "l_ankle", "l_foot", "l_toe", "r_hip", "r_knee",
          "r_ankle", "r_foot", "r_toe"]


def _audio(seconds: float, rng: np.random.Generator, tempo_hz: float) -> tuple[np.ndarray, np.ndarray]:
    n = int(seconds * SAMPLE_RATE)
    loud = np.where(np.arange(n) < n // 2, 1.0, 0.2) if rng.random() < 0.5 else np.where(np.arange(n) < n // 2, 0.2, 1.0)
    audio = 0.01 * rng.standard_normal(n)
    period = int(SAMPLE_RATE / tempo_hz)
    click = np.exp(-np.arange(600) / 80.0) * np.sin(2 * np.pi * 80 * np.arange(600) / SAMPLE_RATE)
    for start in range(0, n - 600, period):
        audio[start:start + 600] += 0.8 * click
    audio = audio * loud
    return audio, loud[:: SAMPLE_RATE // FPS]


def write_tiny_dataset(out: Path, splits=("train",) * 4 + ("val",) * 2 + ("test",), frames: int = 120,
                       seed: int = 0) -> Path:
    out = Path(out)
    (out / "motion").mkdir(parents=True, exist_ok=True)
    (out / "audio").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.5, 0.5, (22, 3)) * np.array([0.4, 0.3, 1.6])
    base[11] = 0.0  # the root
    recordings = []
    for i, split in enumerate(splits):
        rec_id = f"r{i:02d}"
        tempo = 2.0 + 0.25 * i
        audio, loud = _audio(frames / FPS, rng, tempo)
        t = np.arange(frames) / FPS
        amp = 0.05 + 0.15 * np.resize(loud, frames)
        motion = np.repeat(base[None], frames, axis=0).astype(np.float64)
        swing = amp * np.sin(2 * np.pi * tempo * t + rng.uniform(0, 2 * np.pi))
        for j in (3, 4, 5, 7, 8, 9):
            motion[:, j, 0] += swing * (1 if j < 6 else -1)
            motion[:, j, 2] += 0.5 * swing
        motion += 0.002 * rng.standard_normal(motion.shape)
        motion[:, 11] = 0.0
        np.save(out / "motion" / f"{rec_id}.npy", motion.astype(np.float32))
        sf.write(out / "audio" / f"{rec_id}.wav", audio.astype(np.float32), SAMPLE_RATE, subtype="PCM_16")
        recordings.append({"id": rec_id, "motion": f"motion/{rec_id}.npy", "audio": f"audio/{rec_id}.wav",
                           "dancer": f"d{i % 2}", "stimulus": f"s{i}", "split": split})
    manifest = {"id": "tiny", "fps": FPS, "joints": JOINTS, "recordings": recordings}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return out


# the learning rate the tests' learning thresholds were set with (the recipe's defaults are for 30 epochs)
FAST_TRAIN_ARGS = ["--preset", "small", "--seq-len", "20", "--stride", "5", "--batch-size", "8", "--seed", "3",
                   "--lr", "2e-3", "--lr-decay", "1.0", "--free-run-stages", "0"]


def train_run(data, out, *extra) -> int:
    """`dancer train` in-process on DATA into OUT with the fast test settings; -> exit status."""
    from engine import cli
    return cli.main(["train", "--data", str(data), "--out", str(out), *FAST_TRAIN_ARGS, *extra])


def read_metrics(out: Path) -> list[dict]:
    """OUT/metrics.csv as one dict per epoch (strings)."""
    import csv
    with (Path(out) / "metrics.csv").open() as f:
        return list(csv.DictReader(f))
