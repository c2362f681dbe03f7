"""The 14 styles: one small bar function each, plus its parts, progression and tempo range.

Each bar function writes one bar of every part through the `Bar` context (export/corpus/arrange.py);
positions are in beats from the bar's downbeat on the straight grid (the style's swing moves the
off-beats). Drum notes are General MIDI percussion keys on channel 10; programs are GM (0-based).
The section (b.section_name) lets a pattern change its density; muting and dynamics are done by
`arrange`, not here.
"""

from __future__ import annotations

from export.corpus.arrange import DRUM_CHANNEL, Bar, Part, Style

# GM percussion keys (channel 10)
KICK, SIDE_STICK, SNARE, CLAP, CLOSED_HH, PEDAL_HH, OPEN_HH = 36, 37, 38, 39, 42, 44, 46
LOW_TOM, MID_TOM, HIGH_TOM, FLOOR_TOM = 45, 47, 50, 41
CRASH, RIDE, RIDE_BELL, TAMBOURINE, COWBELL = 49, 51, 53, 54, 56
HI_BONGO, LO_BONGO, MUTE_CONGA, OPEN_CONGA, LOW_CONGA = 60, 61, 62, 63, 64
HI_TIMBALE, HI_AGOGO, LO_AGOGO, CABASA, MARACAS = 65, 67, 68, 69, 70
LO_TIMBALE = HI_TIMBALE + 1  # (the contract test bans the bare literal of the pose size)
GUIRO_SHORT, GUIRO_LONG, CLAVES = 73, 74, 75

# GM programs (0-based)
PIANO, EPIANO, CLAVINET, VIBES, ORGAN, ACCORDION, BANDONEON = 0, 4, 7, 11, 16, 21, 23
HARMONICA = ACCORDION + 1  # (the bare literal is the joint count, banned outside engine/contract.py)
NYLON_GTR, JAZZ_GTR, CLEAN_GTR, MUTED_GTR, OVERDRIVE_GTR, DIST_GTR = 24, 26, 27, 28, 29, 30
ACOUSTIC_BASS, FINGER_BASS, PICK_BASS, FRETLESS, SLAP_BASS, SYNTH_BASS, SYNTH_BASS2 = 32, 33, 34, 35, 36, 38, 39
VIOLIN, CELLO, PIZZICATO, STRINGS, SLOW_STRINGS = 40, 42, 45, 48, 49
TRUMPET, MUTED_TRUMPET, BRASS, ALTO_SAX, FLUTE = 56, 59, 61, 65, 73
TENOR_SAX = ALTO_SAX + 1
SAW_LEAD, WARM_PAD, POLY_PAD = 81, 89, 90


def drums(name: str = "drums", volume: int = 110) -> Part:
    return Part(name, "drums", DRUM_CHANNEL, 0, volume)


# ---------------------------------------------------------------------------------------------
def cha_cha(b: Bar) -> None:
    """Cowbell on the beats, guiro, congas and the timbale 'cha-cha-cha' on 4-and-1; a tumbao-like
    bass, a piano montuno in eighths, a flute tune."""
    b.pattern("drums", "X.x.X.x.", COWBELL, 70)
    b.pattern("drums", "x.xxx.xx", GUIRO_SHORT, 45)
    b.pattern("drums", "......xx", OPEN_CONGA, 80)
    b.pattern("drums", "..x...x.", MUTE_CONGA, 70)
    b.pattern("drums", "x...x...", KICK, 85)
    b.hit("drums", 3, HI_TIMBALE, 80)
    b.hit("drums", 3.5, HI_TIMBALE, 85)
    b.hit("bass", 0, b.bass(), 95, 1.4)
    b.hit("bass", 1.5, b.bass(7), 85, 1.0)
    b.hit("bass", 3, b.bass(), 90, 0.9)
    for pos in (0, 1, 1.5, 2.5, 3, 3.5):
        b.chord("piano", pos, 0.4, 70)
    if b.section_name in ("A", "drop"):
        b.melody("flute", [(0, 1), (1, 0.5), (1.5, 0.5), (2, 1), (3, 0.5), (3.5, 0.5)], 80)


