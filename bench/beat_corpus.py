"""Run beat trackers over the rendered corpus (export/corpus) and collect their scores (bench/beat_scores.py).

`score_corpus(trackers, split, variants)` -> rows of {song, split, variant, tracker, scores...};
`summary(rows)` -> per (tracker, variant) the mean of each score over the songs (lock times: median).
`python bench/beat_corpus.py [--split tune|heldout|all] [--trackers dancer,aubio,...]` prints the table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import soundfile

sys.path.insert(0, str(Path(__file__).resolve().parent))
from beat_scores import TRACKERS, score_song  # noqa: E402

VARIANTS = ("clean", "degraded")


def load_corpus():
    from export.corpus import ensure_corpus
    from export.corpus.build import load_manifest
    root = ensure_corpus()
    return root, load_manifest(root)


def songs(manifest: dict, split: str) -> list[dict]:
    return [s for s in manifest["songs"] if s["kind"] == "song" and (split == "all" or s["split"] == split)]


def read(root: Path, song: dict, variant: str) -> tuple[np.ndarray, int]:
    x, sr = soundfile.read(str(Path(root) / song[f"{variant}_path"]), dtype="float64", always_2d=False)
    return x, sr


def score_corpus(trackers=tuple(TRACKERS), split: str = "tune", variants=VARIANTS, progress: bool = True):
    root, manifest = load_corpus()
    todo = [(s, v) for s in songs(manifest, split) for v in variants]
    rows = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo) * len(trackers), desc="beat trackers", unit="run", leave=False)
    for song, variant in todo:
        x, sr = read(root, song, variant)
        ref = np.asarray(song["beats"])
        for name in trackers:
            sc = score_song(TRACKERS[name](x, sr), ref, song["meter"], song["music_start_s"],
                            song["events"].get("tempo_jump_s"))
            rows.append({"song": song["id"], "style": song["style"], "split": song["split"], "variant": variant,
                         "tracker": name, **sc})
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return rows


def summary(rows) -> dict[tuple[str, str], dict[str, float]]:
    out = {}
    for key in sorted({(r["tracker"], r["variant"]) for r in rows}):
        sel = [r for r in rows if (r["tracker"], r["variant"]) == key]
        agg = {}
        for k in ("f", "f_best", "cmlt", "amlt", "phase_right", "confidence"):
            vals = [r[k] for r in sel if k in r and np.isfinite(r[k])]
            if vals:
                agg[k] = float(np.mean(vals))
        for k in ("lock_s", "relock_s"):
            vals = [r[k] for r in sel if k in r]
            if vals:
                agg[k] = float(np.median(vals))
                agg[k + "_max"] = float(np.max(vals))
        agg["n"] = len(sel)
        out[key] = agg
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="tune")
    ap.add_argument("--trackers", default=",".join(TRACKERS))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--songs", action="store_true", help="also one line per song")
    a = ap.parse_args()
    rows = score_corpus(a.trackers.split(","), a.split, a.variants.split(","))
    if a.songs:
        for r in rows:
            print(f"{r['song']:24s} {r['variant']:8s} {r['tracker']:8s} F {r['f']:.2f} best {r['f_best']:.2f} "
                  f"AMLt {r['amlt']:.2f} lock {r['lock_s']:.1f}" + (f" relock {r['relock_s']:.1f}" if 'relock_s' in r else "")
                  + (f" right {r['phase_right']:.2f} conf {r['confidence']:.2f}" if 'confidence' in r else ""))
    for (tr, var), agg in summary(rows).items():
        print(f"{tr:8s} {var:8s} " + " ".join(f"{k} {v:.2f}" for k, v in agg.items()))


if __name__ == "__main__":
    main()
