"""The beat tracker on rendered songs with exact beats (export/corpus): a quick regression check in
the test suite on four held-out songs as a microphone hears them. The full comparison with aubio and
librosa over every held-out song is bench/test_bench_beat_corpus.py (docs/features.md, "Beat")."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import soundfile

from peers import need_program

pytestmark = pytest.mark.slow  # every test here, or the fixture they share, takes 5 s or more on 2 cores

STYLES = ["cha-cha", "rock", "swing-jazz", "piano-strings"]  # Latin, backbeat, swing, no drums
SECONDS = 20.0
F_MIN = 0.8  # the causal F-measure target, on the mean
CONF_MIN = 0.5


@pytest.fixture(scope="module")
def songs(tmp_path_factory):
    need_program("fluidsynth", "fluidsynth")
    from export.corpus.build import build_corpus, load_manifest
    out = tmp_path_factory.mktemp("corpus")
    build_corpus(out, seconds=SECONDS, styles=STYLES, no_beat=False)
    manifest = load_manifest(out)
    yield [s for s in manifest["songs"] if s["split"] == "heldout"]
    shutil.rmtree(out, ignore_errors=True)


def test_the_tracker_finds_the_beat_of_rendered_songs_through_a_room(songs):
    import mir_eval

    from engine import features as F
    from engine.features.beat import beat_times
    assert len(songs) == len(STYLES)
    scores, conf = [], []
    for song in songs:
        x, sr = soundfile.read(song["degraded_path"], dtype="float64")
        f = F.extract_all(x, sr, beat=True)
        est = beat_times(f["t"], f["beat_phase"], f["beat_bpm"])
        ref = np.asarray(song["beats"])
        scores.append(mir_eval.beat.f_measure(mir_eval.beat.trim_beats(ref), mir_eval.beat.trim_beats(est)))
        conf.append(np.median(f["beat_confidence"][(f["t"] > 5.0) & (f["t"] < ref[-1])]))
    assert np.mean(scores) >= F_MIN, dict(zip(STYLES, np.round(scores, 2)))
    assert np.median(conf) >= CONF_MIN
