"""Writing a song as a Standard MIDI File (type 1) with mido, humanised.

Track 0 is the conductor: time signature, every set_tempo of the tempo map and markers ("start" at
beat 0, one per section, "final" on the last hit, "end"). One track per part follows, with its
program, volume, pan, reverb send and notes. Humanising happens here and only here: every note
onset is moved by Gaussian jitter (std `jitter_std_s`, 10-20 ms, clipped at JITTER_CLIP_STD std),
converted to ticks at the local tempo; the tempo map, and so the annotated beats, stay on the grid.
"""

from __future__ import annotations

from pathlib import Path

import mido
import numpy as np

from export.corpus.arrange import DRUM_CHANNEL, Note, Section, Style
from export.corpus.tempo import TempoMap

JITTER_STD_MIN_S = 0.010  # seconds: the per-song onset jitter std is drawn from [min, max]
JITTER_STD_MAX_S = 0.020
JITTER_CLIP_STD = 2.5  # jitter beyond 2.5 std is clipped: no note wanders off into the next 16th
MIN_NOTE_TICKS = 12  # a note lasts at least this long (a note-off at its own note-on is lost)


def humanise(notes: list[Note], tempo: TempoMap, jitter_std_s: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) int64 [on_tick, off_tick] per note: grid onset + jitter (seconds -> ticks at the
    local tempo), the written length kept."""
    grid = tempo.beat_tick(np.array([n.beat for n in notes]))
    length = np.array([n.length for n in notes]) * tempo.ticks_per_beat
    jitter_s = np.clip(rng.normal(0.0, jitter_std_s, len(notes)), -JITTER_CLIP_STD * jitter_std_s,
                       JITTER_CLIP_STD * jitter_std_s)
    ticks_per_s = 1e6 * tempo.ticks_per_beat / tempo.tempo_us_at(grid)
    on = np.maximum(np.round(grid + jitter_s * ticks_per_s), 0).astype(np.int64)
    off = on + np.maximum(np.round(length), MIN_NOTE_TICKS).astype(np.int64)
    return np.stack([on, off], axis=1)


def _fix_overlaps(rows: list[list[int]]) -> None:
    """rows: [on, off, channel, pitch, velocity, track]. A repeated pitch on one channel must end
    before it starts again, or the first note-off would silence the second note."""
    last: dict[tuple[int, int], list[int]] = {}
    for r in sorted(rows, key=lambda r: r[0]):
        prev = last.get((r[2], r[3]))
        if prev is not None and prev[1] > r[0]:
            prev[1] = max(prev[0] + 1, r[0])
        last[(r[2], r[3])] = r


def write_midi(path: Path, style: Style, notes: list[Note], sections: list[Section], tempo: TempoMap,
               end_tick: int, jitter_std_s: float, rng: np.random.Generator) -> None:
    """Write the song. end_tick: the file ends there (every track's end_of_track), so fluidsynth
    renders the final hit's tail; the "final" section's marker is the last annotated beat."""
    mid = mido.MidiFile(type=1, ticks_per_beat=tempo.ticks_per_beat)
    conductor: list[tuple[int, int, mido.MetaMessage]] = [
        (0, 0, mido.MetaMessage("track_name", name=style.name)),
        (0, 0, mido.MetaMessage("time_signature", numerator=style.meter, denominator=4)),
    ]
    conductor += [(t, 1, mido.MetaMessage("set_tempo", tempo=int(u))) for t, u in tempo.events]
    conductor.append((tempo.lead_in_ticks, 2, mido.MetaMessage("marker", text="start")))
    for s in sections:
        tick = int(tempo.beat_tick(s.start_bar * style.meter))
        conductor.append((tick, 2, mido.MetaMessage("marker", text=s.name)))
    conductor.append((end_tick, 2, mido.MetaMessage("marker", text="end")))
    mid.tracks.append(_track(conductor, end_tick))

    ticks = humanise(notes, tempo, jitter_std_s, rng)
    part_index = {p.name: i for i, p in enumerate(style.parts)}
    rows = [[int(on), int(min(off, end_tick)), style.parts[part_index[n.part]].channel, n.pitch, n.velocity,
             part_index[n.part]] for n, (on, off) in zip(notes, ticks)]
    _fix_overlaps(rows)
    for i, part in enumerate(style.parts):
        events: list[tuple[int, int, mido.Message]] = [(0, 0, mido.MetaMessage("track_name", name=part.name))]
        if part.channel != DRUM_CHANNEL:
            events.append((0, 0, mido.Message("program_change", channel=part.channel, program=part.program)))
        for control, value in ((7, part.volume), (10, part.pan), (91, part.reverb)):
            events.append((0, 0, mido.Message("control_change", channel=part.channel, control=control, value=value)))
        for on, off, ch, pitch, vel, track in rows:
            if track != i or off <= on:
                continue
            # at one tick, note-offs (order 1) go before note-ons (order 2): a repeat is re-struck
            events.append((on, 2, mido.Message("note_on", channel=ch, note=pitch, velocity=vel)))
            events.append((off, 1, mido.Message("note_off", channel=ch, note=pitch, velocity=0)))
        mid.tracks.append(_track(events, end_tick))
    mid.save(str(path))


def _track(events: list[tuple[int, int, object]], end_tick: int) -> mido.MidiTrack:
    """Absolute-tick (tick, order, message) events -> a track of delta times, ending at end_tick."""
    track = mido.MidiTrack()
    now = 0
    for tick, _, msg in sorted(events, key=lambda e: (e[0], e[1])):
        track.append(msg.copy(time=int(tick - now)))
        now = tick
    track.append(mido.MetaMessage("end_of_track", time=int(max(end_tick - now, 0))))
    return track
