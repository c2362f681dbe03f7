"""The package's own music: six training stimuli, one unseen song and white noise, synthesised.

The six training stimuli differ in tempo, tonality and beat presence (as the paper's), and each one
*changes inside the recording*: sections with and without a beat, breaks, drops and crescendos, so
that movement which follows the music differs from movement that only continues itself
(docs/audio-matters.md). Instruments are placed where the features listen:

- kick drum and bass: 50-100 Hz (the `flux_low` band),
- hi-hats and noise shimmer: 3200-6400 Hz (the `flux_high` band),
- pads, drones, melody: 200-1600 Hz, mostly outside both bands (tonality, little flux).

Each stimulus is a list of sections over the *fraction* of its length, so a 12 s test excerpt has
the same changes as the 60 s recording. An instrument's gain ramps linearly inside a section
(crescendo when start != end) and jumps at a section boundary through a short fade.

`make_stimulus(name, seconds, seed)` is deterministic for a seed and vectorised numpy: a minute of
audio takes a fraction of a second.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from engine.contract import SAMPLE_RATE  # noqa: F401  (Hz, what every stimulus is written at)
from engine.errors import UsageError

PEAK = 0.9  # full-scale peak of every stimulus
FADE_S = 0.05  # seconds: gain jumps at section boundaries are this short ramps (no clicks)
KICK_S = 0.30  # seconds: kick drum sample length
HAT_S = 0.06  # seconds: hi-hat sample length
ENV_STEP = 32  # samples: hold step of the gain envelopes

INSTRUMENTS = ("kick", "bass", "hats", "pad", "shimmer", "rumble", "melody", "perc")

# Section = (start fraction, {instrument: gain | (gain at start, gain at end)}); instruments not named are 0.
STIMULI: dict[str, dict] = {
    "house_120": {
        "tempo_bpm": 120.0, "key": "A minor", "beat": "changing",
        "description": "house groove, 120 BPM, A minor: pad intro, kick+hats groove, pad-only break, "
                       "hi-hat crescendo into a full drop, hats-only outro",
        "in_training": True,
        "sections": [
            (0.00, {"pad": 0.5}),
            (0.15, {"kick": 1.0, "bass": 0.6, "hats": 0.5, "pad": 0.3}),
            (0.35, {"pad": 0.6, "melody": 0.3}),
            (0.50, {"pad": 0.4, "hats": (0.0, 1.0), "shimmer": (0.0, 0.4)}),
            (0.65, {"kick": 1.0, "bass": 0.8, "hats": 1.0, "pad": 0.3, "melody": 0.3}),
            (0.85, {"hats": 0.8, "pad": 0.2}),
        ],
    },
    "funk_100": {
        "tempo_bpm": 100.0, "key": "D major", "beat": "changing",
        "description": "funk, 100 BPM, D major: bass and kick, then busy hats, a break with bass only, "
                       "a drop with everything, fade to pads",
        "in_training": True,
        "sections": [
            (0.00, {"kick": 0.8, "bass": 0.9}),
            (0.20, {"kick": 0.8, "bass": 0.9, "hats": 1.0, "melody": 0.4}),
            (0.40, {"bass": 0.5, "pad": 0.4}),
            (0.55, {"kick": 1.0, "bass": 1.0, "hats": 1.0, "shimmer": 0.3, "melody": 0.4}),
            (0.80, {"pad": 0.6, "hats": (0.6, 0.0)}),
        ],
    },
    "slow_75": {
        "tempo_bpm": 75.0, "key": "E minor", "beat": "changing",
        "description": "slow half-time groove, 75 BPM, E minor: long pad sections, a kick-only drop, "
                       "a hi-hat section, a crescendo of everything",
        "in_training": True,
        "sections": [
            (0.00, {"pad": 0.7, "melody": 0.3}),
            (0.20, {"kick": 1.0, "bass": 0.7, "pad": 0.3}),
            (0.40, {"pad": 0.6}),
            (0.55, {"hats": 0.9, "pad": 0.4, "perc": 0.3}),
            (0.75, {"kick": (0.2, 1.0), "bass": (0.2, 1.0), "hats": (0.2, 1.0), "shimmer": (0.0, 0.5), "pad": 0.3}),
        ],
    },
    "drone_ambient": {
        "tempo_bpm": None, "key": "C major (drone)", "beat": "none",
        "description": "ambient drone, no beat, C major: pad swells, a low rumble that comes and goes, "
                       "bright noise shimmer crescendos and decays",
        "in_training": True,
        "sections": [
            (0.00, {"pad": (0.2, 0.8)}),
            (0.20, {"pad": 0.6, "rumble": (0.0, 1.0)}),
            (0.40, {"pad": 0.5, "shimmer": (0.0, 1.0)}),
            (0.60, {"pad": 0.4, "shimmer": (1.0, 0.1), "rumble": 0.6}),
            (0.80, {"pad": (0.8, 0.2), "melody": 0.3}),
        ],
    },
    "breakbeat_140": {
        "tempo_bpm": 140.0, "key": "G minor", "beat": "changing",
        "description": "breakbeat, 140 BPM, G minor: fast hats and kicks, beatless breaks with shimmer, "
                       "a build-up and a hard drop",
        "in_training": True,
        "sections": [
            (0.00, {"kick": 1.0, "hats": 0.9, "bass": 0.5}),
            (0.25, {"shimmer": 0.6, "pad": 0.5}),
            (0.40, {"hats": (0.0, 1.0), "kick": (0.0, 0.6), "pad": 0.3}),
            (0.55, {"kick": 1.0, "hats": 1.0, "bass": 1.0, "shimmer": 0.3}),
            (0.80, {"pad": 0.6, "rumble": 0.4}),
        ],
    },
    "rubato_pads": {
        "tempo_bpm": None, "key": "F major", "beat": "none",
        "description": "rubato, no steady beat, F major: pads with irregular plucks and soft hits, "
                       "a dense irregular-percussion passage, a calm ending",
        "in_training": True,
        "sections": [
            (0.00, {"pad": 0.6, "melody": 0.3}),
            (0.25, {"pad": 0.4, "perc": 0.8, "shimmer": 0.2}),
            (0.50, {"pad": 0.5, "perc": 1.0, "rumble": 0.6, "shimmer": 0.5}),
            (0.75, {"pad": 0.7}),
        ],
    },
    "unseen": {
        "tempo_bpm": 87.0, "key": "F# major", "beat": "changing",
        "description": "a song no training recording uses: 87 BPM, F# major, square-wave arpeggios and "
                       "claps on a different timbre, with a quiet bridge",
        "in_training": False,
        "sections": [
            (0.00, {"kick": 0.6, "hats": 0.4, "melody": 0.8, "perc": 0.4}),
            (0.45, {"melody": 0.8, "pad": 0.4}),
            (0.60, {"kick": 0.8, "bass": 0.6, "hats": 0.7, "melody": 0.8, "perc": 0.5}),
        ],
        "square": True,
    },
    "noise": {
        "tempo_bpm": None, "key": None, "beat": "none",
        "description": "white noise (Gaussian, peak 0.9)",
        "in_training": False,
        "sections": [],
    },
}
TRAINING_STIMULI: tuple[str, ...] = tuple(n for n, s in STIMULI.items() if s["in_training"])

_KEY_ROOT_HZ = {"A": 220.0, "D": 146.83, "E": 164.81, "C": 130.81, "G": 196.0, "F": 174.61, "F#": 185.0}


def _scale(key: str | None) -> tuple[float, np.ndarray]:
    """(root frequency Hz, semitone steps of the scale) for 'X major' / 'X minor'."""
    name = (key or "C major").split()[0]
    minor = "minor" in (key or "")
    steps = np.array([0, 2, 3, 5, 7, 8, 10] if minor else [0, 2, 4, 5, 7, 9, 11])
    return _KEY_ROOT_HZ.get(name, 130.81), steps


def _envelope(sections: list, instrument: str, seconds: float, t: np.ndarray) -> np.ndarray:
    """Gain of one instrument at times t (s), from the section list."""
    xs, ys = [0.0], [0.0]
    for k, (start, gains) in enumerate(sections):
        end = sections[k + 1][0] if k + 1 < len(sections) else 1.0
        g = gains.get(instrument, 0.0)
        g0, g1 = g if isinstance(g, tuple) else (g, g)
        t0, t1 = start * seconds, end * seconds
        xs += [t0 + (FADE_S if k else 0.0), t1]
        ys += [g0, g1]
    if len(xs) == 1:
        return np.zeros_like(t)
    ys[0] = ys[1]
    return np.interp(t, np.array(xs), np.array(ys))


def _place(n: int, times_s: np.ndarray, gains: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """Sum of `sample` placed at each time with its gain: (n,) float64."""
    out = np.zeros(n)
    idx = np.round(np.asarray(times_s) * SAMPLE_RATE).astype(np.int64)
    for i, g in zip(idx, gains):  # a few hundred hits: slicing beats a full-length convolution
        if g > 0 and 0 <= i < n:
            m = min(len(sample), n - i)
            out[i : i + m] += g * sample[:m]
    return out


def _kick() -> np.ndarray:
    t = np.arange(int(KICK_S * SAMPLE_RATE)) / SAMPLE_RATE
    freq = 50.0 + 60.0 * np.exp(-t / 0.03)  # pitch drop 110 -> 50 Hz, inside the low band
    phase = 2 * np.pi * np.cumsum(freq) / SAMPLE_RATE
    return np.sin(phase) * np.exp(-t / 0.12)


def _hat(rng: np.random.Generator) -> np.ndarray:
    n = int(HAT_S * SAMPLE_RATE)
    sos = signal.butter(4, [3400, 7000], btype="bandpass", fs=SAMPLE_RATE, output="sos")
    noise = signal.sosfilt(sos, rng.standard_normal(n))
    return noise * np.exp(-np.arange(n) / SAMPLE_RATE / 0.015) * 2.0


def _band_noise(rng: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
    sos = signal.butter(4, [lo, hi], btype="bandpass", fs=SAMPLE_RATE, output="sos")
    x = signal.sosfilt(sos, rng.standard_normal(n))
    return x / (np.std(x) + 1e-12)


def make_stimulus(name: str, seconds: float = 60.0, seed: int = 0) -> np.ndarray:
    """Synthesise one stimulus.

    name: a key of STIMULI. seconds: length. seed: the random parts (noise, hit timing, notes).
    Returns (N,) float64 at 44.1 kHz, N = round(seconds * 44100), peak 0.9.
    """
    if name not in STIMULI:
        raise UsageError(f"unknown stimulus {name!r}; choose from {', '.join(STIMULI)}")
    if not seconds > 0:
        raise UsageError(f"stimulus length must be positive, got {seconds} s")
    spec = STIMULI[name]
    n = int(round(seconds * SAMPLE_RATE))
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    if name == "noise":
        return _normalise_peak(rng.standard_normal(n))

    t = np.arange(n) / SAMPLE_RATE
    sections = spec["sections"]
    used = {inst for _, gains in sections for inst in gains}
    zero = np.zeros(1)
    # Gains vary slowly: computed on a coarse grid and held (ENV_STEP samples = 0.7 ms).
    t_coarse = t[::ENV_STEP]
    env = {
        inst: np.repeat(_envelope(sections, inst, seconds, t_coarse), ENV_STEP)[:n] if inst in used else zero
        for inst in INSTRUMENTS
    }
    root_hz, steps = _scale(spec["key"])
    # The parts draw from one generator in this order (rhythm, pad, melody, percussion, noise), so
    # a seed gives the same audio bit for bit.
    out, note_s = _rhythm_section(spec, t, seconds, env, used, root_hz, rng)
    if "pad" in used:
        out += _pad(t, t_coarse, env["pad"], root_hz, steps, rng)
    out += _melody(spec, t, seconds, env["melody"], "melody" in used, note_s, root_hz, steps, rng)
    if "perc" in used:
        out += _percussion(n, seconds, sections, rng)
    # Continuous noise: shimmer in the high band, rumble in the low band (flux without a pulse).
    if "shimmer" in used:
        out += 0.08 * env["shimmer"] * _band_noise(rng, n, 3300, 6300)
    if "rumble" in used:
        out += 0.25 * env["rumble"] * _band_noise(rng, n, 52, 95)
    return _normalise_peak(out)


def _rhythm_section(spec: dict, t: np.ndarray, seconds: float, env: dict, used: set, root_hz: float,
                    rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Kick, hats and bass on the beat grid of spec["tempo_bpm"] (none when 0) -> ((N,) float64, the
    melody's note length in seconds)."""
    n = len(t)
    out = np.zeros(n)
    tempo = spec["tempo_bpm"]
    if not tempo:
        return out, 1.3
    sections = spec["sections"]
    beat_s = 60.0 / tempo
    beats = np.arange(0.0, seconds, beat_s)
    kick_times = beats if tempo < 130 else beats[(np.arange(len(beats)) % 4) != 3]  # breakbeat gaps
    out += 0.9 * _place(n, kick_times, _envelope(sections, "kick", seconds, kick_times), _kick())
    eighths = np.arange(0.0, seconds, beat_s / 2)
    accent = np.where(np.arange(len(eighths)) % 2 == 1, 1.0, 0.6)  # off-beat hats louder
    out += 0.35 * _place(n, eighths, accent * _envelope(sections, "hats", seconds, eighths), _hat(rng))
    # Bass: one note per beat, root and fifth an octave below the low band's top (55-98 Hz).
    bass_hz = root_hz / 4 * np.where(np.arange(len(beats)) % 4 < 2, 1.0, 2 ** (7 / 12))
    bass_hz = np.where(bass_hz > 98, bass_hz / 2, bass_hz)
    beat_idx = np.minimum((t / beat_s).astype(np.int64), len(beats) - 1)
    within = t - beats[beat_idx]
    bass = np.sin(2 * np.pi * np.cumsum(bass_hz[beat_idx]) / SAMPLE_RATE) * np.exp(-within / (0.6 * beat_s))
    out += 0.5 * env["bass"] * bass if "bass" in used else 0.0
    return out, (beat_s / 2 if spec.get("square") else beat_s)