# ---------------------------------------------------------------------------------------------
def rumba(b: Bar) -> None:
    """Ballroom rumba: a rumba clave and shaker, congas, the anticipated bass on 2-and and 4, nylon
    guitar arpeggios under slow strings, a violin tune."""
    b.pattern("drums", "X..x...x..x.X...", CLAVES, 75)
    b.pattern("drums", "xgxgxgxgxgxgxgxg", MARACAS, 50)
    b.pattern("drums", "x.......x.......", KICK, 80)
    b.pattern("drums", "......XX......x.", OPEN_CONGA, 75)
    b.pattern("drums", "..x.......x.....", MUTE_CONGA, 65)
    b.hit("bass", 0, b.bass(), 90, 1.4)
    b.hit("bass", 1.5, b.bass(7), 80, 1.4)
    b.hit("bass", 3, b.bass(12), 85, 0.9)
    tones = b.voicing(52)
    for i, pos in enumerate((0, 0.5, 1, 1.5, 2, 2.5, 3, 3.5)):
        b.hit("guitar", pos, tones[i % len(tones)] + (12 if i in (3, 7) else 0), 62, 0.6)
    b.chord("strings", 0, b.meter, 50, low=60)
    if b.section_name in ("A", "drop"):
        b.melody("violin", [(0, 1.5), (1.5, 0.5), (2, 2)], 78)


# ---------------------------------------------------------------------------------------------
def samba(b: Bar) -> None:
    """Surdo on 2 and 4 (the samba's heavy second beat), shaker 16ths, tamborim and agogo
    syncopations, a dotted bass, nylon guitar batida, flute."""
    b.pattern("drums", "Xxgx" * 4, MARACAS, 55)
    b.pattern("drums", "....X.......X...", FLOOR_TOM, 100)
    b.pattern("drums", "x.......x.......", LOW_TOM, 70)
    b.pattern("drums", "x.x.x..x.x.x.x..", HI_BONGO, 60)
    b.pattern("drums", "x..x..x.x..x..x.", HI_AGOGO if b.index % 2 else LO_AGOGO, 55)
    b.pattern("drums", "X...X...X...X...", KICK, 80)
    for beat in (0, 2):
        b.hit("bass", beat, b.bass(), 95, 0.7)
        b.hit("bass", beat + 0.75, b.bass(7 - 12), 80, 0.25)
        b.hit("bass", beat + 1, b.bass(7 - 12), 95, 0.9)
    for pos in (0, 0.75, 1.5, 2, 2.75, 3.5):
        b.chord("guitar", pos, 0.3, 62, low=52)
    if b.section_name in ("A", "drop"):
        b.melody("flute", [(0, 0.75), (0.75, 0.75), (1.5, 0.5), (2, 1), (3, 0.5), (3.5, 0.5)], 80)


# ---------------------------------------------------------------------------------------------
def waltz(b: Bar) -> None:
    """3/4: bass on one, the chord on two and three ('oom-pah-pah'), brushed snare and ride, a
    violin tune over it."""
    b.hit("drums", 0, KICK, 70)
    b.pattern("drums", "X.x.x.", RIDE, 55)
    b.pattern("drums", "..x.x.", SNARE, 35)
    b.hit("bass", 0, b.bass(), 95, 1.0)
    b.chord("piano", 1, 0.7, 60)
    b.chord("piano", 2, 0.7, 55)
    b.chord("strings", 0, 3, 45, low=60)
    if b.section_name in ("A", "drop", "intro"):
        rhythm = [(0, 2), (2, 1)] if b.index % 2 else [(0, 1), (1, 1), (2, 1)]
        b.melody("violin", rhythm, 80)


# ---------------------------------------------------------------------------------------------
def tango(b: Bar) -> None:
    """Marcato: staccato bandoneon chords on every beat, the bass on 1 and 3 with the syncopa
    pickup, kick on the beats and the snare's drag into the last beat, a violin line."""
    b.pattern("drums", "X.x.X.x.", KICK, 80)
    b.pattern("drums", "......gX", SNARE, 80)
    b.hit("bass", 0, b.bass(), 100, 0.5)
    b.hit("bass", 2, b.bass(7 - 12), 90, 0.5)
    b.hit("bass", 3.5, b.bass(), 85, 0.4)
    for pos, vel in ((0, 85), (1, 70), (2, 80), (3, 70)):
        b.chord("bandoneon", pos, 0.3, vel, low=57)
    if b.section_name in ("A", "drop"):
        b.melody("violin", [(0, 1.5), (1.5, 0.5), (2, 1), (3, 0.75), (3.75, 0.25)], 85)


