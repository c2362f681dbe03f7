"""A folder of priming motions, chosen live by index (`dancer run --primes DIR`, `/dancer/prime i`).

Nothing received over OSC names a file: the folder is given on the command line, its `*.npy`
files are read once at start-up in sorted name order, and OSC picks one by its index.

Each prime is run through the model at start-up (a few hundred steps each), and the state after
it kept, so switching at run time is a state copy that never delays a frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.errors import UsageError

MAX_PRIMES = 64  # start-up time grows with each (one model pass over each prime)


def load_primes(folder: str) -> list[tuple[str, np.ndarray, None]]:
    """DIR -> [(file name, poses (T, 66) metres float64, None)] in sorted name order."""
    from engine.run import load_prime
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
    state are left as they were.
    """

    def __init__(self, engine, primes: list):
        self.names = [name for name, _, _ in primes]
        keep = self._capture(engine)
        self.entries = []
        for _, poses, feats in primes:
            engine.prime_poses = np.asarray(poses, np.float64).reshape(-1, 66)
            engine.prime_features = (np.tile(engine.silence, (len(engine.prime_poses), 1)) if feats is None
                                     else np.asarray(feats, np.float64).reshape(-1, 3))
            if hasattr(engine, "offsets"):
                from engine.loop import prime_offsets
                engine.offsets = prime_offsets(len(engine.prime_poses), engine.dancers)
            engine.prime()
            self.entries.append(self._capture(engine))
        self._restore(engine, keep)
        self.current = None

    @staticmethod
    def _capture(engine) -> dict:
        out = {"prime_poses": engine.prime_poses, "prime_features": engine.prime_features,
               "_snapshot": engine._snapshot}
        if hasattr(engine, "offsets"):
            out["offsets"] = engine.offsets
        return out

    @staticmethod
    def _restore(engine, entry: dict) -> None:
        for key, value in entry.items():
            setattr(engine, key, value)
        state, poses = engine._snapshot
        engine.model.state = state
        engine.last_pose = np.array(poses[0] if np.ndim(poses) == 2 and len(poses) == 1 else poses)
        engine.follow_index = 0

    def __len__(self) -> int:
        return len(self.entries)

    def select(self, engine, index: int) -> None:
        """Switch to prime `index` and restore its snapshot; ValueError when out of range."""
        if not 0 <= index < len(self.entries):
            raise ValueError(f"prime {index} out of range: {len(self.entries)} primes (0-{len(self.entries) - 1})")
        self._restore(engine, self.entries[index])
        self.current = index