def _pad(t: np.ndarray, t_coarse: np.ndarray, env: np.ndarray, root_hz: float, steps: np.ndarray,
         rng: np.random.Generator) -> np.ndarray:
    """A triad in the key, one harmonic (200-1000 Hz), with a slow random swell -> (N,) float64.
    float32 phases: the error (~1e-3 rad) is inaudible and halves the cost."""
    n = len(t)
    triad = root_hz * 2 ** (steps[[0, 2, 4]] / 12)
    t32 = t.astype(np.float32)
    pad = np.zeros(n, dtype=np.float32)
    for k, f in enumerate(triad):
        ph = np.float32(2 * np.pi * f) * t32
        pad += np.sin(ph + np.float32(k)) + np.float32(0.3) * np.sin(ph + ph)
    # Slow random swell (aperiodic, +-15 %): a perfectly steady pad has an energy ripple whose
    # period can fall in pulse clarity's 0.3-1.5 s lag range and read as a "clear pulse".
    swell = signal.sosfilt(signal.butter(2, 0.8, fs=SAMPLE_RATE / ENV_STEP, output="sos"),
                           rng.standard_normal(len(t_coarse)))
    swell = 1.0 + 0.15 * swell / (np.std(swell) + 1e-12)
    return 0.15 * env * np.repeat(swell, ENV_STEP)[:n] * pad


