"""`dancer dataset`: build a dataset folder (docs/contract.md) from your own recordings, and check one.

    dancer dataset add DIR MOTION --audio SONG [--id ID] [--split train|val|test] [--mapping M.json |
                       --layout NAME] [--units mm|cm|m|in] [--up y|z] [--offset SECONDS] [--fps N]
                       [--dancer NAME] [--stimulus NAME] [--long-gaps error|linear] [--replace]
    dancer dataset check DIR
    dancer dataset unseen DIR SONG [--description TEXT]   (a held-out song for dancer evaluate)

`add` reads MOTION (Qualisys TSV, C3D, BVH, NPY/NPZ) with export.data.readers.load_motion_info, maps it to
the 22 joints, resamples to 30 Hz, aligns the song and writes DIR/motion/ID.npy (float32 (T, 22, 3),
metres, root-centred), DIR/audio/ID.wav (mono, the song's sample rate, exactly the motion's length)
and the manifest entry. --offset: where the music starts on the motion's clock, seconds; positive =
the music starts later (silence is put before it), negative = it started earlier (its start is cut).
Everything is read and checked before anything is written; each file is written under a temporary
name and renamed, the manifest last, so an add that fails or is interrupted leaves the previous
manifest as it was.

Splits. --split pins a recording's split. Without it the split is automatic ("split_auto": true in
the entry) and is re-balanced over the whole folder on every add: with n recordings, the test split
gets max(1, round(n / 10)) recordings once n >= 3, the validation split max(2, round(0.15 n)) once
n >= 10 (1 from n = 2), pinned recordings counting towards both; the automatic recordings are taken
in the order of the SHA-1 of their id, first those whose song (stimulus) the split does not have yet,
so the choice is deterministic and adding a recording moves only a few.

`check` validates a folder and prints, per recording, frames, seconds, standing height, bone-length
spread (the largest std / mean of a bone's length over frames: a rigid skeleton is ~0), the range of
each audio feature and the split; exit 2 with the list of problems.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import sys
from pathlib import Path

import numpy as np

from engine.contract import AUDIO_DIR, FEATURE_NAMES, FPS, JOINTS, MANIFEST_NAME, MOTION_DIR, SPLITS
from engine.errors import UsageError
from engine.skeleton import BONES, bone_lengths

TEST_FRACTION = 0.10
VAL_FRACTION = 0.15
MIN_VAL_FROM = 10  # at least MIN_VAL recordings in validation from this many recordings on
MIN_VAL = 2
BONE_SPREAD_MAX = 0.10  # std / mean of a bone's length: above this the joints are not a rigid skeleton
ROOT_CENTRED_TOL_M = 1e-4
AUDIO_SHORT_TOL_S = 0.5  # an audio file this much shorter than its motion is a problem
MIN_TRAIN_SECONDS = 10.0  # shorter recordings give no window at train's default --seq-len 300
ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]*"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from export.data.readers import UNIT_TO_M
    from export.data.layouts import LAYOUTS

    sub = parser.add_subparsers(dest="action", required=True, metavar="add|check|unseen")
    add = sub.add_parser("add", help="import one recording (motion + its music) into a dataset folder")
    add.add_argument("dir", help="dataset folder (created if missing)")
    add.add_argument("motion", help="motion file: .tsv (Qualisys), .c3d, .bvh, .npy or .npz")
    add.add_argument("--audio", required=True, help="the music the recording was danced to (WAV, FLAC, ...)")
    add.add_argument("--id", default=None, help="recording id (default: the motion file's name without suffix)")
    add.add_argument("--split", choices=SPLITS, default=None,
                     help="pin the split (default: automatic, re-balanced on every add; see docs/datasets.md)")
    group = add.add_mutually_exclusive_group()
    group.add_argument("--mapping", default=None, help="JSON joint -> marker | [markers] | {marker: weight}")
    group.add_argument("--layout", choices=tuple(LAYOUTS), default=None,
                       help="a preset mapping (default: found from the file's names)")
    add.add_argument("--units", choices=tuple(UNIT_TO_M), default=None,
                     help="the file's length unit (default: what the file says; BVH: cm when taller than 10 units)")
    add.add_argument("--up", choices=("y", "z"), default=None, help="the file's up axis (default: BVH y, others z)")
    add.add_argument("--offset", type=float, default=0.0,
                     help="seconds from motion frame 0 to the music's start; positive = the music starts later")
    add.add_argument("--fps", type=float, default=None,
                     help="the motion file's frame rate (NPY/NPZ have none: default 30; overrides a file's own)")
    add.add_argument("--dancer", default="dancer", help="who danced (default 'dancer')")
    add.add_argument("--stimulus", default=None, help="name of the song (default: the audio file's name)")
    add.add_argument("--long-gaps", choices=("error", "linear"), default="error",
                     help="a marker gap longer than 0.5 s: refuse the file (default) or fill it linearly")
    add.add_argument("--replace", action="store_true", help="replace a recording with the same id")
    check = sub.add_parser("check", help="validate a dataset folder and print what it holds")
    check.add_argument("dir", help="dataset folder")
    unseen = sub.add_parser("unseen", help="declare a held-out song (nobody danced to it) for dancer evaluate")
    unseen.add_argument("dir", help="dataset folder (with at least one recording)")
    unseen.add_argument("song", help="the audio file")
    unseen.add_argument("--description", default=None, help="what it is (default: its file name)")


def main(args: argparse.Namespace) -> int:
    if args.action == "unseen":
        return declare_unseen(Path(args.dir), Path(args.song), args.description)
    return add_recording(args) if args.action == "add" else check_folder(Path(args.dir))


def declare_unseen(root: Path, song: Path, description: str | None) -> int:
    """Copy SONG to DIR/audio/unseen.wav (mono) and declare it in the manifest's stimuli.unseen:
    `dancer evaluate`'s unseen-song condition then plays it. No recording may use it."""
    from engine.audio_io import load_audio, write_wav
    from export.data.dataset import _read_manifest

    manifest = _read_manifest(root)
    used = [r["id"] for r in manifest["recordings"] if Path(r["audio"]).name == "unseen.wav"
            or r.get("stimulus") == song.stem]
    if used:
        raise UsageError(f"{song}: recording {used[0]!r} was danced to this song; a held-out song must be unheard")
    audio, sample_rate = load_audio(song)
    mono = audio.mean(axis=1) if audio.ndim == 2 else audio
    (root / AUDIO_DIR).mkdir(exist_ok=True)
    _write_atomic(root / AUDIO_DIR / "unseen.wav", lambda p: write_wav(p, mono, sample_rate))
    stimuli = manifest.setdefault("stimuli", {})
    stimuli["unseen"] = {"audio": f"{AUDIO_DIR}/unseen.wav", "description": description or f"held-out song {song.name}",
                         "in_training": False}
    _write_atomic(root / MANIFEST_NAME, lambda p: p.write_text(json.dumps(manifest, indent=1)))
    print(f"declared {song.name} as {root}'s held-out song ({len(mono) / sample_rate:.1f} s): audio/unseen.wav")
    return 0


