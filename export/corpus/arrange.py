"""What an arrangement is, and how a style's one-bar pattern becomes a whole song's notes.

A style (export/corpus/styles.py) is a `Style`: its parts (GM programs and channels), a chord
progression and a function that writes one bar through a `Bar` context. `arrange` runs that
function over the song's sections (intro, A, break, drop, outro, then a final hit), mutes the roles
a section leaves out, scales velocities by the section's level (the dynamics) and returns `Note`s on
the exact grid, in beats. Humanising (timing jitter) happens later, in export/corpus/midi.py, so
the grid here is also the annotation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

DRUM_CHANNEL = 9  # 0-based: MIDI channel 10, the GM percussion channel
VELOCITY_STD = 6.0  # MIDI velocity units: per-note random variation (a player never hits twice alike)
CRASH = 49  # GM crash cymbal 1: marks the drop
KICK = 36

# Section levels multiply every velocity: the dynamics of the song.
LEVELS = {"intro": 0.72, "A": 0.85, "break": 0.7, "drop": 1.0, "outro": 0.8, "final": 0.95}
ROLES = ("drums", "bass", "chords", "melody")

QUALITIES = {
    "maj": (0, 4, 7), "min": (0, 3, 7), "dom7": (0, 4, 7, 10), "maj7": (0, 4, 7, 11),
    "min7": (0, 3, 7, 10), "m7b5": (0, 3, 6, 10), "sus4": (0, 5, 7), "power": (0, 7, 12), "min9": (0, 3, 7, 10, 14),
    "maj9": (0, 4, 7, 11, 14), "dom9": (0, 4, 7, 10, 14), "min6": (0, 3, 7, 9), "maj6": (0, 4, 7, 9),
}
MAJOR_SCALE = (0, 2, 4, 5, 7, 9, 11)
MINOR_SCALE = (0, 2, 3, 5, 7, 8, 10)


@dataclass(frozen=True)
class Part:
    """One MIDI track: name, role (for muting: drums|bass|chords|melody), 0-based channel, GM program
    (ignored on the drum channel), CC7 volume, CC10 pan, CC91 reverb send."""

    name: str
    role: str
    channel: int
    program: int = 0
    volume: int = 100
    pan: int = 64
    reverb: int = 40


@dataclass
class Note:
    """A note on the grid. beat: position from the music start in beats (after swing); length in
    beats; pitch: MIDI note; velocity: 1..127 after dynamics."""

    part: str
    beat: float
    length: float
    pitch: int
    velocity: int


@dataclass(frozen=True)
class Section:
    name: str  # intro | A | break | drop | outro | final
    start_bar: int
    n_bars: int
    roles: frozenset

    @property
    def level(self) -> float:
        return LEVELS[self.name]


@dataclass(frozen=True)
class Style:
    """A dance style. bar(b) writes one bar of every part through the Bar context `b`.

    progression: chords, one per bar (cycled), as (semitones above the key, quality).
    swing: None, ("8", delay) or ("16", delay): off-beat eighths (16ths) are played `delay` beats
    late, e.g. ("8", 1/6) is triplet swing. bpm_range: the style's plausible tempo (BPM, quarters).
    intro_roles / break_roles: what plays in the intro and in the break.
    """

    name: str
    meter: int
    bpm_range: tuple[float, float]
    parts: tuple[Part, ...]
    progression: tuple[tuple[int, str], ...]
    bar: Callable[["Bar"], None]
    minor: bool = False
    swing: tuple[str, float] | None = None
    intro_roles: frozenset = frozenset({"drums"})
    break_roles: frozenset = frozenset({"bass", "chords"})
    description: str = ""

    @property
    def has_drums(self) -> bool:
        return any(p.role == "drums" for p in self.parts)


@dataclass
class Bar:
    """The context a style's bar function writes into: where the bar is, its chord, the song's rng
    and a state dict that lives across bars (melody position, riff choices)."""

    style: Style
    index: int
    start_beat: int
    section: Section
    key: int  # pitch class of the tonic, 0 = C
    chord_root: int  # pitch class
    chord_tones: tuple[int, ...]  # semitones above the chord root
    next_root: int
    rng: np.random.Generator
    state: dict
    notes: list = field(default_factory=list)

    # --- where we are -------------------------------------------------------------------------
    @property
    def meter(self) -> int:
        return self.style.meter

    @property
    def bar_in_section(self) -> int:
        return self.index - self.section.start_bar

    @property
    def last_in_section(self) -> bool:
        return self.index == self.section.start_bar + self.section.n_bars - 1

    @property
    def section_name(self) -> str:
        return self.section.name

    # --- timing -------------------------------------------------------------------------------
    def _swung(self, pos: float) -> float:
        if self.style.swing is None:
            return pos
        grid, delay = self.style.swing
        frac = pos - np.floor(pos)
        if grid == "8" and abs(frac - 0.5) < 1e-9:
            return pos + delay
        if grid == "16" and (abs(frac - 0.25) < 1e-9 or abs(frac - 0.75) < 1e-9):
            return pos + delay
        return pos

    # --- writing notes ------------------------------------------------------------------------
    def hit(self, part: str, pos: float, pitch: int, vel: float, length: float = 0.25) -> None:
        """One note at `pos` beats into the bar (straight grid; the style's swing is applied)."""
        self.notes.append(Note(part, self.start_beat + self._swung(pos), length, int(pitch), vel))

    def pattern(self, part: str, steps: str, pitch: int, vel: float, length: float | None = None) -> None:
        """A one-bar grid: one character per step (the bar divided evenly): 'X' accent, 'x' hit,
        'g' ghost note, '.' rest. E.g. 'x.x.x.x.' is eighths in a 4-beat bar."""
        step = self.meter / len(steps)
        scale = {"X": 1.2, "x": 1.0, "g": 0.4}
        for i, c in enumerate(steps):
            if c in scale:
                self.hit(part, i * step, pitch, vel * scale[c], length if length is not None else step)

    def bass(self, interval: int = 0, octave: int = 0) -> int:
        """A bass-register pitch (E1..D#2 for the root) `interval` semitones above the chord root."""
        return 28 + (self.chord_root - 4) % 12 + interval + 12 * octave

    def voicing(self, low: int = 55, tones: tuple[int, ...] | None = None) -> list[int]:
        """The chord in close position, lowest note at or above `low`."""
        tones = self.chord_tones if tones is None else tones
        root = low + (self.chord_root - low) % 12
        return sorted(root + t if root + t < low + 12 + 7 else root + t - 12 for t in tones)

    def chord(self, part: str, pos: float, length: float, vel: float, low: int = 55, tones=None) -> None:
        for p in self.voicing(low, tones):
            self.hit(part, pos, p, vel, length)

    def scale(self) -> tuple[int, ...]:
        return MINOR_SCALE if self.style.minor else MAJOR_SCALE

    def melody(self, part: str, rhythm: list[tuple[float, float]], vel: float, low: int = 67, high: int = 84) -> None:
        """A tune over `rhythm` ((pos, length) beats): a seeded random walk on the key's scale that
        lands on a chord tone on every whole beat, kept within [low, high]."""
        key_pcs = [(self.key + s) % 12 for s in self.scale()]
        pool = [p for p in range(low, high + 1) if p % 12 in key_pcs]
        chord_pcs = {(self.chord_root + t) % 12 for t in self.chord_tones}
        cur = self.state.get("melody_pitch", pool[len(pool) // 2])
        for pos, length in rhythm:
            i = min(range(len(pool)), key=lambda k: abs(pool[k] - cur))
            step = int(self.rng.choice([-2, -1, -1, 0, 1, 1, 2]))
            i = int(np.clip(i + step, 0, len(pool) - 1))
            cand = pool[i]
            if abs(pos - round(pos)) < 1e-9:  # on the beat: the nearest chord tone
                tones = [p for p in pool if p % 12 in chord_pcs]
                cand = min(tones, key=lambda p: abs(p - cand))
            cur = cand
            self.hit(part, pos, cand, vel * (1.1 if abs(pos) < 1e-9 else 1.0), length)
        self.state["melody_pitch"] = cur


def plan_sections(n_bars: int, style: Style) -> list[Section]:
    """intro, A, break, drop, outro over n_bars (>= 6) bars; a 'final' bar (the last hit) follows.

    The break takes the drums (and the melody) out for 1-4 bars; the drop brings everything back at
    once at full level; the outro leaves the melody out.
    """
    if n_bars < 6:
        raise ValueError(f"a song needs at least 6 bars, got {n_bars}")
    intro = 1 if n_bars < 10 else 2 if n_bars < 20 else 4
    brk = 1 if n_bars < 10 else 2 if n_bars < 24 else 4
    outro = 1 if n_bars < 16 else 2
    rest = n_bars - intro - brk - outro
    a = max(1, int(round(rest * 0.45)))
    drop = rest - a
    every = frozenset(ROLES)
    names = [("intro", intro, style.intro_roles), ("A", a, every), ("break", brk, style.break_roles),
             ("drop", drop, every), ("outro", outro, every - {"melody"})]
    sections, bar = [], 0
    for name, n, roles in names:
        sections.append(Section(name, bar, n, frozenset(roles)))
        bar += n
    sections.append(Section("final", n_bars, 1, every))
    return sections


def arrange(style: Style, n_bars: int, rng: np.random.Generator) -> tuple[list[Note], list[Section], int]:
    """The song's notes on the grid, its sections and its key (pitch class).

    Bars 0..n_bars-1 come from the style's bar function; bar n_bars holds only the final hit on its
    downbeat (bass, chord, melody tonic, kick and crash), so the last annotated beat is a downbeat.
    """
    sections = plan_sections(n_bars, style)
    key = int(rng.integers(0, 12))
    part_role = {p.name: p.role for p in style.parts}
    state: dict = {}
    notes: list[Note] = []
    prog = style.progression
    for bar in range(n_bars + 1):
        section = next(s for s in sections if s.start_bar <= bar < s.start_bar + s.n_bars)
        deg, quality = prog[bar % len(prog)]
        nxt = prog[(bar + 1) % len(prog)][0]
        b = Bar(style, bar, bar * style.meter, section, key, (key + deg) % 12, QUALITIES[quality],
                (key + nxt) % 12, rng, state)
        if section.name == "final":
            b.chord_root, b.chord_tones = key, QUALITIES["min" if style.minor else "maj"]
            _final_hit(b)
        else:
            style.bar(b)
            if section.name == "drop" and b.bar_in_section == 0 and style.has_drums:
                b.hit(_drum_part(style), 0, CRASH, 110, 1.0)  # the drop lands with a crash
        for n in b.notes:
            if part_role[n.part] not in section.roles:
                continue
            vel = n.velocity * section.level + rng.normal(0.0, VELOCITY_STD)
            notes.append(Note(n.part, n.beat, n.length, n.pitch, int(np.clip(round(vel), 1, 127))))
    return notes, sections, key


def _drum_part(style: Style) -> str:
    return next(p.name for p in style.parts if p.role == "drums")


def _final_hit(b: Bar) -> None:
    """The last downbeat: everyone on the tonic, held."""
    length = 2.0 * b.meter
    for p in b.style.parts:
        if p.role == "drums":
            if p.name == _drum_part(b.style):
                b.hit(p.name, 0, KICK, 100, 1.0)
                b.hit(p.name, 0, CRASH, 100, 1.0)
        elif p.role == "bass":
            b.hit(p.name, 0, b.bass(), 95, length)
        elif p.role == "chords":
            b.chord(p.name, 0, length, 80)
        elif p.role == "melody":
            b.hit(p.name, 0, 72 + (b.key % 12), 85, length)
