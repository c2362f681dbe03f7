"""Beat trackers scored as the field scores them, on rendered music whose beats are exact (export/corpus).

Trackers, each `(x (N,) float, sr) -> Track`:
- `track_dancer`: this package's causal tracker (engine.features, the beat columns);
- `track_v1`: the project's previous tracker (bench/beat_v1.py);
- `track_aubio`: aubio's causal tracker, `aubio.tempo("default", 1024, 512, sr)` (GPL: a bench peer only);
- `track_librosa`: librosa's offline `beat.beat_track` (it sees the whole song: the offline reference).

Scores (`score_song`): mir_eval's beat F-measure (+-70 ms, beats before 5 s trimmed), the same at the
best metrical level (the reference doubled, halved on either beat, or at a third in triple meter),
CMLt and AMLt (mir_eval.beat.continuity), the time to lock after the music starts and after a tempo
jump, and for the causal trackers with a phase, how often the phase is right and the confidence.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from engine.features.beat import beat_times

TOL_S = 0.07  # mir_eval's F-measure window
TRIM_S = 5.0  # mir_eval.beat.trim_beats: beats before 5 s are not scored
LOCK_BEATS = 4  # locked: this many reference beats in a row matched, and no stray beat among them
PHASE_RIGHT_CYCLES = 0.1  # the phase is right within a tenth of a beat...
TEMPO_RIGHT_REL = 0.08  # ...and the tempo within 8 % of the annotated one (at the annotated level)


@dataclass
class Track:
    """What a tracker reports: beat times (s); for a causal tracker with a phase, per 1/30 s output
    its time t, phase (rad, 0 on a beat), tempo (BPM) and confidence (all (J,), or None)."""
    beats: np.ndarray
    t: np.ndarray | None = None
    phase: np.ndarray | None = None
    bpm: np.ndarray | None = None
    confidence: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def track_dancer(x: np.ndarray, sr: int) -> Track:
    from engine import features as F
    f = F.extract_all(x, sr, beat=True)
    beats = beat_times(f["t"], f["beat_phase"], f["beat_bpm"])
    return Track(beats, f["t"], f["beat_phase"], f["beat_bpm"], f["beat_confidence"])


def track_v1(x: np.ndarray, sr: int) -> Track:
    from beat_v1 import track_v1 as run
    f = run(x, sr)
    beats = beat_times(f["t"], f["beat_phase"], f["beat_bpm"])
    return Track(beats, f["t"], f["beat_phase"], f["beat_bpm"], f["beat_confidence"])


def track_aubio(x: np.ndarray, sr: int, win: int = 1024, hop: int = 512) -> Track:
    import aubio
    o = aubio.tempo("default", win, hop, sr)
    y = np.asarray(x, np.float32)
    beats, conf_t, conf = [], [], []
    for k in range(0, len(y) - hop + 1, hop):
        if o(y[k : k + hop])[0]:
            beats.append(o.get_last_s())
        conf_t.append((k + hop) / sr)
        conf.append(o.get_confidence())
    return Track(np.array(beats), extra={"conf_t": np.array(conf_t), "conf": np.array(conf)})


def track_librosa(x: np.ndarray, sr: int) -> Track:
    import librosa
    _, beats = librosa.beat.beat_track(y=np.asarray(x, np.float32), sr=sr, units="time")
    return Track(np.asarray(beats, np.float64))


TRACKERS = {"dancer": track_dancer, "v1": track_v1, "aubio": track_aubio, "librosa": track_librosa}
CAUSAL = ("dancer", "v1", "aubio")


def metrical_variants(ref: np.ndarray, meter: int) -> list[np.ndarray]:
    """The reference at other metrical levels: doubled, every other beat (both), every third in 3/4."""
    mids = (ref[:-1] + ref[1:]) / 2
    out = [np.sort(np.concatenate([ref, mids])), ref[0::2], ref[1::2]]
    if meter == 3:
        out += [ref[k::3] for k in range(3)]
    return out


def _matched(est: np.ndarray, ref: np.ndarray, tol: float = TOL_S) -> np.ndarray:
    """(len(ref),) bool: a reference beat with an estimated beat within tol."""
    if len(est) == 0:
        return np.zeros(len(ref), bool)
    idx = np.clip(np.searchsorted(est, ref), 1, len(est) - 1) if len(est) > 1 else np.zeros(len(ref), int)
    d = np.minimum(np.abs(est[idx] - ref), np.abs(est[np.maximum(idx - 1, 0)] - ref))
    return d <= tol


def lock_time(est: np.ndarray, ref: np.ndarray, since_s: float) -> float:
    """Seconds from since_s to the first reference beat that starts LOCK_BEATS matched beats in a row,
    with no estimated beat between them that matches none; inf if never."""
    ref = ref[ref >= since_s]
    est = np.sort(est)
    hit = _matched(est, ref)
    stray = ~_matched(ref, est) if len(est) else np.zeros(0, bool)  # estimated beats matching no reference
    for k in range(len(ref) - LOCK_BEATS + 1):
        if hit[k : k + LOCK_BEATS].all():
            lo, hi = ref[k] - TOL_S, ref[k + LOCK_BEATS - 1] + TOL_S
            inside = (est >= lo) & (est <= hi)
            if not (stray & inside).any():
                return float(ref[k] - since_s)
    return float("inf")


def phase_right(track: Track, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mask of outputs between the first and last reference beat, phase right there (bool)) for a
    tracker with a phase: right = within PHASE_RIGHT_CYCLES of the annotated beat's phase and the
    tempo within TEMPO_RIGHT_REL of the local annotated tempo."""
    t = track.t
    inside = (t >= ref[0]) & (t < ref[-1])
    k = np.clip(np.searchsorted(ref, t, side="right") - 1, 0, len(ref) - 2)
    period = ref[k + 1] - ref[k]
    true = (t - ref[k]) / period
    err = np.abs(((track.phase / (2 * np.pi) - true + 0.5) % 1.0) - 0.5)
    tempo_ok = np.abs(track.bpm * period / 60.0 - 1.0) <= TEMPO_RIGHT_REL
    return inside, (err <= PHASE_RIGHT_CYCLES) & tempo_ok


def score_song(track: Track, ref: np.ndarray, meter: int, music_start_s: float = 0.0,
               jump_s: float | None = None) -> dict[str, float]:
    """The field's scores of one tracker on one song with reference beats ref (s)."""
    import mir_eval
    ref_t = mir_eval.beat.trim_beats(np.asarray(ref, np.float64))
    est_t = mir_eval.beat.trim_beats(np.sort(np.asarray(track.beats, np.float64)))
    f = mir_eval.beat.f_measure(ref_t, est_t, TOL_S)
    best = max([f] + [mir_eval.beat.f_measure(mir_eval.beat.trim_beats(v), est_t, TOL_S)
                      for v in metrical_variants(np.asarray(ref, np.float64), meter)])
    _, cmlt, _, amlt = mir_eval.beat.continuity(ref_t, est_t)
    out = {"f": f, "f_best": best, "cmlt": cmlt, "amlt": amlt,
           "lock_s": lock_time(np.asarray(track.beats), np.asarray(ref), music_start_s)}
    if jump_s is not None:
        out["relock_s"] = lock_time(np.asarray(track.beats), np.asarray(ref), jump_s)
    if track.phase is not None:
        inside, right = phase_right(track, np.asarray(ref))
        late = inside & (track.t >= TRIM_S)
        out["phase_right"] = float(right[late].mean()) if late.any() else float("nan")
        out["confidence"] = float(np.median(track.confidence[late])) if late.any() else float("nan")
    return out