# ----- add --------------------------------------------------------------------------------------


def _read_or_new_manifest(root: Path) -> dict:
    from export.data.dataset import _read_manifest

    if (root / MANIFEST_NAME).is_file():
        return _read_manifest(root)
    if root.exists() and not root.is_dir():
        raise UsageError(f"{root}: exists and is not a folder")
    return {"id": root.name, "fps": FPS, "joints": list(JOINTS), "recordings": []}


def aligned_audio(audio: np.ndarray, sample_rate: int, offset_s: float, n_frames: int, source: str) -> np.ndarray:
    """Mono audio whose sample 0 is motion frame 0 and whose length is the motion's, n_frames / FPS s.

    offset_s > 0: the music starts that late on the motion's clock (silence before it); < 0: it
    started earlier (its first -offset_s seconds are cut). Past the song's end: silence."""
    mono = audio.mean(axis=1) if audio.ndim == 2 else audio
    shift = int(round(offset_s * sample_rate))
    mono = np.concatenate([np.zeros(shift), mono]) if shift >= 0 else mono[-shift:]
    n_out = int(math.ceil(n_frames / FPS * sample_rate))
    if len(mono) == 0 or shift >= n_out:
        raise UsageError(f"{source}: with --offset {offset_s:g} s no music falls inside the "
                         f"{n_frames / FPS:.1f} s of motion")
    return np.concatenate([mono, np.zeros(max(0, n_out - len(mono)))])[:n_out]


def auto_splits(recordings: list[dict]) -> None:
    """Assign "split" to every recording with "split_auto" true, in place (rule: the module docstring)."""
    n = len(recordings)
    want = {"test": 0 if n < 3 else max(1, round(TEST_FRACTION * n)),
            "val": 0 if n < 2 else (max(MIN_VAL, round(VAL_FRACTION * n)) if n >= MIN_VAL_FROM else 1)}
    auto = sorted((r for r in recordings if r.get("split_auto")),
                  key=lambda r: hashlib.sha1(str(r["id"]).encode()).hexdigest())
    pinned = [r for r in recordings if not r.get("split_auto")]
    for split in ("test", "val"):
        need = max(0, want[split] - sum(r["split"] == split for r in pinned))
        songs = {r.get("stimulus") for r in pinned if r["split"] == split}
        chosen: list[int] = []
        # Songs the split lacks first: two validation recordings of one song make the shuffled-audio
        # check compare a song with itself.
        for fresh_only in (True, False):
            for i, r in enumerate(auto):
                if len(chosen) < need and i not in chosen and (not fresh_only or r.get("stimulus") not in songs):
                    chosen.append(i)
                    songs.add(r.get("stimulus"))
        for i in chosen:
            auto[i]["split"] = split
        auto = [r for i, r in enumerate(auto) if i not in chosen]
    for r in auto:
        r["split"] = "train"


