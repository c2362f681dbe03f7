"""Tempo maps: the MIDI set_tempo events of a song and the exact times of its beats.

A tempo map is the list of (tick, microseconds per quarter note) events that goes into the MIDI
file as set_tempo messages. Beat times are computed from exactly those integer events, the way a
MIDI player does (seconds = sum of delta_ticks * tempo_us / (1e6 * ticks_per_beat)), so the
annotated beats are what fluidsynth plays, to float64 rounding (~1e-12 s). A beat is one quarter
note in every style (the waltz has 3 per bar).

Gradual changes (ritardando, accelerando) are written as one set_tempo per `RAMP_STEPS_PER_BEAT`
of a beat, so the tempo moves smoothly and the beats still come out exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TICKS_PER_BEAT = 960  # MIDI resolution: 1 tick ~0.5 ms at 120 BPM, well under the 10-20 ms jitter
RAMP_STEPS_PER_BEAT = 4  # set_tempo events per beat during a ritardando or accelerando (a 16th)
US_PER_MINUTE = 60_000_000


def bpm_to_tempo_us(bpm: float) -> int:
    """Beats per minute -> MIDI tempo (integer microseconds per quarter note), as written."""
    return int(round(US_PER_MINUTE / bpm))


def tempo_us_to_bpm(tempo_us: int) -> float:
    return US_PER_MINUTE / float(tempo_us)


@dataclass(frozen=True)
class TempoSegment:
    """One stretch of the plan, in beats from the music start (beat 0 = the first grid beat).

    kind: "constant" (bpm_start == bpm_end), "ritardando"/"accelerando" (linear in BPM over the
    segment's beats) or "jump" (constant, entered by a sudden change from the previous segment).
    """

    kind: str
    start_beat: int
    n_beats: int
    bpm_start: float
    bpm_end: float


@dataclass(frozen=True)
class TempoMap:
    """events: ((tick, tempo_us), ...) sorted by tick, the first at tick 0, ticks_per_beat fixed.

    `lead_in_ticks`: where beat 0 of the music lies (a short silence before it, so a tracker sees
    the music start). Beat k is at tick lead_in_ticks + k * ticks_per_beat.
    """

    events: tuple[tuple[int, int], ...]
    lead_in_ticks: int
    segments: tuple[TempoSegment, ...]
    ticks_per_beat: int = TICKS_PER_BEAT

    def _starts_s(self) -> np.ndarray:
        """(E,) seconds at which each tempo event takes effect."""
        ticks = np.array([t for t, _ in self.events], dtype=np.int64)
        tempos = np.array([u for _, u in self.events], dtype=np.float64)
        seg_s = np.diff(ticks).astype(np.float64) * tempos[:-1] / (1e6 * self.ticks_per_beat)
        return np.concatenate([[0.0], np.cumsum(seg_s)])

    def seconds_at(self, ticks) -> np.ndarray:
        """Ticks (any shape, may be fractional) -> seconds, exactly as a MIDI player times them."""
        t = np.asarray(ticks, dtype=np.float64)
        ev_ticks = np.array([e for e, _ in self.events], dtype=np.float64)
        tempos = np.array([u for _, u in self.events], dtype=np.float64)
        idx = np.clip(np.searchsorted(ev_ticks, t, side="right") - 1, 0, None)
        return self._starts_s()[idx] + (t - ev_ticks[idx]) * tempos[idx] / (1e6 * self.ticks_per_beat)

    def tempo_us_at(self, ticks) -> np.ndarray:
        """Tempo in effect at each tick (microseconds per quarter)."""
        t = np.asarray(ticks, dtype=np.float64)
        ev_ticks = np.array([e for e, _ in self.events], dtype=np.float64)
        tempos = np.array([u for _, u in self.events], dtype=np.int64)
        idx = np.clip(np.searchsorted(ev_ticks, t, side="right") - 1, 0, None)
        return tempos[idx]

    def beat_tick(self, beat) -> np.ndarray:
        """Beat index or fractional beat position (from the music start) -> tick (float)."""
        return self.lead_in_ticks + np.asarray(beat, dtype=np.float64) * self.ticks_per_beat

    def beat_times_s(self, n_beats: int) -> np.ndarray:
        """(n_beats,) seconds of beats 0..n_beats-1: the annotation."""
        return self.seconds_at(self.beat_tick(np.arange(n_beats)))

    def ticks_at_seconds(self, seconds: float) -> int:
        """The first tick at or after `seconds` (for placing the end of the file)."""
        starts = self._starts_s()
        i = int(np.searchsorted(starts, seconds, side="right") - 1)
        tick0, tempo = self.events[i]
        return int(np.ceil(tick0 + (seconds - starts[i]) * 1e6 * self.ticks_per_beat / tempo))


def build_tempo_map(segments: list[TempoSegment], lead_in_s: float) -> TempoMap:
    """The set_tempo events of a plan of consecutive segments (the first starts at beat 0).

    The lead-in silence runs at the first segment's tempo. A ramp's tempo steps once per
    1/RAMP_STEPS_PER_BEAT beat, each step at the BPM interpolated at the step's middle, the last
    step's tempo held into whatever follows unless the next segment sets its own.
    """
    tpb = TICKS_PER_BEAT
    first = bpm_to_tempo_us(segments[0].bpm_start)
    lead_in_ticks = int(round(lead_in_s * 1e6 * tpb / first))
    events: list[tuple[int, int]] = [(0, first)]

    def put(tick: int, tempo_us: int) -> None:
        if events[-1][0] == tick:
            events[-1] = (tick, tempo_us)
        elif events[-1][1] != tempo_us:
            events.append((tick, tempo_us))

    expected_start = 0
    for seg in segments:
        if seg.start_beat != expected_start:
            raise ValueError(f"tempo segments must be consecutive: {seg.start_beat} != {expected_start}")
        expected_start += seg.n_beats
        seg_tick = lead_in_ticks + seg.start_beat * tpb
        if seg.kind in ("ritardando", "accelerando"):
            steps = seg.n_beats * RAMP_STEPS_PER_BEAT
            step_ticks = tpb // RAMP_STEPS_PER_BEAT
            for k in range(steps):
                frac = (k + 0.5) / steps
                bpm = seg.bpm_start + (seg.bpm_end - seg.bpm_start) * frac
                put(seg_tick + k * step_ticks, bpm_to_tempo_us(bpm))
        else:
            put(seg_tick, bpm_to_tempo_us(seg.bpm_start))
    return TempoMap(events=tuple(events), lead_in_ticks=lead_in_ticks, segments=tuple(segments))


def plan_segments(kind: str, bpm: float, n_beats: int, meter: int, change_ratio: float) -> list[TempoSegment]:
    """A song's tempo plan over n_beats (whole bars of `meter`), in whole bars.

    kind: "constant"; "ritardando" (the last quarter of the song, at least 2 bars, slows to
    bpm * change_ratio, change_ratio < 1); "accelerando" (from 1/3 to 2/3 of the song the tempo
    rises to bpm * change_ratio, > 1, then holds); "jump" (at the middle bar the tempo changes at
    once to bpm * change_ratio).
    """
    n_bars = n_beats // meter
    if kind == "constant":
        return [TempoSegment("constant", 0, n_beats, bpm, bpm)]
    if kind == "ritardando":
        ramp_bars = max(2, n_bars // 4)
        a = (n_bars - ramp_bars) * meter
        return [
            TempoSegment("constant", 0, a, bpm, bpm),
            TempoSegment("ritardando", a, n_beats - a, bpm, bpm * change_ratio),
        ]
    if kind == "accelerando":
        a = (n_bars // 3) * meter
        b = (2 * n_bars // 3) * meter
        return [
            TempoSegment("constant", 0, a, bpm, bpm),
            TempoSegment("accelerando", a, b - a, bpm, bpm * change_ratio),
            TempoSegment("constant", b, n_beats - b, bpm * change_ratio, bpm * change_ratio),
        ]
    if kind == "jump":
        a = (n_bars // 2) * meter
        return [
            TempoSegment("constant", 0, a, bpm, bpm),
            TempoSegment("jump", a, n_beats - a, bpm * change_ratio, bpm * change_ratio),
        ]
    raise ValueError(f"unknown tempo kind {kind!r}")