def _melody(spec: dict, t: np.ndarray, seconds: float, env: np.ndarray, used: bool, note_s: float,
            root_hz: float, steps: np.ndarray, rng: np.random.Generator) -> np.ndarray | float:
    """Scale notes, one per note_s seconds, plucked envelope -> (N,) float64, or 0.0 when unused.
    The notes are drawn even when unused, so the later parts see the same random stream."""
    n_notes = int(np.ceil(seconds / note_s)) + 1
    degrees = rng.integers(0, len(steps), n_notes)
    if not used:
        return 0.0
    note_hz = 2 * root_hz * 2 ** (steps[degrees] / 12)
    note_idx = np.minimum((t / note_s).astype(np.int64), n_notes - 1)
    phase = 2 * np.pi * np.cumsum(note_hz[note_idx]) / SAMPLE_RATE
    tone = np.sign(np.sin(phase)) * 0.5 if spec.get("square") else np.sin(phase)
    return 0.25 * env * tone * np.exp(-(t - note_idx * note_s) / 0.35)


def _percussion(n: int, seconds: float, sections, rng: np.random.Generator) -> np.ndarray:
    """Irregular percussion (no grid): Poisson hit times, hat-like and kick-like hits -> (n,) float64."""
    hits = np.cumsum(rng.exponential(0.35, int(seconds / 0.35 * 2) + 10))
    hits = hits[hits < seconds]
    gains = _envelope(sections, "perc", seconds, hits) * rng.uniform(0.4, 1.0, len(hits))
    return 0.3 * _place(n, hits, gains, _hat(rng)) + 0.3 * _place(n, hits[::3], gains[::3], _kick())


def _normalise_peak(x: np.ndarray) -> np.ndarray:
    """Scale to peak PEAK exactly (the clip only removes the last ulp of rounding)."""
    peak = np.max(np.abs(x))
    return np.clip(x * (PEAK / peak), -PEAK, PEAK) if peak > 0 else x