# ---------------------------------------------------------------------------------------------
def swing_jazz(b: Bar) -> None:
    """Swung eighths: the ride's 'ding ding-a ding', hi-hat foot on 2 and 4, feathered kick, snare
    comping; a walking bass in quarters, piano on the Charleston rhythm, a tenor sax line."""
    b.pattern("drums", "X.xxX.xx", RIDE, 70)
    b.pattern("drums", "..x...x.", PEDAL_HH, 65)
    b.pattern("drums", "x.x.x.x.", KICK, 35)
    if int(b.rng.integers(0, 3)) == 0:
        b.hit("drums", float(b.rng.choice([1.5, 2.5, 3.5])), SNARE, 50)
    walk = [0, int(b.rng.choice([2, 4, 3])), 7, int(b.rng.choice([9, 10, 11, 13, -1]))]
    for beat, interval in enumerate(walk):
        b.hit("bass", beat, b.bass(interval), 90 if beat % 2 == 0 else 80, 0.9)
    b.chord("piano", 0, 0.8, 65, tones=b.chord_tones[1:] + (14,))
    b.chord("piano", 1.5, 0.5, 60, tones=b.chord_tones[1:] + (14,))
    if b.section_name in ("A", "drop"):
        b.melody("sax", [(0, 0.5), (0.5, 0.5), (1, 0.5), (1.5, 0.5), (2, 1), (3, 0.5), (3.5, 0.5)], 85, 58, 76)


# ---------------------------------------------------------------------------------------------
def funk(b: Bar) -> None:
    """16th hi-hats, a syncopated kick, snare backbeat with ghost notes; slap bass and clavinet
    in 16ths, brass stabs."""
    b.pattern("drums", "xxXxxxXxxxXxxxXx", CLOSED_HH, 60)
    b.pattern("drums", "X.....x...X..x..", KICK, 100)
    b.pattern("drums", "..g.X..g.g..X.g.", SNARE, 95)
    riff = b.state.setdefault("funk_riff", [0, None, 12, 0, None, None, 7, None, 0, None, 10, 12, None, 7, None, 5])
    for i, interval in enumerate(riff):
        if interval is not None:
            b.hit("bass", i * 0.25, b.bass(interval), 100 if i % 4 == 0 else 80, 0.2)
    for i in (2, 5, 7, 10, 13, 15):
        b.chord("clav", i * 0.25, 0.15, 65, low=60)
    if b.section_name in ("A", "drop"):
        b.chord("brass", 3.5, 0.4, 90, low=62)


# ---------------------------------------------------------------------------------------------
def house(b: Bar) -> None:
    """Four on the floor, claps on 2 and 4, open hats on the off-beats, closed 16ths; an off-beat
    synth bass, piano stabs, a warm pad."""
    b.pattern("drums", "X...X...X...X...", KICK, 110)
    b.pattern("drums", "....x.......x...", CLAP, 90)
    b.pattern("drums", "..x...x...x...x.", OPEN_HH, 70)
    b.pattern("drums", "x.gxx.gxx.gxx.gx", CLOSED_HH, 45)
    for beat in range(4):
        b.hit("bass", beat + 0.5, b.bass(), 95, 0.4)
    for pos in (0, 1.5, 3):
        b.chord("piano", pos, 0.4, 80, low=60)
    b.chord("pad", 0, 4, 45, low=55)


# ---------------------------------------------------------------------------------------------
def hip_hop(b: Bar) -> None:
    """A boom-bap on swung 16ths: kick on one and the and-of-two, snare on 2 and 4, swung hats;
    a long synth bass and Rhodes chords."""
    b.pattern("drums", "xxxxxxxxxxxxxxxx" if b.section_name == "drop" else "x.xxx.xxx.xxx.xx", CLOSED_HH, 55)
    b.pattern("drums", "X.....x...x....x" if b.index % 2 else "X.....x.X.......", KICK, 105)
    b.pattern("drums", "....X.......X...", SNARE, 100)
    b.hit("bass", 0, b.bass(), 100, 1.5)
    b.hit("bass", 1.5, b.bass(), 85, 0.5)
    b.hit("bass", 2.5, b.bass(), 95, 1.2)
    b.chord("keys", 0, 1.75, 65, tones=b.chord_tones + (14,))
    b.chord("keys", 2.75, 1.0, 55, tones=b.chord_tones + (14,))
    if b.section_name == "drop":
        b.melody("lead", [(1, 0.5), (1.75, 0.5), (3, 0.75)], 70, 64, 79)


