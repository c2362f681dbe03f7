"""`dancer generate`: a dance to an audio file, offline, as fast as the model steps.

The same Engine step as `dancer run` (model, sampler, prime, bad-output handling), fed the file's
features aligned to the frames exactly as the live loop sees them (`align_to_frames`), with no
clock. Writes MOTION.npy, float32 (T, 22, 3) metres, T = floor(duration * 30), and the features
each frame used next to it as MOTION.features.npy, float32 (T, F) (the model's features: 3, or 5 with the beat).
`--out MOTION.bvh` writes a BVH on the model's skeleton instead (engine/bvh.py; `--units`, `--up`),
the features beside it and the song as MOTION.wav, aligned at frame 0 (engine/song_wav.py).
"""

from __future__ import annotations

import argparse

import numpy as np

from engine.contract import FPS, JOINT_SHAPE, MODES
from engine.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--model", help="ONNX model (default: the shipped models/default.onnx)")
    a("--audio", required=True, help="audio FILE to dance to")
    a("--out", required=True, metavar="MOTION.npy|MOTION.bvh",
      help="output motion: .npy (T, 22, 3) float32 metres, or .bvh (with the song beside it as MOTION.wav)")
    a("--units", choices=("cm", "m", "mm"), default="cm", help="BVH units (default cm)")
    a("--up", choices=("y", "z"), default="y", help="BVH up axis (default y, the BVH convention)")
    a("--mode", choices=MODES[::-1], default="generate")  # generate first: the default
    a("--prime", metavar="FILE.npy", help="priming motion (T, 22, 3) or (T, 66) metres (default: the model's)")
    a("--seed", type=int, default=0)
    a("--temperature", type=float, default=1.0)
    a("--sigma-temperature", type=float, default=1.0)
    a("--threads", type=int, default=1)


def generate(model, audio: np.ndarray, sample_rate: int, mode: str = "generate", seed: int = 0,
             temperature: float = 1.0, sigma_temperature: float = 1.0, prime=None, progress: bool = False):
    """-> (motion (T, 22, 3) float32 metres, features (T, F) float32 as used per frame, F the model's)."""
    from engine import features
    from engine.build import build_engine

    feats = features.extract(audio, sample_rate, names=model.features)
    n_frames = int(len(audio) * FPS // sample_rate)
    aligned = features.align_to_frames(feats, n_frames)
    engine = build_engine(model, seed=seed, mode=mode, temperature=temperature,
                          sigma_temperature=sigma_temperature, prime=prime, warm_up=False)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_frames, unit="frame", desc="generate", leave=False)
    poses = engine.run_offline(aligned, progress=bar)
    if bar is not None:
        bar.close()
    return poses.reshape(-1, *JOINT_SHAPE), aligned.astype(np.float32)


def main(args: argparse.Namespace) -> int:
    from engine.audio_io import load_audio
    from engine.model_files import load_model
    from engine.primes import load_prime

    if not args.temperature > 0 or not args.sigma_temperature >= 0:
        raise UsageError("--temperature must be > 0 and --sigma-temperature >= 0")
    bvh = args.out.lower().endswith(".bvh")
    out = args.out if bvh or args.out.endswith(".npy") else args.out + ".npy"
    if bvh:
        _check_writable(out)  # before minutes of stepping, not after
    prime = load_prime(args.prime) if args.prime else None
    model = load_model(args.model, threads=args.threads)
    audio, sr = load_audio(args.audio)
    motion, feats = generate(model, audio, sr, mode=args.mode, seed=args.seed, temperature=args.temperature,
                             sigma_temperature=args.sigma_temperature, prime=prime, progress=True)
    if bvh:
        return _write_bvh(out, args, model, motion, feats, audio, sr)
    try:
        np.save(out, motion)
        np.save(out[:-4] + ".features.npy", feats)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write ({exc.strerror})") from None
    print(f"wrote {out} ({len(motion)} frames, {len(motion) / FPS:.1f} s) and {out[:-4]}.features.npy")
    return 0


def _check_writable(path: str) -> None:
    import os
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
        raise UsageError(f"--out {path}: cannot write (no writable folder {folder})")


def _write_bvh(out: str, args, model, motion, feats, audio, sr) -> int:
    """MOTION.bvh on the model's skeleton, MOTION.features.npy and the song as MOTION.wav."""
    from engine.bvh import write_bvh
    from engine.files import atomic_output
    from engine.song_wav import write_song_beside

    write_bvh(out, motion, model.bone_lengths, units=args.units, up=args.up)
    features_path = out[:-4] + ".features.npy"
    with atomic_output(features_path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, feats)
    wav = write_song_beside(out, args.audio, audio, sr)
    print(f"wrote {out} ({len(motion)} frames, {len(motion) / FPS:.1f} s), {wav} and {features_path}")
    return 0
