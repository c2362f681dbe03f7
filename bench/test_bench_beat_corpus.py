"""The beat tracker against its peers on rendered music with exact beats (export/corpus, the held-out
split the tracker was never tuned on), clean and as a microphone hears it, all in the same run:
aubio's causal tracker, librosa's offline beat_track, and the project's previous tracker.
Targets from the issue "Hear the music a performer plays"; the table is docs/features.md's.

    NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_beat_corpus.py -q -s
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from beat_corpus import VARIANTS, load_corpus, read, score_corpus, summary  # noqa: E402
from beat_scores import TRACKERS  # noqa: E402

F_MIN = 0.80  # causal F-measure
OVER_AUBIO = 0.15  # at least this much above aubio's, same run
BELOW_LIBROSA = 0.10  # at most this much below librosa's offline tracker, same run
LOCK_MAX_S = 4.0  # median time to lock after the start and after a tempo jump
CONF_BEAT_MIN = 0.6  # median confidence where there is a beat
CONF_NO_BEAT_MAX = 0.2  # ... and on noise, babble, a sustained chord


def need(module: str):
    """A peer this bench compares against: missing is a failure under CI, a skip elsewhere."""
    try:
        return __import__(module)
    except ImportError:
        if os.environ.get("CI"):
            pytest.fail(f"real peer missing: the Python package {module} (scripts/setup.sh --dev installs it)")
        pytest.skip(f"{module} not installed")


@pytest.fixture(scope="module")
def heldout():
    for m in ("aubio", "librosa", "mir_eval"):
        need(m)
    rows = score_corpus(tuple(TRACKERS), "heldout", VARIANTS)
    table = summary(rows)
    print("\nheld-out split, mean over songs (lock: median)")
    for (tracker, variant), agg in table.items():
        print(f"  {tracker:8s} {variant:8s} " + "  ".join(f"{k} {v:.2f}" for k, v in agg.items() if k != "n"))
    return rows, table


def test_bench_beat_f_measure_against_peers(heldout, benchmark):
    _, table = heldout
    root, manifest = load_corpus()
    song = next(s for s in manifest["songs"] if s["kind"] == "song" and s["split"] == "heldout")
    x, sr = read(root, song, "clean")
    benchmark.pedantic(lambda: TRACKERS["dancer"](x, sr), rounds=1, iterations=1)
    for variant in VARIANTS:
        ours = table[("dancer", variant)]["f"]
        assert ours >= F_MIN, variant
        assert ours >= table[("aubio", variant)]["f"] + OVER_AUBIO, variant
        assert ours >= table[("librosa", variant)]["f"] - BELOW_LIBROSA, variant
        assert ours > table[("v1", variant)]["f"], variant  # the tracker this one replaced


def test_bench_beat_locks_within_4_s(heldout):
    _, table = heldout
    for variant in VARIANTS:
        agg = table[("dancer", variant)]
        assert agg["lock_s"] <= LOCK_MAX_S and agg["relock_s"] <= LOCK_MAX_S, variant


def test_bench_beat_confidence_says_beat_or_no_beat(heldout):
    from engine import features as F
    _, table = heldout
    for variant in VARIANTS:
        assert table[("dancer", variant)]["confidence"] >= CONF_BEAT_MIN, variant
    root, manifest = load_corpus()
    for item in (s for s in manifest["songs"] if s["kind"] == "no_beat"):
        for variant in VARIANTS:
            x, sr = read(root, item, variant)
            conf = F.extract_all(x, sr, beat=True)["beat_confidence"]
            assert np.median(conf) <= CONF_NO_BEAT_MAX, (item["id"], variant)
