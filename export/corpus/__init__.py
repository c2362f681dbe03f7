"""A test corpus of songs rendered from MIDI (fluidsynth + the GM soundfont) with exact beats.

Offline side only: engine/ never imports this package. See docs/corpus.md.

- `ensure_corpus(cache_dir=None) -> Path`: the default corpus, rendered once into
  `<checkout>/.cache/corpus-v{CORPUS_VERSION}/` (or `cache_dir/corpus-v{CORPUS_VERSION}/`) and
  reused after that; tests and benchmarks call it.
- `export.corpus.build.build_corpus(out, seed, seconds, degraded, styles)`: any corpus.
- `dancer corpus --out DIR`: the command (export/corpus/cli.py).

Modules, one job each: tempo (tempo maps, exact beat times), arrange (sections, dynamics, the bar
context), styles (the 14 arrangements), midi (humanised MIDI), render (fluidsynth), degrade (the
room and the microphone), nobeat (beatless signals), build (the corpus and its manifest), cli.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path

CORPUS_VERSION = 2  # bump whenever the default corpus would come out different: the cache is keyed on it
DEFAULT_SEED = 0
DEFAULT_SECONDS = 35.0  # seconds per song (lead-in + music + the final hit's tail)


def default_cache_root() -> Path:
    """<checkout>/.cache in a checkout (git-ignored); ~/.cache/dancer in an installed package."""
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "pyproject.toml").is_file():
        return checkout / ".cache"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dancer"


def _complete(corpus: Path) -> bool:
    try:
        return json.loads((corpus / "manifest.json").read_text()).get("corpus_version") == CORPUS_VERSION
    except (OSError, ValueError):
        return False


def ensure_corpus(cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of the default corpus (manifest.json inside), rendering it first if it is not there.

    Safe when several processes call it at once: one renders (under a lock file), the others wait
    and reuse its result. The corpus is rendered into a temporary folder and renamed into place,
    so a half-rendered corpus is never mistaken for a finished one.
    """
    root = Path(cache_dir) if cache_dir is not None else default_cache_root()
    target = root / f"corpus-v{CORPUS_VERSION}"
    if _complete(target):
        return target
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f".corpus-v{CORPUS_VERSION}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _complete(target):
            return target
        from export.corpus.build import build_corpus

        tmp = root / f".corpus-v{CORPUS_VERSION}.partial-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        build_corpus(tmp, seed=DEFAULT_SEED, seconds=DEFAULT_SECONDS, degraded=True)
        shutil.rmtree(target, ignore_errors=True)
        os.replace(tmp, target)
    return target
