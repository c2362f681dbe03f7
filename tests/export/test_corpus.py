"""export.corpus: songs rendered by the real fluidsynth, beats that are the MIDI's own, the
microphone degradation, determinism, the splits and the command's errors (docs/corpus.md).

fluidsynth, its soundfont, espeak-ng and mido are real peers (tests/peers.py): locally a missing
one skips, with CI=true it fails naming what is missing. The module renders one short corpus
(12 s songs, 5 styles including all three kinds of tempo change) through `dancer corpus`.
"""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr
from pathlib import Path

import numpy as np
import pytest
import soundfile

from engine import cli
from peers import need_module, need_peer, need_program

SOUNDFONT = Path("/usr/share/sounds/sf2/FluidR3_GM.sf2")
STYLES = ["cha-cha", "waltz", "rock", "house", "piano-strings"]  # jump, ritardando, accelerando, constant, no drums
SECONDS = 12.0


def _need_tools() -> None:
    need_module("mido", "pip install mido")
    need_program("fluidsynth", "fluidsynth")
    need_peer(f"the GM soundfont {SOUNDFONT}", SOUNDFONT.is_file(), "apt-get install fluid-soundfont-gm")
    need_program("espeak-ng", "espeak-ng")


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    _need_tools()
    out = tmp_path_factory.mktemp("corpus") / "c"
    rc = cli.main(["corpus", "--out", str(out), "--seed", "3", "--seconds", str(SECONDS), "--styles", ",".join(STYLES)])
    assert rc == 0
    return out, json.loads((out / "manifest.json").read_text())


def _songs(manifest, kind="song"):
    return [e for e in manifest["songs"] if e["kind"] == kind]


# --- beats: exactly the MIDI's tempo map ---------------------------------------------------------
def _midi_timing(path: Path):
    """Independently of export.corpus: (ticks_per_beat, meter, {marker: tick}, [(tick, tempo_us)],
    {marker: seconds} with mido's own tick2second while walking the merged file)."""
    import mido

    mid = mido.MidiFile(str(path))
    markers, tempos, meter = {}, [], None
    for track in mid.tracks:
        tick = 0
        for msg in track:
            tick += msg.time
            if msg.type == "set_tempo":
                tempos.append((tick, msg.tempo))
            elif msg.type == "marker":
                markers.setdefault(msg.text, tick)
            elif msg.type == "time_signature":
                meter = msg.numerator
    seconds, now, tempo = {}, 0.0, 500_000
    for msg in mido.merge_tracks(mid.tracks):
        now += mido.tick2second(msg.time, mid.ticks_per_beat, tempo)
        if msg.type == "set_tempo":
            tempo = msg.tempo
        elif msg.type == "marker":
            seconds.setdefault(msg.text, now)
    return mid.ticks_per_beat, meter, markers, sorted(tempos), seconds


def _tick_to_s(ticks, tempos, tpb):
    out = []
    for t in ticks:
        s, prev_tick, prev_tempo = 0.0, 0, tempos[0][1]
        for tick, tempo in tempos:
            if tick > t:
                break
            s += (tick - prev_tick) * prev_tempo / (1e6 * tpb)
            prev_tick, prev_tempo = tick, tempo
        out.append(s + (t - prev_tick) * prev_tempo / (1e6 * tpb))
    return np.array(out)


def test_annotated_beats_are_the_midi_tempo_map(corpus):
    out, m = corpus
    for e in _songs(m):
        tpb, meter, markers, tempos, marker_s = _midi_timing(out / e["midi_path"])
        assert meter == e["meter"]
        first, last = markers["start"], markers["final"]
        assert (last - first) % tpb == 0
        ticks = np.arange(first, last + 1, tpb)
        expected = _tick_to_s(ticks, tempos, tpb)
        beats = np.array(e["beats"])
        assert beats.shape == expected.shape, e["id"]
        np.testing.assert_allclose(beats, expected, atol=1e-9, rtol=0, err_msg=e["id"])
        # mido's own clock puts the first and the final beat where the manifest says
        assert abs(marker_s["start"] - beats[0]) < 1e-6 and abs(marker_s["final"] - beats[-1]) < 1e-6
        assert e["downbeats"] == e["beats"][:: e["meter"]] and e["music_start_s"] == e["beats"][0]
        text = (out / e["beats_path"]).read_text().split()
        np.testing.assert_allclose(np.array(text, dtype=float), beats, atol=1e-8)


