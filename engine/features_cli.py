"""`dancer features AUDIO --out F.npy|F.csv [--beat] [--quick]`: the (J, 3) causal features of an audio
file, (J, 5) with the beat (beat_sin, beat_cos), two more with the quick onset and loudness."""

from __future__ import annotations

import argparse
import os

import numpy as np

from engine.errors import UsageError

OUT_EXTENSIONS = (".npy", ".csv")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("audio", help="audio file (WAV, FLAC, OGG, MP3), any sample rate and channel count")
    parser.add_argument("--out", required=True, help="output file: .npy (J, 3) float64 or .csv with a header")
    parser.add_argument("--all", action="store_true",
                        help="write every field of docs/features.md §3.3 (csv only), not just the 3 features")
    parser.add_argument("--beat", action="store_true",
                        help="add the beat tracker's beat_sin, beat_cos (J, 5); with --all also beat_phase, "
                             "beat_bpm, beat_confidence and the confidence's inputs")
    parser.add_argument("--quick", action="store_true",
                        help="add the quick features onset, loudness (after the beat's, if any)")


def main(args: argparse.Namespace) -> int:
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in OUT_EXTENSIONS:
        raise UsageError(f"--out {args.out}: unknown extension {ext or '(none)'!r}; use .npy or .csv")
    if args.all and ext != ".csv":
        raise UsageError("--all needs a .csv output")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        raise UsageError(f"--out {args.out}: folder {out_dir} does not exist")

    from engine.audio_io import load_audio
    from engine.features import BEAT_FEATURE_NAMES, FEATURE_NAMES, QUICK_FEATURE_NAMES, extract, extract_all

    audio, sample_rate = load_audio(args.audio)
    beat = bool(args.beat)
    names = FEATURE_NAMES + (BEAT_FEATURE_NAMES if beat else ()) + (QUICK_FEATURE_NAMES if args.quick else ())
    if args.all:
        fields = extract_all(audio, sample_rate, beat=beat, quick=bool(args.quick))
        names = list(fields)
        table = np.column_stack([fields[k].astype(np.float64) for k in names])
        np.savetxt(args.out, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
        n_rows = table.shape[0]
    else:
        feats = extract(audio, sample_rate, names=names)
        if ext == ".npy":
            np.save(args.out, feats)
        else:
            np.savetxt(args.out, feats, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
        n_rows = feats.shape[0]
    print(f"{args.out}: {n_rows} frames x {len(names)} features at 30 Hz from {args.audio} ({sample_rate} Hz)")
    return 0
