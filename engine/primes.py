"""Priming motions: one file (`--prime FILE.npy`) or a folder chosen live by index (`--primes DIR`).

Nothing received over OSC names a file: the folder is given on the command line, its `*.npy`
files are read once at start-up in sorted name order, and OSC (`/dancer/prime i`) picks one by
its index.

Each prime is run through the model at start-up (a few hundred steps each), and the state after
it kept, so switching at run time is a state copy that never delays a frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.contract import JOINT_SHAPE, POSE_DIM
from engine.errors import UsageError

MAX_PRIMES = 64  # start-up time grows with each (one model pass over each prime)


def load_prime(path: str) -> tuple[np.ndarray, None]:
    """FILE.npy (T, 22, 3) or (T, 66) metres, finite -> (poses (T, 66) float64 metres, None)."""
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--prime {path}: cannot read as .npy ({exc})") from None
    if array.ndim == 3 and array.shape[1:] == JOINT_SHAPE:
        array = array.reshape(len(array), POSE_DIM)
    if array.ndim != 2 or array.shape[1] != POSE_DIM or len(array) < 1:
        raise UsageError(f"--prime {path}: need (T, 22, 3) or (T, 66) metres, got {array.shape}")
    if not np.isfinite(array).all():
        raise UsageError(f"--prime {path}: contains NaN or Inf")
    return array.astype(np.float64), None


def load_primes(folder: str) -> list[tuple[str, np.ndarray, None]]:
    """DIR -> [(file name, poses (T, 66) metres float64, None)] in sorted name order."""
    path = Path(folder)
    if not path.is_dir():
        raise UsageError(f"--primes {folder}: not a folder")
    files = sorted(p for p in path.iterdir() if p.suffix == ".npy" and p.is_file())
    if not files:
        raise UsageError(f"--primes {folder}: no .npy files in it")
    if len(files) > MAX_PRIMES:
        raise UsageError(f"--primes {folder}: {len(files)} files, at most {MAX_PRIMES}")
    out = []
    for f in files:
        poses, feats = load_prime(str(f))
        out.append((f.name, poses, feats))
    return out


class PrimeBank:
    """The primes' snapshots, computed with the engine's own model and sampler.

    engine: engine.loop.Engine. primes: load_primes() output. The engine's current prime and
    state are left as they were. entries: one engine.loop.PrimeState per prime.
    """

    def __init__(self, engine, primes: list):
        self.names = [name for name, _, _ in primes]
        keep = engine.prime_state()
        self.entries = [engine.set_prime(poses, feats) for _, poses, feats in primes]
        engine.restore_prime(keep)
        self.current = None

    def __len__(self) -> int:
        return len(self.entries)

    def select(self, engine, index: int) -> None:
        """Switch to prime `index` and restore its snapshot; ValueError when out of range."""
        if not 0 <= index < len(self.entries):
            raise ValueError(f"prime {index} out of range: {len(self.entries)} primes (0-{len(self.entries) - 1})")
        engine.restore_prime(self.entries[index])
        self.current = index