def test_tempo_changes_show_in_the_beats(corpus):
    _, m = corpus
    by_kind = {e["tempo_kind"]: e for e in _songs(m)}
    assert {"constant", "ritardando", "accelerando", "jump"} <= set(by_kind)
    for kind, e in by_kind.items():
        ibi = np.diff(e["beats"])
        first, last = ibi[: e["meter"]].mean(), ibi[-e["meter"]:].mean()
        if kind == "constant":
            assert np.ptp(ibi) < 1e-6
        elif kind == "ritardando":
            assert last > first * 1.2 and e["events"]["ritardando"]["end_s"] == e["beats"][-1]
        elif kind == "accelerando":
            assert last < first / 1.1
        else:  # a sudden jump: one step in the beat period at tempo_jump_s, flat either side
            k = int(np.argmin(np.abs(np.array(e["beats"]) - e["events"]["tempo_jump_s"])))
            assert np.ptp(ibi[:k]) < 1e-6 and np.ptp(ibi[k:]) < 1e-6
            ratio = e["tempo_segments"][-1]["bpm_start"] / e["tempo_segments"][0]["bpm_start"]
            assert ibi[k - 1] / ibi[k] == pytest.approx(ratio, rel=1e-6) and abs(ratio - 1) > 0.1


def test_notes_are_humanised_around_the_grid(corpus):
    """The played onsets are jittered (std 10-20 ms); the annotation is the grid, not the notes."""
    import mido

    out, m = corpus
    e = next(e for e in _songs(m) if e["style"] == "house")
    mid = mido.MidiFile(str(out / e["midi_path"]))
    onsets, now, tempo = [], 0.0, 500_000
    for msg in mido.merge_tracks(mid.tracks):
        now += mido.tick2second(msg.time, mid.ticks_per_beat, tempo)
        if msg.type == "set_tempo":
            tempo = msg.tempo
        elif msg.type == "note_on" and msg.velocity > 0:
            onsets.append(now)
    onsets = np.array(onsets)
    sixteenth = (e["beats"][1] - e["beats"][0]) / 4
    dev = onsets - e["beats"][0] - np.round((onsets - e["beats"][0]) / sixteenth) * sixteenth
    assert 0.008 < dev.std() < 0.021 and abs(dev.std() - e["jitter_std_s"]) < 0.004
    assert abs(dev.mean()) < 0.003  # centred on the grid: the beats are not biased early or late


# --- the audio -----------------------------------------------------------------------------------
def _onset_ratio(path: Path, beats) -> float:
    """Onset strength at the beats (max within +-1 frame) / at random times in the music."""
    import librosa

    y, sr = soundfile.read(str(path), dtype="float32")
    hop = 512
    env = librosa.onset.onset_strength(y=y, sr=sr, hop_length=hop)

    def at(times):
        idx = np.round(np.asarray(times) * sr / hop).astype(int)
        return np.mean([env[max(0, i - 1): i + 2].max() for i in idx if i < len(env)])

    rand = np.random.default_rng(0).uniform(beats[0], beats[-1], 500)
    return at(beats) / at(rand)


def test_audio_has_energy_at_the_annotated_beats(corpus):
    out, m = corpus
    for e in _songs(m):
        clean = _onset_ratio(out / e["clean_path"], e["beats"])
        if e["style"] != "piano-strings":
            assert clean > 1.5, (e["id"], clean)
            assert _onset_ratio(out / e["degraded_path"], e["beats"]) > 1.1, e["id"]  # 20 dB of white noise blurs it
        else:
            assert clean > 1.2, (e["id"], clean)
        y, sr = soundfile.read(str(out / e["clean_path"]))
        assert sr == 44_100 and y.ndim == 1 and len(y) / sr == pytest.approx(e["seconds"])
        lead_in = y[: int(e["music_start_s"] * sr) - int(0.06 * sr)]  # before the earliest jittered note
        assert np.abs(lead_in).max() < 1e-3  # silence until the music starts


