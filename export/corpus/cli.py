"""`dancer corpus --out DIR`: render a beat-annotated test corpus (docs/corpus.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from engine.errors import UsageError
from export.corpus import DEFAULT_SECONDS, DEFAULT_SEED

MIN_SECONDS = 10.0  # a song needs room for its lead-in, six bars and the final hit's tail
MAX_SECONDS = 600.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="folder to write (manifest.json, audio/, degraded/, beats/, midi/)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="changes every tempo, key, part and jitter (default %(default)s)")
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, help="length of each song, s (default %(default)s)")
    parser.add_argument("--no-degraded", action="store_true", help="skip the 48 kHz microphone versions")
    parser.add_argument("--styles", default=None, help="comma-separated subset of the styles (default: all)")


def _styles(text: str | None) -> list[str] | None:
    if text is None:
        return None
    from export.corpus.styles import STYLES

    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise UsageError("--styles is empty; choose from " + ",".join(STYLES))
    unknown = [n for n in names if n not in STYLES]
    if unknown:
        raise UsageError(f"unknown style {unknown[0]!r}; choose from {','.join(STYLES)}")
    return names


def main(args: argparse.Namespace) -> int:
    if not (MIN_SECONDS <= args.seconds <= MAX_SECONDS):
        raise UsageError(f"--seconds must be between {MIN_SECONDS:g} and {MAX_SECONDS:g}, got {args.seconds:g}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    try:
        from export.corpus.build import build_corpus
    except ModuleNotFoundError as exc:
        if exc.name == "mido":
            raise UsageError("needs mido to write MIDI: pip install mido (or pip install -e '.[dev]')") from None
        raise
    from export.corpus.render import check_tools

    styles = _styles(args.styles)
    check_tools()
    manifest = build_corpus(out, seed=args.seed, seconds=args.seconds, degraded=not args.no_degraded,
                            styles=styles, progress=True)
    n_songs = sum(1 for e in manifest["songs"] if e["kind"] == "song")
    print(f"corpus: {n_songs} songs and {len(manifest['songs']) - n_songs} beatless signals in {out} "
          f"({manifest['render_seconds']:.1f} s)")
    return 0
