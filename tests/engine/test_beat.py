"""The beat tracker (beat_sin, beat_cos): tempo, phase, F-measure, re-locking, confidence (docs/features.md, "Beat")."""

from __future__ import annotations

import numpy as np
import pytest

from engine import features as F
from engine import music
from features_signals import FS, clicks, drums, f_measure, noise, phase_error_s, sine, tracked_beats

SETTLE_S = 4.0  # s of steady beat before the targets apply
TEMPO_TOL = 0.02  # relative
PHASE_P95_S = 0.040
F_MIN = 0.9
TOL_S = 0.07  # F-measure window


def check_steady(x, fs, bpm, first_beat_s=0.0):
    """Tracker on a steady grid: (max tempo error, phase error p95 s, F-measure, median confidence) after SETTLE_S."""
    f = F.extract_all(x, fs, beat=True)
    period = 60.0 / bpm
    late = f["t"] >= first_beat_s + SETTLE_S
    grid = np.arange(first_beat_s, len(x) / fs, period)
    est = tracked_beats(f)
    fm = f_measure(est[est >= first_beat_s + SETTLE_S], grid[grid >= first_beat_s + SETTLE_S], TOL_S)
    tempo_err = np.max(np.abs(f["beat_bpm"][late] / bpm - 1.0))
    p95 = np.percentile(phase_error_s(f, first_beat_s, period)[late], 95)
    return tempo_err, p95, fm, np.median(f["beat_confidence"][late])


@pytest.mark.parametrize("bpm", [60, 75, 90, 120, 150, 180])
def test_click_tracks_60_to_180_bpm(bpm):
    tempo_err, p95, fm, conf = check_steady(clicks(bpm, 16.0, start_s=0.1), FS, bpm, first_beat_s=0.1)
    assert tempo_err <= TEMPO_TOL
    assert p95 <= PHASE_P95_S
    assert fm >= F_MIN
    assert conf >= 0.7  # a clear steady beat: the (sin, cos) vector is long


@pytest.mark.parametrize("bpm", [120, 140])
def test_syncopated_drum_pattern(bpm):
    """Kick on 1, the 'and' of 2 and 3, snare on 2 and 4, hats on eighths (off-beats louder)."""
    tempo_err, p95, fm, conf = check_steady(drums(bpm, 16.0, seed=bpm), FS, bpm)
    assert tempo_err <= TEMPO_TOL
    assert p95 <= PHASE_P95_S
    assert fm >= F_MIN
    assert conf >= 0.4  # off-beat hats and the syncopated kick pull the circular mean: lower than clicks


def test_click_track_at_48k():
    tempo_err, p95, fm, _ = check_steady(clicks(97, 14.0, fs=48_000, start_s=0.05), 48_000, 97, first_beat_s=0.05)
    assert tempo_err <= TEMPO_TOL and p95 <= PHASE_P95_S and fm >= F_MIN


def test_tempo_change_120_to_100_relocks_within_4_s():
    p1, p2 = 0.5, 0.6
    t_change = 24 * p1  # 12 s of 120 BPM, then 100 BPM from the next beat on
    x = np.concatenate([clicks(120, t_change), clicks(100, 12.0)])
    f = F.extract_all(x, FS, beat=True)
    after = f["t"] > t_change
    true = ((f["t"] - t_change) / p2) % 1.0
    err = np.abs(((f["beat_phase"] / (2 * np.pi) - true + 0.5) % 1.0) - 0.5) * p2
    locked = (np.abs(f["beat_bpm"] / 100.0 - 1.0) <= TEMPO_TOL) & (err <= PHASE_P95_S)
    bad = np.where(after & ~locked)[0]
    relock_s = (f["t"][bad[-1]] - t_change) if len(bad) else 0.0
    assert relock_s <= 4.0
    assert np.all(locked[f["t"] > t_change + 4.0])