def test_degraded_file_is_48k_at_20db_snr_and_never_clips(corpus):
    from export.corpus import degrade

    out, m = corpus
    for e in m["songs"][:3] + _songs(m, "no_beat")[:1]:
        y, sr = soundfile.read(str(out / e["degraded_path"]), dtype="float64")
        assert sr == 48_000 and np.abs(y).max() <= 1.0
        clean, csr = soundfile.read(str(out / e["clean_path"]), dtype="float64")
        p = e["degradation"]
        rng = np.random.default_rng(p["seed"])
        rt60, drr = rng.uniform(*degrade.RT60_RANGE_S), rng.uniform(*degrade.DRR_RANGE_DB)
        assert (rt60, drr) == (p["rt60_s"], p["drr_db"]) and 0.4 <= rt60 <= 0.8
        ir = degrade.room_impulse_response(rt60, drr, csr, rng)
        assert int(np.argmax(np.abs(ir))) == 0 and ir[0] == 1.0  # the direct path: the beats do not move
        ref = degrade.resample(degrade.apply_room(clean, ir), csr, 48_000)
        assert len(ref) == len(y)
        gain = float(np.dot(y, ref) / np.dot(ref, ref))
        snr = 10 * np.log10(np.sum((gain * ref) ** 2) / np.sum((y - gain * ref) ** 2))
        assert snr == pytest.approx(20.0, abs=1.0), (e["id"], snr)


def test_the_limiter_holds_every_peak_without_clipping():
    from export.corpus.degrade import LIMIT_THRESHOLD, limit

    rng = np.random.default_rng(1)
    x = rng.normal(0, 0.2, 48_000)
    x[[10, 5000, 47_999]] = [3.0, -4.0, 2.5]
    x[20_000:20_500] *= 6
    y = limit(x, 48_000)
    assert np.abs(y).max() <= LIMIT_THRESHOLD + 1e-9
    quiet = slice(30_000, 40_000)  # far from any peak the signal passes unchanged
    np.testing.assert_allclose(y[quiet][np.abs(x[quiet]) < 0.5], x[quiet][np.abs(x[quiet]) < 0.5])


def test_rendering_is_deterministic(corpus, tmp_path):
    from export.corpus.build import render_song, song_specs

    out, m = corpus
    spec = next(s for s in song_specs(seed=3, seconds=SECONDS, styles=["rock"]) if s.split == "tune")
    for sub in ("midi", "audio", "beats", "degraded"):
        (tmp_path / sub).mkdir()
    entry = render_song(spec, tmp_path)
    for key in ("midi_path", "clean_path", "degraded_path", "beats_path"):
        assert (tmp_path / entry[key]).read_bytes() == (out / entry[key]).read_bytes(), key
    assert entry["beats"] == next(e for e in m["songs"] if e["id"] == spec.id)["beats"]


