"""Tempo following on music no dataset holds: each model dances every constant-tempo song of the
beat corpus (export/corpus, 14 styles rendered from MIDI; clean and as a microphone hears it) with
`dancer generate`'s engine step, and we ask whether the dance's dominant rhythm is a simple ratio
of the song's tempo (export/evaluate/tempo_following.py, the measure of `dancer evaluate`).

    .venv/bin/python scripts/tempo_on_corpus.py models/default.onnx models/NEW.onnx [--seeds 3] [--split heldout]

Prints one markdown table (a row per song, a column per model) and each model's fraction.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.audio_io import load_audio  # noqa: E402
from engine.contract import FPS  # noqa: E402
from engine.generate import generate  # noqa: E402
from engine.model import DancerModel  # noqa: E402
from export.corpus import ensure_corpus  # noqa: E402
from export.corpus.build import load_manifest  # noqa: E402
from export.evaluate.tempo_following import follows, tempo_measures  # noqa: E402

SKIP_S = 5.0  # seconds after the start left out: the tracker's lock and the prime


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--split", default="heldout", choices=("tune", "heldout", "all"))
    args = p.parse_args(argv)
    corpus = ensure_corpus()
    songs = [s for s in load_manifest(corpus)["songs"]
             if s["kind"] == "song" and s["tempo_kind"] == "constant" and args.split in ("all", s["split"])]
    models = [DancerModel(m) for m in args.models]
    names = [Path(m).stem for m in args.models]
    print("| song | tempo | " + " | ".join(f"{n}: rhythm (follows, of {args.seeds} seeds)" for n in names) + " |")
    print("|---|---|" + "---|" * len(models))
    total = np.zeros(len(models))
    runs = 0
    for song in songs:
        for which in ("clean", "degraded"):
            rel = song[f"{which}_path"]
            if rel is None:
                continue
            audio, sr = load_audio(corpus / rel)
            cells = []
            for k, model in enumerate(models):
                ok, rhythms = 0, []
                for seed in range(args.seeds):
                    motion, _ = generate(model, audio, sr, seed=seed)
                    t = tempo_measures(motion[int(SKIP_S * FPS):], song["bpm"])
                    rhythms.append(t["rhythm_hz"])
                    ok += bool(follows(t["rhythm_hz"], song["bpm"]))
                total[k] += ok
                cells.append(f"{np.median(rhythms):.2f} Hz ({ok}/{args.seeds})")
            runs += args.seeds
            print(f"| {song['id']} ({which}) | {song['bpm']:.0f} | " + " | ".join(cells) + " |")
    print()
    for n, t in zip(names, total):
        print(f"{n}: the dance follows the tempo (a simple ratio, ±5 %) in {t:.0f} of {runs} runs ({t / runs:.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
