"""Beatless signals, for a tracker's confidence: white noise, babble, a sustained chord.

A tracker should report no beat (low confidence) on each. All three are (N,) float64 mono at
44.1 kHz, peak-normalised like the songs, and seeded.

- noise: white Gaussian noise.
- babble: several voices talking at once: espeak-ng (Debian) speaks different sentences with
  different voices, speeds and pitches; each voice's sentences follow with random pauses, the
  voices start at random offsets and are mixed at random gains. Speech has a syllable rhythm
  (~4-5 Hz) but no beat.
- chord: a GM string ensemble and a church organ holding one chord for the whole file (fluidsynth).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import mido
import numpy as np
import soundfile

from export.corpus.degrade import resample
from export.corpus.render import SAMPLE_RATE_HZ, render_midi

NO_BEAT_KINDS = ("noise", "babble", "chord")
BABBLE_VOICES = 6  # talkers at once
SENTENCES = (
    "The rehearsal starts at seven, so please bring the cables and the spare microphone stand.",
    "I think the train was late again this morning, everyone on the platform was complaining.",
    "Could you pass me the menu? I would like to try the soup and maybe a glass of water.",
    "Last summer we drove along the coast for three days and stopped in every small village.",
    "The committee will publish its report next week, after the final round of interviews.",
    "My sister keeps a garden full of tomatoes, beans and far too many courgettes.",
    "Turn left after the bridge, then follow the road until you see the old church.",
    "Nobody expected the match to go into extra time, but the crowd stayed until the end.",
    "We should probably book the tickets tonight before the prices go up again.",
    "He told me the story twice, and both times the ending was completely different.",
)
VOICES = ("en-us+m3", "en-us+f2", "en+m1", "en+f4", "en-gb-scotland+m5", "en-029+f1", "en-gb-x-rp+m7",
          "en+f3", "en-us+m6", "en-gb+f5")
SPEECH_WPM_RANGE = (130, 200)  # espeak-ng -s, words per minute
SPEECH_PITCH_RANGE = (25, 75)  # espeak-ng -p, 0..99
PAUSE_RANGE_S = (0.1, 0.8)  # seconds between one talker's sentences
CHORD_NOTES = (48, 55, 60, 64, 67)  # C3 G3 C4 E4 G4
CHORD_PROGRAMS = (48, 19)  # GM string ensemble 1, church organ


def espeak_path() -> str | None:
    return shutil.which("espeak-ng")


def white_noise(seconds: float, rng: np.random.Generator) -> np.ndarray:
    return rng.normal(0.0, 0.2, int(round(seconds * SAMPLE_RATE_HZ)))


def _speak(text: str, voice: str, wpm: int, pitch: int, tmp: Path) -> np.ndarray:
    """One sentence, (n,) float64 at 44.1 kHz (espeak-ng speaks at 22.05 kHz)."""
    out = tmp / "say.wav"
    subprocess.run([espeak_path(), "-v", voice, "-s", str(wpm), "-p", str(pitch), "-w", str(out), text],
                   check=True, capture_output=True, timeout=60)
    audio, sr = soundfile.read(str(out), dtype="float64")
    if audio.ndim == 2:
        audio = audio.mean(axis=1)
    return resample(audio, sr, SAMPLE_RATE_HZ)


def babble(seconds: float, rng: np.random.Generator) -> np.ndarray:
    """BABBLE_VOICES talkers mixed, (N,) float64 at 44.1 kHz. RuntimeError without espeak-ng."""
    if espeak_path() is None:
        raise RuntimeError("espeak-ng is not installed: apt-get install espeak-ng (or bash scripts/setup.sh)")
    n = int(round(seconds * SAMPLE_RATE_HZ))
    mix = np.zeros(n)
    voices = rng.choice(len(VOICES), BABBLE_VOICES, replace=False)
    with tempfile.TemporaryDirectory(prefix="corpus-babble-") as tmp:
        for v in voices:
            track = np.zeros(n)
            wpm = int(rng.integers(*SPEECH_WPM_RANGE))
            pitch = int(rng.integers(*SPEECH_PITCH_RANGE))
            pos = int(rng.uniform(0.0, 1.5) * SAMPLE_RATE_HZ)  # talkers start at different times
            order = rng.permutation(len(SENTENCES))
            k = 0
            while pos < n:
                said = _speak(SENTENCES[order[k % len(order)]], VOICES[v], wpm, pitch, Path(tmp))
                said /= max(float(np.sqrt(np.mean(said**2))), 1e-9)
                m = min(len(said), n - pos)
                track[pos: pos + m] += said[:m]
                pos += len(said) + int(rng.uniform(*PAUSE_RANGE_S) * SAMPLE_RATE_HZ)
                k += 1
            mix += track * rng.uniform(0.5, 1.0)
    return mix


def sustained_chord(seconds: float, midi_path: Path) -> np.ndarray:
    """Strings and organ holding CHORD_NOTES for the whole file: (N,) float64 at 44.1 kHz.
    The MIDI is written to midi_path (kept beside the songs' MIDI)."""
    n = int(round(seconds * SAMPLE_RATE_HZ))
    mid = mido.MidiFile(type=0, ticks_per_beat=480)
    track = mido.MidiTrack()
    mid.tracks.append(track)
    track.append(mido.MetaMessage("set_tempo", tempo=500_000))  # 120 BPM: 960 ticks per second
    for ch, program in enumerate(CHORD_PROGRAMS):
        track.append(mido.Message("program_change", channel=ch, program=program))
        track.append(mido.Message("control_change", channel=ch, control=7, value=90))
    for ch in range(len(CHORD_PROGRAMS)):
        for note in CHORD_NOTES:
            track.append(mido.Message("note_on", channel=ch, note=note, velocity=80))
    hold_ticks = int(seconds * 960) - 480  # release half a second before the end
    first = True
    for ch in range(len(CHORD_PROGRAMS)):
        for note in CHORD_NOTES:
            track.append(mido.Message("note_off", channel=ch, note=note, velocity=0, time=hold_ticks if first else 0))
            first = False
    track.append(mido.MetaMessage("end_of_track", time=480))
    mid.save(str(midi_path))
    return render_midi(midi_path, n)