def _write_atomic(path: Path, write) -> None:
    """write(tmp_path) then rename over path: readers see the old file or the new one, never half."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise UsageError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _save_npy(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.save(f, array)


def add_recording(args: argparse.Namespace) -> int:
    from engine.audio_io import load_audio, write_wav
    from export.data.readers import load_motion_info

    root = Path(args.dir)
    motion_path = Path(args.motion)
    rec_id = args.id if args.id is not None else motion_path.stem
    if not re.fullmatch(ID_PATTERN, rec_id) or rec_id == "unseen":  # audio/unseen.wav: the held-out song
        raise UsageError(f"recording id {rec_id!r}: use letters, digits, '_', '-' and '.', not 'unseen' (pass --id)")
    if not math.isfinite(args.offset):
        raise UsageError(f"--offset must be a number of seconds, got {args.offset}")
    manifest = _read_or_new_manifest(root)
    existing = [r for r in manifest["recordings"] if str(r["id"]) == rec_id]
    if existing and not args.replace:
        raise UsageError(f"{root / MANIFEST_NAME}: recording {rec_id!r} exists; pass --replace or another --id")

    # Read and check everything first: nothing is written for a file that is unusable.
    motion, info = load_motion_info(motion_path, fps=FPS, mapping=args.mapping, layout=args.layout,
                                    units=args.units, up=args.up, rate_hz=args.fps, long_gaps=args.long_gaps)
    audio, sample_rate = load_audio(args.audio)
    song = aligned_audio(audio, sample_rate, args.offset, len(motion), str(args.audio))

    entry = {"id": rec_id, "motion": f"{MOTION_DIR}/{rec_id}.npy", "audio": f"{AUDIO_DIR}/{rec_id}.wav",
             "dancer": args.dancer, "stimulus": args.stimulus or Path(args.audio).stem,
             "split": args.split or "train", "split_auto": args.split is None,
             "source": {"motion": motion_path.name, "audio": Path(args.audio).name, "format": info["format"],
                        "rate_hz": info["rate_hz"], "units": info["units"], "up": info["up"],
                        "offset_s": args.offset, "layout": info["layout"], "mapping": info["mapping"],
                        "height_m": round(info["height_m"], 4), "frames": int(len(motion))}}
    recordings = [r for r in manifest["recordings"] if str(r["id"]) != rec_id] + [entry]
    auto_splits(recordings)
    manifest["recordings"] = recordings

    (root / MOTION_DIR).mkdir(parents=True, exist_ok=True)
    (root / AUDIO_DIR).mkdir(exist_ok=True)
    _write_atomic(root / entry["motion"], lambda p: _save_npy(p, motion.astype(np.float32)))
    _write_atomic(root / entry["audio"], lambda p: write_wav(p, song, sample_rate))
    _write_atomic(root / MANIFEST_NAME, lambda p: p.write_text(json.dumps(manifest, indent=1)))

    counts = {s: sum(r["split"] == s for r in recordings) for s in SPLITS}
    joints_from = (f"layout {info['layout']}" if info["layout"] else f"mapping {args.mapping}" if args.mapping
                   else "by name" if info["mapping"] else "as stored")
    print(f"added {rec_id}: {len(motion)} frames ({len(motion) / FPS:.1f} s), height {info['height_m']:.2f} m, "
          f"{info['format']} {info['units']} {info['up']}-up at {info['rate_hz']:g} Hz, "
          f"joints {joints_from}, split {entry['split']}"
          f"{' (automatic)' if entry['split_auto'] else ''}; {root} has {len(recordings)} recordings "
          f"({counts['train']} train, {counts['val']} val, {counts['test']} test)")
    return 0


# ----- check ------------------------------------------------------------------------------------


def _recording_report(root: Path, rec: dict, raw_cache: dict) -> tuple[dict, list[str]]:
    """One recording's figures and problems (strings naming the recording)."""
    import soundfile

    from export.data.readers import STANDING_HEIGHT_RANGE_M, standing_height_m
    from export.data.dataset import _features_for, _load_motion

    rec_id = str(rec["id"])
    row = {"id": rec_id, "split": rec["split"]}
    problems = []
    try:
        motion = _load_motion(root / rec["motion"], rec_id)
    except UsageError as exc:
        return row, [str(exc)]
    n = len(motion)
    row.update(frames=n, seconds=n / FPS, height_m=standing_height_m(motion))
    lengths = bone_lengths(motion)
    spread = lengths.std(axis=0) / np.maximum(lengths.mean(axis=0), 1e-9)
    worst = int(np.argmax(spread))
    row["bone_spread"] = float(spread[worst])
    row["bone_worst"] = f"{JOINTS[BONES[worst][0]]}-{JOINTS[BONES[worst][1]]}"
    lo, hi = STANDING_HEIGHT_RANGE_M
    if not lo <= row["height_m"] <= hi:
        problems.append(f"{rec_id}: standing height {row['height_m']:.3g} m is outside {lo:g}-{hi:g} m (units?)")
    if row["bone_spread"] > BONE_SPREAD_MAX:
        problems.append(f"{rec_id}: bone {row['bone_worst']} varies by {100 * row['bone_spread']:.0f} % of its length "
                        f"(more than {100 * BONE_SPREAD_MAX:.0f} %: a wrong mapping or swapped markers?)")
    if np.abs(motion[:, JOINTS.index("root")]).max() > ROOT_CENTRED_TOL_M:
        problems.append(f"{rec_id}: motion is not root-centred (the root joint moves)")
    audio_path = root / rec["audio"]
    try:
        duration = soundfile.info(str(audio_path)).duration
        if duration < n / FPS - AUDIO_SHORT_TOL_S:
            problems.append(f"{rec_id}: audio {rec['audio']} is {duration:.1f} s, the motion {n / FPS:.1f} s")
        feats = _features_for(root, rec_id, audio_path, n, raw_cache)
    except UsageError as exc:
        problems.append(str(exc))
        return row, problems
    except (RuntimeError, OSError) as exc:  # soundfile: not audio
        problems.append(f"{audio_path}: not a readable audio file ({str(exc).splitlines()[0]})")
        return row, problems
    row["features"] = [(float(feats[:, k].min()), float(feats[:, k].max())) for k in range(feats.shape[1])]
    if not np.any(feats[1:]):
        problems.append(f"{rec_id}: the audio features are all zero (silent audio or a wrong --offset?)")
    return row, problems