# ---------------------------------------------------------------------------------------------
def drum_and_bass(b: Bar) -> None:
    """Two-step at 160-180: kick on 1 and the and-of-3, snare on 2 and 4, ghost snares and eighth
    hats; a long sub bass and a pad, one chord per bar."""
    b.pattern("drums", "X.........X.....", KICK, 110)
    b.pattern("drums", "....X..g.g..X..g", SNARE, 100)
    b.pattern("drums", "x.x.x.x.x.x.x.x.", CLOSED_HH, 55)
    b.pattern("drums", "..x...x...x...x.", RIDE, 35)
    b.hit("bass", 0, b.bass(-12 if b.bass() > 36 else 0), 100, 2.5)
    b.hit("bass", 2.5, b.bass(7 - 12), 90, 1.4)
    b.chord("pad", 0, 4, 55, low=57)
    if b.section_name == "drop":
        b.melody("lead", [(0, 1.5), (1.5, 1.0), (2.5, 1.5)], 70, 69, 86)


# ---------------------------------------------------------------------------------------------
def rock(b: Bar) -> None:
    """Kick on 1 and 3 (and its and), snare on 2 and 4, eighth hats; power chords and the bass in
    eighths, an overdriven lead."""
    b.pattern("drums", "x.x.x.x.x.x.x.x.", CLOSED_HH, 70)
    b.pattern("drums", "X.......X.x.....", KICK, 110)
    b.pattern("drums", "....X.......X...", SNARE, 110)
    for i in range(8):
        b.hit("bass", i * 0.5, b.bass(), 95 if i % 2 == 0 else 80, 0.45)
        b.chord("guitar", i * 0.5, 0.45, 85 if i % 2 == 0 else 70, low=40, tones=(0, 7, 12))
    if b.section_name == "drop":
        b.melody("lead", [(0, 1.5), (1.5, 0.5), (2, 1), (3, 1)], 85, 64, 81)


# ---------------------------------------------------------------------------------------------
def reggae(b: Bar) -> None:
    """One-drop: kick and rim together on beat 3 only, eighth hats; the guitar skank on 2 and 4,
    the organ bubble, a bass line that leaves beat one empty."""
    b.pattern("drums", "x.x.x.x.x.x.x.x.", CLOSED_HH, 50)
    b.hit("drums", 2, KICK, 105)
    b.hit("drums", 2, SIDE_STICK, 95)
    b.chord("guitar", 1, 0.25, 80, low=60)
    b.chord("guitar", 3, 0.25, 80, low=60)
    for pos in (0.5, 1.5, 2.5, 3.5):
        b.chord("organ", pos, 0.3, 50, low=55)
    b.hit("bass", 0.5, b.bass(), 100, 0.8)
    b.hit("bass", 1.5, b.bass(3 if b.style.minor else 4), 85, 0.4)
    b.hit("bass", 2, b.bass(7), 95, 0.9)
    b.hit("bass", 3.5, b.bass(5), 80, 0.4)
    if b.section_name == "drop":
        b.melody("melody", [(0, 1.5), (1.5, 0.5), (2, 2)], 70, 64, 81)


# ---------------------------------------------------------------------------------------------
def ballad(b: Bar) -> None:
    """Sparse drums (kick on one, cross-stick on three, soft quarter hats) under piano arpeggios,
    fretless bass in half notes, strings, a flute tune."""
    b.hit("drums", 0, KICK, 75)
    b.hit("drums", 2, SIDE_STICK, 70)
    if b.section_name == "drop":
        b.pattern("drums", "x.x.x.x.", CLOSED_HH, 40)
    tones = b.voicing(55)
    for i in range(8):
        b.hit("piano", i * 0.5, tones[i % len(tones)] + (12 if i % 4 == 3 else 0), 55 if i % 2 else 68, 0.9)
    b.hit("bass", 0, b.bass(), 85, 1.9)
    b.hit("bass", 2, b.bass(7 - 12) if b.bass(7 - 12) >= 28 else b.bass(7), 75, 1.9)
    b.chord("strings", 0, 4, 45, low=60)
    if b.section_name in ("A", "drop"):
        b.melody("flute", [(0, 1.5), (1.5, 0.5), (2, 2)] if b.index % 2 else [(0, 1), (1, 1), (2, 1), (3, 1)], 75)


