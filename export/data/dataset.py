"""The dataset folder of the contract, as training tensors.

    DIR/manifest.json   {"fps": 30, "joints": [22 names], "recordings": [{"id", "motion", "audio",
                         "dancer", "stimulus", "split": "train|val|test"}, ...], optional "id", ...}
    DIR/motion/ID.npy   (T, 22, 3) float32 metres
    DIR/audio/NAME.wav  the music, aligned at t = 0

`load_dataset(DIR)` reads it: per recording the motion and the raw audio features aligned to motion
frames, `engine.features.align_to_frames(engine.features.extract(audio, sr), T)` (T, 3), cached in
DIR/features/ID.npy next to a key (audio file name, size, mtime, T) that marks it stale; another
feature set (`load_dataset(DIR, features=names)`, e.g. with the beat: (T, 5)) is cached in
DIR/features/ID.<name+name+...>.npy, its key naming the features.
`fit_norms(train recordings)` fits the normalisation of engine/normalise.py on the training split;
`SequenceDataset` serves overlapping training windows.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from engine import normalise
from engine.contract import FEATURE_NAMES, FPS, JOINT_SHAPE, MANIFEST_NAME, N_JOINTS, POSE_DIM, SPLITS
from engine.errors import UsageError

RECORDING_KEYS = ("id", "motion", "audio", "dancer", "stimulus", "split")
CACHE_DIR = "features"


@dataclass
class Recording:
    """One recording: motion (T, 22, 3) float32 metres, features (T, 3) float64 raw, aligned."""

    id: str
    motion: np.ndarray
    features: np.ndarray
    dancer: str
    stimulus: str
    split: str
    audio_path: Path

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])


@dataclass
class Norms:
    """What turns raw poses and features into model inputs (stored in checkpoints and models)."""

    pose_min: np.ndarray  # (66,) metres
    pose_max: np.ndarray  # (66,) metres
    feature_norm: list[dict]

    def frames(self, motion: np.ndarray, features: np.ndarray) -> np.ndarray:
        """motion (T, 22, 3) metres, features (T, 3) raw -> (T, 69) float32 model inputs."""
        poses = normalise.pose_to_unit(motion.reshape(-1, POSE_DIM), self.pose_min, self.pose_max)
        return np.concatenate([poses, normalise.apply_feature_norm(features, self.feature_norm)], axis=1)


@dataclass
class Dataset:
    path: Path
    id: str
    fps: int
    joints: list[str]
    recordings: list[Recording]
    manifest: dict = field(repr=False, default_factory=dict)
    feature_names: tuple = FEATURE_NAMES  # the columns of every recording's features

    def split(self, name: str) -> list[Recording]:
        return [r for r in self.recordings if r.split == name]

    def splits(self) -> dict[str, list[str]]:
        """{"train": [ids], "val": [ids], "test": [ids]}."""
        return {s: [r.id for r in self.split(s)] for s in SPLITS}


def _read_manifest(root: Path) -> dict:
    path = root / MANIFEST_NAME
    if not root.is_dir():
        raise UsageError(f"{root}: not a dataset folder (no such directory)")
    if not path.is_file():
        raise UsageError(f"{path}: missing; a dataset folder needs {MANIFEST_NAME}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path}: not readable JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(manifest, dict):
        raise UsageError(f"{path}: must hold a JSON object")
    for key in ("fps", "joints", "recordings"):
        if key not in manifest:
            raise UsageError(f"{path}: missing key {key!r}")
    if manifest["fps"] != FPS:
        raise UsageError(f"{path}: fps is {manifest['fps']!r}; the contract's motion is {FPS} Hz")
    if not isinstance(manifest["joints"], list) or len(manifest["joints"]) != N_JOINTS:
        raise UsageError(f"{path}: 'joints' must list {N_JOINTS} names")
    if not isinstance(manifest["recordings"], list) or not manifest["recordings"]:
        raise UsageError(f"{path}: 'recordings' must be a non-empty list")
    for i, rec in enumerate(manifest["recordings"]):
        if not isinstance(rec, dict):
            raise UsageError(f"{path}: recordings[{i}] is not an object")
        for key in RECORDING_KEYS:
            if key not in rec:
                raise UsageError(f"{path}: recordings[{i}] ({rec.get('id', '?')}) is missing key {key!r}")
        if rec["split"] not in SPLITS:
            raise UsageError(f"{path}: recording {rec['id']!r} has split {rec['split']!r}; use train, val or test")
    ids = [str(r["id"]) for r in manifest["recordings"]]
    if len(set(ids)) != len(ids):
        raise UsageError(f"{path}: recording ids are not unique")
    return manifest


def _load_motion(path: Path, rec_id: str) -> np.ndarray:
    if not path.is_file():
        raise UsageError(f"{path}: motion file of recording {rec_id!r} is missing")
    try:
        motion = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: not a readable .npy array ({str(exc).splitlines()[0]})") from None
    if motion.ndim != 3 or motion.shape[1:] != JOINT_SHAPE or motion.shape[0] < 2:
        raise UsageError(f"{path}: motion has shape {motion.shape}; expected (T >= 2, 22, 3)")
    if not np.all(np.isfinite(motion)):
        raise UsageError(f"{path}: motion contains NaN or Inf")
    return motion.astype(np.float32, copy=False)


def _audio_key(audio_path: Path, n_frames: int) -> dict:
    st = audio_path.stat()
    return {"audio": audio_path.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "n_frames": n_frames}


def _compute_features(audio_path: Path, n_frames: int, raw_cache: dict, names=FEATURE_NAMES) -> np.ndarray:
    """(n_frames, F) raw features `names` aligned to motion frames, computed by the engine's own
    code (engine.features.extract); one extraction per audio file per load."""
    from engine import audio_io, features  # lazy: a warm cache needs neither (nor numba's compile)

    if audio_path not in raw_cache:
        audio, sample_rate = audio_io.load_audio(str(audio_path))
        raw_cache[audio_path] = features.extract(audio, sample_rate, names=names)
    return np.asarray(features.align_to_frames(raw_cache[audio_path], n_frames), dtype=np.float64)


def _features_for(root: Path, rec_id: str, audio_path: Path, n_frames: int, raw_cache: dict,
                  names=FEATURE_NAMES) -> np.ndarray:
    if not audio_path.is_file():
        raise UsageError(f"{audio_path}: audio file of recording {rec_id!r} is missing")
    names = tuple(names)
    # one cache file per feature set: the 3 features keep ID.npy, another set gets ID.<names>.npy,
    # and its key names the features, so 3- and 5-feature runs on one dataset never read each other's
    stem = rec_id if names == FEATURE_NAMES else f"{rec_id}.{'+'.join(names)}"
    cache = root / CACHE_DIR / f"{stem}.npy"
    key_path = cache.with_suffix(".json")
    key = _audio_key(audio_path, n_frames)
    if names != FEATURE_NAMES:
        key["features"] = list(names)
    try:
        if cache.is_file() and key_path.is_file() and json.loads(key_path.read_text()) == key:
            cached = np.load(cache, allow_pickle=False)
            if cached.shape == (n_frames, len(names)):
                return cached.astype(np.float64, copy=False)
    except (OSError, ValueError):
        pass  # a damaged cache is recomputed
    feats = _compute_features(audio_path, n_frames, raw_cache, names)
    try:
        cache.parent.mkdir(exist_ok=True)
        tmp = cache.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(tmp, feats)
        os.replace(tmp, cache)
        key_path.write_text(json.dumps(key))
    except OSError:
        pass  # a read-only dataset still trains, it just recomputes next time
    return feats


def load_dataset(path: str | os.PathLike, progress: bool = False, features=FEATURE_NAMES) -> Dataset:
    """Read DIR (see the module docstring). UsageError, one line naming the file, when unusable.
    features: the feature names to compute (engine.features.ALL_FEATURE_NAMES holds the known ones)."""
    root = Path(path)
    manifest = _read_manifest(root)
    recordings: list[Recording] = []
    raw_cache: dict = {}
    items = manifest["recordings"]
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="features", unit="rec", leave=False)
    for rec in items:
        rec_id = str(rec["id"])
        motion = _load_motion(root / rec["motion"], rec_id)
        audio_path = root / rec["audio"]
        feats = _features_for(root, rec_id, audio_path, motion.shape[0], raw_cache, features)
        recordings.append(Recording(rec_id, motion, feats, str(rec["dancer"]), str(rec["stimulus"]),
                                    rec["split"], audio_path))
    return Dataset(root, str(manifest.get("id", root.name)), int(manifest["fps"]), list(manifest["joints"]),
                   recordings, manifest, tuple(features))


def fit_norms(train: list[Recording], features=FEATURE_NAMES, yaw_augment: bool = False) -> Norms:
    """Fit pose min-max and feature normalisation (of the feature names `features`) on the training
    recordings only. yaw_augment: the pose range of every heading (export.data.augment.yaw_range), for
    training on windows rotated about the vertical."""
    if not train:
        raise UsageError("the dataset has no recordings with split 'train'")
    poses = np.concatenate([r.motion.reshape(-1, POSE_DIM) for r in train])
    if yaw_augment:
        from export.data.augment import yaw_range
        pose_min, pose_max = yaw_range(poses)
    else:
        pose_min, pose_max = normalise.fit_pose_norm(poses)
    feature_norm = normalise.fit_feature_norm(np.concatenate([r.features for r in train]), features)
    return Norms(pose_min, pose_max, feature_norm)


class SequenceDataset:  # a map-style dataset for torch's DataLoader; torch is imported here only when used
    """Overlapping windows of `seq_len` frames, every `stride` frames, from each recording.

    Item i -> (input (seq_len, 69) float32, target (seq_len, 66) float32): the input row t is the
    normalised pose and normalised features at frame s + t, the target row t the normalised pose at
    frame s + t + 1. A recording of T frames gives floor((T - seq_len - 1) / stride) + 1 windows
    (none when T <= seq_len). At stride 1 an 1800-frame recording gives 1500 windows, so the 47
    training recordings of a 54-recording dataset (2 test, 5 val) give 70 500 sequences; the paper's
    78 000 is 52 x 1500, i.e. it counted train and validation recordings together.

    Memory: one (T, 69) float32 array per recording; windows are views into it (no copies until
    the DataLoader stacks a batch).
    """

    def __init__(self, recordings: list[Recording], seq_len: int = 300, stride: int = 1, norms: Norms | None = None,
                 yaw_augment: bool = False):
        if seq_len < 1 or stride < 1:
            raise UsageError(f"seq_len ({seq_len}) and stride ({stride}) must be at least 1")
        if norms is None:
            raise ValueError("SequenceDataset needs the norms fitted on the training split")
        import torch  # lazy: `dancer dataset` reads and checks folders without the training extra

        self.seq_len, self.stride = seq_len, stride
        self.frames = [torch.from_numpy(norms.frames(r.motion, r.features)) for r in recordings]
        # yaw_augment: each item is its window rotated about the vertical by an angle drawn
        # uniformly from torch's global generator (export/data/augment.py), so the poses are kept in metres
        self.yaw_augment = bool(yaw_augment)
        if yaw_augment:
            self.metres = [torch.from_numpy(r.motion.reshape(-1, POSE_DIM).astype(np.float32)) for r in recordings]
            self.pose_lo = torch.as_tensor(norms.pose_min, dtype=torch.float32)
            self.pose_span = torch.as_tensor(normalise.pose_span(norms.pose_min, norms.pose_max), dtype=torch.float32)
        self.ids = [r.id for r in recordings]
        self.index: list[tuple[int, int]] = []
        for i, frames in enumerate(self.frames):
            self.index += [(i, s) for s in range(0, frames.shape[0] - seq_len, stride)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> tuple["torch.Tensor", "torch.Tensor"]:
        rec, start = self.index[i]
        frames = self.frames[rec]
        if self.yaw_augment:
            import torch

            from export.data.augment import rotate_yaw
            theta = float(torch.rand(()) * 2 * math.pi - math.pi)
            poses = rotate_yaw(self.metres[rec][start:start + self.seq_len + 1], theta)
            units = (poses - self.pose_lo) / self.pose_span
            x = torch.cat([units[:-1], frames[start:start + self.seq_len, POSE_DIM:]], dim=1)
            return x, units[1:]
        return frames[start:start + self.seq_len], frames[start + 1:start + self.seq_len + 1, :POSE_DIM]


def with_features_of(recordings: list[Recording], donors: list[Recording]) -> list[Recording]:
    """Copies of `recordings` whose features come from another recording (shuffled-audio negatives).

    Recording i takes donor (i + 1) mod n's features, tiled or cut to its own length; with a single
    recording it takes its own features rolled by half its length, so the audio no longer matches.
    """
    from dataclasses import replace

    out = []
    for i, rec in enumerate(recordings):
        if len(donors) > 1:
            donor = donors[(i + 1) % len(donors)]
            if donor.id == rec.id:
                donor = donors[(i + 2) % len(donors)]
            feats = np.resize(donor.features, (rec.n_frames, donor.features.shape[1]))
        else:
            feats = np.roll(rec.features, rec.n_frames // 2, axis=0)
        out.append(replace(rec, features=feats))
    return out