def split_problems(recordings: list[dict]) -> list[str]:
    n = len(recordings)
    counts = {s: sum(r["split"] == s for r in recordings) for s in SPLITS}
    problems = []
    if counts["train"] == 0:
        problems.append("no recording in split 'train'")
    if counts["val"] == 0:
        problems.append("no recording in split 'val' (training needs one to choose its best epoch)")
    elif n >= MIN_VAL_FROM and counts["val"] < MIN_VAL:
        problems.append(f"{n} recordings but {counts['val']} in 'val': early stopping on one recording "
                        f"follows its noise; give at least {MIN_VAL}")
    if counts["test"] == 0 and n >= 3:
        problems.append("no recording in split 'test' (dancer evaluate primes from the test split)")
    return problems


def check_folder(root: Path) -> int:
    from export.data.dataset import _read_manifest

    manifest = _read_manifest(root)
    problems = []
    if list(manifest["joints"]) != list(JOINTS):
        problems.append(f"{root / MANIFEST_NAME}: 'joints' are not the contract's 22 names in order")
    rows, raw_cache = [], {}
    for rec in manifest["recordings"]:
        row, found = _recording_report(root, rec, raw_cache)
        rows.append(row)
        problems += found
    problems += split_problems(manifest["recordings"])
    print(f"{root}: {len(rows)} recordings, "
          + ", ".join(f"{sum(r['split'] == s for r in rows)} {s}" for s in SPLITS))
    print(f"{'id':<24} {'split':<5} {'frames':>7} {'seconds':>8} {'height_m':>8} {'bone_spread':>11}  "
          f"features min..max ({', '.join(FEATURE_NAMES)})")
    for r in rows:
        if "frames" not in r:
            print(f"{r['id']:<24} {r['split']:<5} {'unreadable':>7}")
            continue
        feats = "  ".join(f"{a:.2f}..{b:.2f}" for a, b in r.get("features", [])) or "-"
        print(f"{r['id']:<24} {r['split']:<5} {r['frames']:>7} {r['seconds']:>8.1f} {r['height_m']:>8.2f} "
              f"{100 * r['bone_spread']:>10.1f}%  {feats}")
    short = [r["id"] for r in rows if r.get("seconds", math.inf) < MIN_TRAIN_SECONDS]
    if short:
        print(f"note: {', '.join(short)} shorter than {MIN_TRAIN_SECONDS:g} s: give `dancer train` a shorter --seq-len")
    if problems:
        print(f"{len(problems)} problem(s):", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        raise UsageError(f"{root}: {len(problems)} problem(s), listed above")
    print("ok")
    return 0