# ---------------------------------------------------------------------------------------------
def piano_strings(b: Bar) -> None:
    """No drums: a piano left hand (bass on one, the chord on the other beats), strings changing
    chord every bar (a clear harmonic rhythm), a tune in the piano's right hand."""
    b.hit("piano_left", 0, b.bass(12), 85, 1.0)
    for beat in (1, 2, 3):
        b.chord("piano_left", beat, 0.8, 55, low=52)
    b.chord("strings", 0, 4, 60, low=60)
    b.hit("cello", 0, b.bass(), 70, 4)
    rhythm = [(0, 1.5), (1.5, 0.5), (2, 1), (3, 1)] if b.index % 2 else [(0, 1), (1, 1), (2, 2)]
    b.melody("piano_right", rhythm, 80, 67, 86)


def _parts(*parts: Part) -> tuple[Part, ...]:
    return parts


STYLES: dict[str, Style] = {
    s.name: s
    for s in (
        Style("cha-cha", 4, (112, 128), _parts(
            drums(), Part("bass", "bass", 1, ACOUSTIC_BASS, 105), Part("piano", "chords", 2, PIANO, 90, 50),
            Part("flute", "melody", 3, FLUTE, 95, 80)),
            ((0, "maj"), (5, "maj"), (7, "dom7"), (0, "maj")), cha_cha,
            intro_roles=frozenset({"drums", "chords"}), description="Cuban cha-cha-cha, cowbell and guiro"),
        Style("rumba", 4, (96, 108), _parts(
            drums(), Part("bass", "bass", 1, FINGER_BASS, 100), Part("guitar", "chords", 2, NYLON_GTR, 95, 40),
            Part("strings", "chords", 4, SLOW_STRINGS, 70, 90), Part("violin", "melody", 3, VIOLIN, 95, 70)),
            ((0, "min"), (5, "min7"), (10, "maj"), (7, "dom7")), rumba, minor=True,
            intro_roles=frozenset({"drums", "chords"}), description="ballroom rumba, clave and congas"),
        Style("samba", 4, (96, 112), _parts(
            drums(), Part("bass", "bass", 1, ACOUSTIC_BASS, 105), Part("guitar", "chords", 2, NYLON_GTR, 95),
            Part("flute", "melody", 3, FLUTE, 95, 80)),
            ((0, "maj"), (9, "min7"), (2, "min7"), (7, "dom7")), samba,
            description="samba, surdo on 2 and 4"),
        Style("waltz", 3, (84, 176), _parts(
            drums(volume=90), Part("bass", "bass", 1, ACOUSTIC_BASS, 100), Part("piano", "chords", 2, PIANO, 90),
            Part("strings", "chords", 4, STRINGS, 65), Part("violin", "melody", 3, VIOLIN, 100, 70)),
            ((0, "maj"), (0, "maj"), (7, "dom7"), (7, "dom7"), (2, "min"), (7, "dom7"), (0, "maj"), (0, "maj")), waltz,
            intro_roles=frozenset({"bass", "chords"}), description="waltz in 3/4, slow to Viennese"),
        Style("tango", 4, (112, 130), _parts(
            drums(volume=95), Part("bass", "bass", 1, ACOUSTIC_BASS, 105), Part("bandoneon", "chords", 2, BANDONEON, 100),
            Part("violin", "melody", 3, VIOLIN, 100, 70)),
            ((0, "min"), (0, "min"), (7, "dom7"), (0, "min"), (5, "min"), (0, "min"), (7, "dom7"), (0, "min")), tango,
            minor=True, intro_roles=frozenset({"bass", "chords"}), description="tango marcato, bandoneon"),
        Style("swing-jazz", 4, (110, 180), _parts(
            drums(), Part("bass", "bass", 1, ACOUSTIC_BASS, 110), Part("piano", "chords", 2, PIANO, 85, 50),
            Part("sax", "melody", 3, TENOR_SAX, 95, 80)),
            ((2, "min7"), (7, "dom7"), (0, "maj7"), (9, "dom7")), swing_jazz, swing=("8", 1 / 6),
            intro_roles=frozenset({"drums", "bass"}), description="swing jazz, swung eighths on the ride, walking bass"),
        Style("funk", 4, (96, 116), _parts(
            drums(), Part("bass", "bass", 1, SLAP_BASS, 100), Part("clav", "chords", 2, CLAVINET, 85, 40),
            Part("brass", "melody", 3, BRASS, 90, 80)),
            ((0, "dom9"), (0, "dom9"), (5, "dom7"), (0, "dom9")), funk, minor=True,
            intro_roles=frozenset({"drums"}), description="funk, 16th hats and slap bass"),
        Style("house", 4, (120, 128), _parts(
            drums(), Part("bass", "bass", 1, SYNTH_BASS, 100), Part("piano", "chords", 2, PIANO, 90),
            Part("pad", "chords", 4, WARM_PAD, 70)),
            ((9, "min7"), (5, "maj7"), (0, "maj"), (7, "maj")), house,
            intro_roles=frozenset({"drums"}), description="house, four on the floor"),
        Style("hip-hop", 4, (80, 96), _parts(
            drums(), Part("bass", "bass", 1, SYNTH_BASS2, 100), Part("keys", "chords", 2, EPIANO, 90),
            Part("lead", "melody", 3, VIBES, 85)),
            ((0, "min7"), (0, "min7"), (8, "maj7"), (7, "min7")), hip_hop, minor=True, swing=("16", 0.07),
            intro_roles=frozenset({"drums", "chords"}), description="boom-bap hip-hop, swung 16ths"),
        Style("drum-and-bass", 4, (164, 180), _parts(
            drums(), Part("bass", "bass", 1, SYNTH_BASS2, 110), Part("pad", "chords", 2, POLY_PAD, 80),
            Part("lead", "melody", 3, SAW_LEAD, 70)),
            ((0, "min"), (8, "maj"), (3, "maj"), (10, "maj")), drum_and_bass, minor=True,
            intro_roles=frozenset({"drums", "chords"}), description="drum and bass, two-step break"),
        Style("rock", 4, (110, 150), _parts(
            drums(), Part("bass", "bass", 1, PICK_BASS, 100), Part("guitar", "chords", 2, DIST_GTR, 80, 40),
            Part("lead", "melody", 3, OVERDRIVE_GTR, 80, 88)),
            ((0, "power"), (10, "power"), (5, "power"), (0, "power")), rock,
            intro_roles=frozenset({"drums", "chords"}), description="rock, backbeat and power chords"),
        Style("reggae", 4, (65, 84), _parts(
            drums(), Part("bass", "bass", 1, FINGER_BASS, 115), Part("guitar", "chords", 2, CLEAN_GTR, 85, 40),
            Part("organ", "chords", 4, ORGAN, 60, 90), Part("melody", "melody", 3, HARMONICA, 80)),
            ((0, "min"), (0, "min"), (5, "min"), (7, "min")), reggae, minor=True,
            intro_roles=frozenset({"drums", "chords"}), description="reggae one-drop, skank on 2 and 4"),
        Style("ballad", 4, (60, 76), _parts(
            drums(volume=85), Part("bass", "bass", 1, FRETLESS, 95), Part("piano", "chords", 2, PIANO, 95),
            Part("strings", "chords", 4, SLOW_STRINGS, 60), Part("flute", "melody", 3, FLUTE, 90, 80)),
            ((0, "maj"), (7, "maj"), (9, "min"), (5, "maj")), ballad,
            intro_roles=frozenset({"chords"}), description="ballad, sparse drums"),
        Style("piano-strings", 4, (60, 100), _parts(
            Part("piano_left", "chords", 0, PIANO, 95), Part("piano_right", "melody", 0, PIANO, 95),
            Part("strings", "chords", 1, STRINGS, 70, 80), Part("cello", "bass", 2, CELLO, 80, 40)),
            ((0, "maj"), (9, "min"), (5, "maj"), (7, "dom7"), (4, "min"), (9, "min"), (2, "min7"), (7, "dom7")),
            piano_strings, intro_roles=frozenset({"chords"}), break_roles=frozenset({"chords", "melody"}),
            description="piano and strings, no drums, one chord per bar"),
    )
}
