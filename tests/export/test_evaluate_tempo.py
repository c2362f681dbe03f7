"""`dancer evaluate` measures tempo following (export/evaluate/tempo_following.py): the report's conditions,
reference, headline, findings and report.md carry the dominant rhythm against the song's tempo and
the follow time of a tempo change; a report written before them still renders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from engine.cli import main as cli_main
from engine.contract import FPS
from export.evaluate import cli as ev
from export.evaluate import tempo_following as tf
from export.data.dataset import load_dataset
from export.evaluate.report import headline, headline_markdown, report_markdown
from project_files import ROOT

pytestmark = pytest.mark.slow  # every test here, or the fixture they share, takes 5 s or more on 2 cores

SECONDS = 8.0  # the evaluate tests' tiny setup (tests/export/test_evaluate.py)
CHANGE_S, NEW_BPM = 5.0, 90.0  # a tempo change declared for the beat stimulus


@pytest.fixture(scope="module")
def tiny_synth(tmp_path_factory):
    """4 synthetic recordings of 8 s (2 test: house_120 and a beatless drone); house_120's manifest
    entry declares a jump to NEW_BPM at CHANGE_S (the corpus's tempo_segments form)."""
    from export.data.synth import write_dataset

    root = write_dataset(tmp_path_factory.mktemp("synth"), seed=0, seconds=SECONDS, dancers=1, takes=2,
                         stimuli=["house_120", "drone_ambient"], progress=False)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["stimuli"]["house_120"]["tempo_segments"] = [
        {"start_s": 0.0, "bpm_start": 120.0, "bpm_end": 120.0},
        {"start_s": CHANGE_S, "bpm_start": NEW_BPM, "bpm_end": NEW_BPM}]
    (root / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return root


@pytest.fixture(scope="module")
def report(tmp_path_factory, tiny_synth, random_model_path):
    out = tmp_path_factory.mktemp("report")
    assert cli_main(["evaluate", "--model", str(random_model_path), "--data", str(tiny_synth), "--out", str(out),
                     "--seconds", str(SECONDS), "--seeds", "2", "--stability-seconds", "0"]) == 0
    return json.loads((out / "report.json").read_text()), (out / "report.md").read_text()


def _test_recordings(tiny_synth, report):
    data = load_dataset(tiny_synth)
    return [next(r for r in data.split("test") if r.id == rid) for rid in report["settings"]["recordings"]]


def test_the_report_reads_each_recordings_rhythm_against_its_songs_tempo(report, tiny_synth):
    rep, _ = report
    recs = _test_recordings(tiny_synth, rep)
    by_rec = rep["reference"]["tempo_by_recording"]
    prime = int(ev.PRIME_S * FPS)
    for rec, row in zip(recs, by_rec):
        if rec.stimulus == "house_120":  # the recording's own rhythm, measured as the module measures it
            expected = tf.tempo_measures(rec.motion[:int(SECONDS * FPS)][prime:], 120.0)
            assert row["tempo_bpm"] == 120.0
            assert row["rhythm_hz"] == [pytest.approx(expected["rhythm_hz"])]
            assert row["tempo_ratio"] == [expected["tempo_ratio"]]
            assert row["tempo_follows"] == [expected["tempo_follows"]]
        else:  # the drone has no tempo: a rhythm, but nothing to follow
            assert row["tempo_bpm"] is None and row["tempo_follows"] == [None]
    for c in ev.CONDITIONS:
        for mode in ev.MODES:
            entry = rep["conditions"][c][mode]
            for key in ("rhythm_hz", "tempo_ratio_distance", "tempo_follows", "tempo_follow_time_s"):
                assert key in entry, (c, mode, key)
            assert len(entry["tempo_by_recording"]) == len(recs)
            assert all(len(r["rhythm_hz"]) == 2 for r in entry["tempo_by_recording"])  # one per seed
    assert rep["conditions"]["noise"]["generate"]["tempo_follows"]["n"] == 0  # white noise: no tempo
    own = rep["conditions"]["own"]["generate"]
    assert own["tempo_follows"]["n"] == 2  # the house recording's two seeds
    assert 0.0 <= own["tempo_follows"]["mean"] <= 1.0
    assert own["tempo_changes"]["mean"] == 1.0  # the declared change, inside the scored motion
    assert rep["settings"]["tempo_following"]["tolerance"] == tf.FOLLOW_TOLERANCE


def test_the_headline_and_report_md_show_tempo_following(report):
    rep, md = report
    own = rep["headline"]["own"]
    assert own["tempo_follows"] == rep["conditions"]["own"]["generate"]["tempo_follows"]["mean"]
    assert own["tempo_ratio_distance"] == pytest.approx(
        rep["conditions"]["own"]["generate"]["tempo_ratio_distance"]["mean"])
    assert rep["headline"]["silence"]["tempo_follows"] is None
    assert "dominant rhythm a simple ratio of the tempo (±5 %)" in md and "## Tempo following" in md
    assert "follows a tempo change" in md
    assert any(line.startswith("Tempo following, own music") for line in rep["findings"])


def test_a_song_with_a_tempo_jump_is_danced_against_the_tempo_that_holds_longest():
    jump = {"tempo_bpm": 137.0, "tempo_segments": [
        {"kind": "constant", "start_s": 0.4, "end_s": 24.9, "bpm_start": 137.0, "bpm_end": 137.0},
        {"kind": "jump", "start_s": 24.9, "end_s": 57.8, "bpm_start": 109.6, "bpm_end": 109.6}]}
    assert tf.main_tempo_bpm(jump) == pytest.approx(109.6)
    ramp = {"tempo_bpm": 166.0, "tempo_segments": [
        {"kind": "constant", "start_s": 0.4, "end_s": 43.7, "bpm_start": 166.0, "bpm_end": 166.0},
        {"kind": "ritardando", "start_s": 43.7, "end_s": 57.8, "bpm_start": 166.0, "bpm_end": 141.0}]}
    assert tf.main_tempo_bpm(ramp) == pytest.approx(166.0)
    long_ramp = {"tempo_bpm": 100.0, "tempo_segments": [
        {"kind": "constant", "start_s": 0.0, "end_s": 10.0, "bpm_start": 100.0, "bpm_end": 100.0},
        {"kind": "accelerando", "start_s": 10.0, "end_s": 60.0, "bpm_start": 100.0, "bpm_end": 120.0}]}
    assert tf.main_tempo_bpm(long_ramp) == pytest.approx(110.0)
    open_ended = {"tempo_bpm": 90.0, "beats": [0.5, 59.0], "tempo_segments": [  # no end_s: the next start, the last beat
        {"start_s": 0.5, "bpm_start": 90.0, "bpm_end": 90.0}, {"start_s": 20.0, "bpm_start": 120.0, "bpm_end": 120.0}]}
    assert tf.main_tempo_bpm(open_ended) == pytest.approx(120.0)
    assert tf.main_tempo_bpm({"tempo_bpm": 120.0}) == 120.0
    assert tf.main_tempo_bpm({}) is None


def test_a_report_from_before_the_tempo_measures_still_renders():
    shipped = ROOT / "models" / "paper-report" / "report.json"
    if not shipped.is_file():
        pytest.skip("no shipped report in this checkout")
    old = json.loads(shipped.read_text())
    head = headline(old)
    assert all(head[c]["tempo_follows"] is None for c in ev.CONDITIONS)
    old["headline"] = head
    assert "dominant rhythm a simple ratio" in "\n".join(headline_markdown(old))
    assert "## Tempo following" not in report_markdown(old)  # nothing to show, and no error
    assert np.isfinite(head["own"]["hand_speed_ratio"])
