"""`dancer convert MOTION --out X.bvh [--audio SONG]`: a motion file as BVH, its music beside it as X.wav.

MOTION is any motion file the project writes (`dancer generate`, `dancer run --record`, a dataset's
motion/*.npy: (T, 22, 3) or (T, 66) float metres, Z up, 30 Hz; .npz with a `poses` or `motion`
array), read as it is, so a travelling root keeps its travel. Files the dataset importer reads
(Qualisys TSV, C3D, BVH) go through export.data.readers.load_motion: mapped to the 22 joints, resampled to
30 Hz and root-centred, as a dataset would hold them. The skeleton is the motion's mean bone
lengths (a model's output has constant ones), or `--model M.onnx`'s (the lengths its bone lock keeps).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from engine.errors import UsageError

ARRAY_SUFFIXES = (".npy", ".npz")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("motion", metavar="MOTION", help="motion file: .npy/.npz (T, 22, 3) metres, or .tsv, .c3d, .bvh")
    a("--out", required=True, metavar="X.bvh", help="the BVH to write")
    a("--audio", metavar="SONG", help="the music the motion was made to: written beside X.bvh as X.wav, from frame 0")
    a("--model", metavar="M.onnx", help="take the skeleton's bone lengths from this model (default: the motion's own)")
    a("--units", choices=("cm", "m", "mm"), default="cm", help="BVH units (default cm)")
    a("--up", choices=("y", "z"), default="y", help="BVH up axis (default y, the BVH convention)")


def read_array_motion(path: str) -> np.ndarray:
    """A .npy/.npz motion as it is stored (no centring): -> (T, 22, 3) float64 metres, or UsageError."""
    from engine.bvh import check_motion

    from export.data.readers import read_stored_array

    if not os.path.isfile(path):
        raise UsageError(f"{path}: no such file")
    data = read_stored_array(path)
    if not np.issubdtype(data.dtype, np.number):
        raise UsageError(f"{path}: need numbers, got dtype {data.dtype}")
    return check_motion(data, path)


def read_motion(path: str) -> np.ndarray:
    """Any motion file the project reads -> (T, 22, 3) float64 metres, Z up."""
    if path.lower().endswith(ARRAY_SUFFIXES):
        return read_array_motion(path)
    from engine.bvh import check_motion
    from export.data.readers import load_motion
    return check_motion(load_motion(path), path)


def main(args: argparse.Namespace) -> int:
    from engine.bvh import write_bvh
    from engine.skeleton import joint_bone_lengths
    from engine.song_wav import write_song_beside

    if not args.out.lower().endswith(".bvh"):
        raise UsageError(f"--out {args.out}: the output must be a .bvh file")
    if args.audio:
        from engine.audio_io import load_audio
        audio, sr = load_audio(args.audio)  # a bad song fails before anything is written
    motion = read_motion(args.motion)
    if args.model:
        from engine.model_files import load_model
        lengths = load_model(args.model).bone_lengths
    else:
        lengths = joint_bone_lengths(motion)
    write_bvh(args.out, motion, lengths, units=args.units, up=args.up)
    extra = ""
    if args.audio:
        extra = f" and {write_song_beside(args.out, args.audio, audio, sr)}"
    print(f"wrote {args.out} ({len(motion)} frames){extra}")
    return 0