def test_beatless_signals(corpus):
    out, m = corpus
    nb = _songs(m, "no_beat")
    assert sorted((e["no_beat_kind"], e["split"]) for e in nb) == sorted(
        (k, s) for k in ("noise", "babble", "chord") for s in ("tune", "heldout"))
    for e in nb:
        assert e["beats"] == [] and e["downbeats"] == [] and (out / e["beats_path"]).read_text() == ""
        y, sr = soundfile.read(str(out / e["clean_path"]))
        one_s = np.sqrt(np.mean(y[: len(y) // sr * sr].reshape(-1, sr) ** 2, axis=1))
        assert one_s[1:-1].min() > 0.01, e["id"]  # sound all the way through
        if e["no_beat_kind"] == "chord":
            assert one_s[1:-1].min() > 0.4 * one_s[1:-1].max()  # held, not struck again


# --- the corpus as a whole -----------------------------------------------------------------------
def test_splits_are_disjoint_and_hold_every_style():
    from export.corpus.build import song_specs
    from export.corpus.styles import STYLES

    specs = song_specs()
    assert len(STYLES) >= 14 and len(specs) == 2 * len(STYLES)
    tune = {s.id for s in specs if s.split == "tune"}
    held = {s.id for s in specs if s.split == "heldout"}
    assert tune.isdisjoint(held) and len(tune | held) == len(specs)
    for split in ("tune", "heldout"):
        assert {s.style for s in specs if s.split == split} == set(STYLES)
        assert {"ritardando", "accelerando", "jump"} <= {s.tempo_kind for s in specs if s.split == split}
    for name in STYLES:
        a, b = (s for s in specs if s.style == name)
        assert a.seed != b.seed and abs(a.bpm - b.bpm) > 1.0
        lo, hi = STYLES[name].bpm_range
        assert lo <= a.bpm <= hi and lo <= b.bpm <= hi
    bpms = [s.bpm for s in specs]
    assert min(bpms) < 70 and max(bpms) > 165 and all(60 <= x <= 180 for x in bpms)
    assert [s.id for s in song_specs(styles=["rock"])] == [s.id for s in specs if s.style == "rock"]
    assert song_specs(styles=["rock"]) == [s for s in specs if s.style == "rock"]  # same seeds, same tempi


def test_manifest_lists_what_the_issue_asks(corpus):
    out, m = corpus
    assert m["corpus_version"] >= 1 and m["seconds"] == SECONDS and sorted(m["styles"]) == sorted(STYLES)
    for e in _songs(m):
        assert {"id", "style", "meter", "split", "bpm", "tempo_segments", "seconds", "clean_path", "degraded_path",
                "beats", "downbeats", "music_start_s", "events"} <= set(e)
        ev = e["events"]
        assert ev["break"]["start_s"] < ev["break"]["end_s"] == ev["drops_s"][0] < e["beats"][-1]
        assert e["meter"] == (3 if e["style"] == "waltz" else 4)
        assert (out / e["clean_path"]).is_file() and (out / e["degraded_path"]).is_file()


def test_ensure_corpus_renders_once_and_reuses(tmp_path, monkeypatch):
    import export.corpus as corpus_pkg
    from export.corpus import build

    calls = []

    def fake_build(out, **kwargs):
        calls.append(kwargs)
        Path(out).mkdir(parents=True)
        (Path(out) / "manifest.json").write_text(json.dumps({"corpus_version": corpus_pkg.CORPUS_VERSION}))

    monkeypatch.setattr(build, "build_corpus", fake_build)
    first = corpus_pkg.ensure_corpus(tmp_path)
    assert first == tmp_path / f"corpus-v{corpus_pkg.CORPUS_VERSION}" and (first / "manifest.json").is_file()
    assert corpus_pkg.ensure_corpus(tmp_path) == first and len(calls) == 1
    assert calls[0]["seed"] == corpus_pkg.DEFAULT_SEED and calls[0]["degraded"] is True


@pytest.mark.parametrize("args, needle", [
    (["--out", "X", "--styles", "polka"], "unknown style 'polka'"),
    (["--out", "X", "--seconds", "2"], "--seconds must be between"),
    (["--out", "X", "--seed", "-1"], "--seed must be >= 0"),
    (["--out", "X", "--styles", ","], "--styles is empty"),
    (["--seconds", "30"], "--out"),
    (["--out", "FILE"], "is not a folder"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, args, needle):
    (tmp_path / "FILE").write_text("x")
    args = [str(tmp_path / a) if a in ("X", "FILE") else a for a in args]
    err = io.StringIO()
    with redirect_stderr(err):
        rc = cli.main(["corpus", *args])
    assert rc == 2 and needle in err.getvalue()
    assert len([line for line in err.getvalue().splitlines() if "error" in line]) == 1
    assert not (tmp_path / "X").exists()  # nothing written