@pytest.mark.parametrize("name, x", [
    ("white noise", noise(12.0, std=0.2, seed=3)),
    ("tone 440 Hz", sine(440.0, 12.0)),
    ("tone 75 Hz", sine(75.0, 12.0)),
    ("silence", np.zeros(12 * FS)),
])
def test_no_beat_means_low_confidence(name, x):
    """Median <= 0.1 (the issue's target: 0.2), and the (sin, cos) vector short nearly always: a few
    outputs after a start or a chance run of noise onsets may read up to ~0.4."""
    f = F.extract_all(x, FS, beat=True)
    assert np.median(f["beat_confidence"]) <= 0.1
    assert np.percentile(np.hypot(f["beat_sin"], f["beat_cos"]), 95) <= 0.35


def test_confidence_falls_when_the_music_stops():
    x = np.concatenate([clicks(120, 10.0), np.zeros(8 * FS)])
    f = F.extract_all(x, FS, beat=True)
    assert np.median(f["beat_confidence"][(f["t"] > 6) & (f["t"] < 10)]) > 0.8
    assert np.max(f["beat_confidence"][f["t"] > 13.0]) <= 0.05


def test_sin_cos_are_the_phase_scaled_by_confidence():
    f = F.extract_all(clicks(120, 8.0) + noise(8.0, std=0.02, seed=1), FS, beat=True)
    np.testing.assert_allclose(f["beat_sin"], f["beat_confidence"] * np.sin(f["beat_phase"]), atol=1e-15)
    np.testing.assert_allclose(f["beat_cos"], f["beat_confidence"] * np.cos(f["beat_phase"]), atol=1e-15)
    assert np.all((f["beat_phase"] >= 0) & (f["beat_phase"] < 2 * np.pi))
    assert np.all((f["beat_confidence"] >= 0) & (f["beat_confidence"] <= 1))
    # phase rises linearly: about 2 pi / 15 per output at 120 BPM (30 Hz), once locked
    d = np.diff(f["beat_phase"][150:]) % (2 * np.pi)
    assert np.median(d) == pytest.approx(2 * np.pi / 15, rel=0.02)


def kick_spans(name: str, seconds: float) -> list[tuple[float, float]]:
    """Time spans (s) of the sections of a stimulus in which the kick drum plays (engine/music.py)."""
    sections = music.STIMULI[name]["sections"]
    spans = []
    for k, (start, gains) in enumerate(sections):
        end = sections[k + 1][0] if k + 1 < len(sections) else 1.0
        g = gains.get("kick", 0.0)
        if (max(g) if isinstance(g, tuple) else g) > 0:
            spans.append((start * seconds, end * seconds))
    return spans


BEAT_STIMULI = [n for n, s in music.STIMULI.items() if s["tempo_bpm"]]


DOUBLE_TIME_STIMULI = ("funk_100", "slow_75")  # loud hats on every eighth: tracked at twice the tempo


@pytest.mark.parametrize("name", BEAT_STIMULI)
def test_synthetic_stimuli_beats_match_their_grids(name):
    """F >= 0.8 against the known grid in the sections with a kick, from 4 s after each section starts;
    for the two stimuli whose eighths are as loud as their beats, against the grid at twice the tempo
    (docs/features.md, "Beat": the metrical level is the tempo prior's call)."""
    seconds = 60.0
    f = F.extract_all(music.make_stimulus(name, seconds, 0), FS, beat=True)
    level = 2 if name in DOUBLE_TIME_STIMULI else 1
    grid = np.arange(0.0, seconds, 60.0 / music.STIMULI[name]["tempo_bpm"] / level)
    est = tracked_beats(f)
    spans = [(a + SETTLE_S, b) for a, b in kick_spans(name, seconds) if b - a > SETTLE_S + 2]
    assert spans
    pick = lambda t: np.concatenate([t[(t >= a) & (t < b)] for a, b in spans])  # noqa: E731
    assert f_measure(pick(est), pick(grid), TOL_S) >= 0.8
    assert np.median(pick_rows(f, spans)) >= 0.3  # the beat sections read as a beat: (sin, cos) not tiny


def pick_rows(f, spans):
    return np.concatenate([f["beat_confidence"][(f["t"] >= a) & (f["t"] < b)] for a, b in spans])


@pytest.mark.parametrize("name", [n for n, s in music.STIMULI.items() if not s["tempo_bpm"]])
def test_beatless_stimuli_have_low_confidence(name):
    """Median <= 0.2 (the issue's target); rubato plucks now and then line up into a short-lived beat."""
    f = F.extract_all(music.make_stimulus(name, 40.0, 0), FS, beat=True)
    assert np.median(f["beat_confidence"][150:]) <= 0.2
    assert np.percentile(f["beat_confidence"][150:], 95) <= 0.75


@pytest.mark.slow
def test_agrees_with_librosa_offline_tracker():
    """librosa's offline (non-causal) beat tracker as a reference: same tempo, the same beats."""
    librosa = pytest.importorskip("librosa")
    x = music.make_stimulus("house_120", 30.0, 0)[: int(12 * FS)]
    tempo, frames = librosa.beat.beat_track(y=x.astype(np.float32), sr=FS, hop_length=441, units="frames")
    ref = librosa.frames_to_time(frames, sr=FS, hop_length=441)
    f = F.extract_all(x, FS, beat=True)
    late = f["t"] >= SETTLE_S
    assert np.median(f["beat_bpm"][late]) == pytest.approx(float(np.atleast_1d(tempo)[0]), rel=TEMPO_TOL)
    est = tracked_beats(f)
    late = 6.0  # s: house_120's intro is kick-less, and librosa marks no beats before ~5 s
    end = ref.max() + TOL_S  # librosa trims the beats near the clip's end
    assert f_measure(est[(est >= late) & (est <= end)], ref[ref >= late], TOL_S) >= 0.9


@pytest.mark.parametrize("name, x", [
    ("silence", np.zeros(8 * FS)),
    ("DC", np.full(8 * FS, 0.5)),
    ("a clipped tone", np.clip(sine(220.0, 8.0, amp=4.0), -1, 1)),
    ("NaN blocks in silence", np.where(np.random.default_rng(3).random(8 * FS // 441).repeat(441) < 0.3, np.nan, 0.0)),
    ("a lone infinity", np.where(np.arange(8 * FS) == 3 * FS, np.inf, 0.0)),
])
def test_bad_input_reads_no_beat_and_streams_as_batch(name, x):
    """Silence, DC, clipping and NaN or Inf samples (read as 0): confidence 0 (no beat), no exception,
    stream == batch with blocks down to one sample."""
    want = F.extract(x, FS, beat=True)
    f = F.extract_all(x, FS, beat=True)
    assert np.all(np.isfinite(want))
    assert np.max(f["beat_confidence"]) <= 0.05
    s = F.FeatureStream(FS, beat=True)
    sizes = [1, 4410, 1, 1469, 44100]
    rows, p, i = [], 0, 0
    while p < len(x):
        rows.append(s.push(x[p : p + sizes[i % len(sizes)]]))
        p += sizes[i % len(sizes)]
        i += 1
    assert np.array_equal(np.concatenate(rows), want)


def test_a_beat_after_bad_input_is_still_found():
    """NaN blocks and a DC offset before the music do not poison the tracker."""
    bad = np.where((np.arange(4 * FS) // 4410) % 2 == 0, np.nan, 0.5)
    x = np.concatenate([bad, clicks(120, 12.0)])
    f = F.extract_all(x, FS, beat=True)
    late = f["t"] > 4.0 + SETTLE_S
    assert np.median(np.abs(f["beat_bpm"][late] / 120.0 - 1.0)) <= TEMPO_TOL
    assert np.median(f["beat_confidence"][late]) >= 0.7
