"""Tempo following: does a dance move at the song's tempo, and how soon after the tempo changes?

One convention throughout: a motion's **rhythm** is read from its mean joint speed (m/s, the mean
over the 22 joints of each joint's speed by central differences: export/measures.py's
`body_speed`, unsmoothed), taken relative to its own LEVEL_WINDOW_S moving mean, so that a quiet
passage's rhythm counts as much as a loud one's (a slower swing of the same size is slower, and
would otherwise lose a window it shares with a faster one). Its **dominant rhythm** (Hz) is the
frequency of the highest peak of that signal's power spectrum between RHYTHM_BAND_HZ (mean
removed, Hamming window, zero-padded to SPECTRUM_RESOLUTION_HZ, the peak refined by a parabola
through the log power of its three bins).
A limb that swings back and forth at f Hz is fastest twice per swing, so its speed rhythm is 2f;
a step or a bounce on every beat gives the beat's frequency.

A rhythm **follows** a tempo (BPM) when it is within FOLLOW_TOLERANCE (relative) of a simple ratio
of the beat frequency (tempo / 60 Hz): SIMPLE_RATIOS, a quarter, half, once or twice the beat. The
distance is |rhythm / (ratio x beat_hz) - 1| to the nearest ratio (the one with the least distance).

The **follow time** of a tempo change at change_s to new_tempo_bpm: centred windows of
FOLLOW_WINDOW_S every FOLLOW_HOP_S, each stamped at its centre, give a rhythm over time; the follow
time is the first centre at or after the change from which every later window (up to the last that
lies inside the motion, or before the next change) follows the new tempo, minus change_s (seconds;
None when it never does). A dance that switches at once gives ~0 s: a centred window reads the new
rhythm once most of it is past the switch (measured on constructed switches between tempos that
are no simple ratio of each other: -0.3 to +0.45 s of the truth; tests/export/test_tempo_following.py).
"""

from __future__ import annotations

import math

import numpy as np

from engine.contract import FPS
from export.measures import body_speed, smooth

RHYTHM_BAND_HZ = (0.2, 8.0)  # a quarter of 48 BPM to twice 240 BPM
SPECTRUM_RESOLUTION_HZ = 0.005  # zero-padding: the FFT's bin spacing before the parabolic refinement
SIMPLE_RATIOS = (0.25, 0.5, 1.0, 2.0)  # rhythm / beat frequency
FOLLOW_TOLERANCE = 0.05  # relative distance to a simple ratio that still counts as following
FOLLOW_WINDOW_S = 6.0  # seconds per sliding window of the follow time
FOLLOW_HOP_S = 0.25  # seconds between the sliding windows' centres
MIN_RHYTHM_S = 2.0  # a shorter motion has no dominant rhythm
LEVEL_WINDOW_S = 1.0  # the speed is read relative to its moving mean over this many seconds
SPEED_FLOOR_MPS = 0.01  # the least level a speed is divided by (a still body is not infinitely rhythmic)
SECONDS_PER_MINUTE = 60.0


def speed_signal(motion: np.ndarray, fps: float = FPS) -> np.ndarray:
    """motion (T, 22, 3) metres -> (T,) the rhythm's signal: the mean joint speed over its own
    LEVEL_WINDOW_S moving mean (dimensionless; 1 = the local level, floored at SPEED_FLOOR_MPS)."""
    motion = np.asarray(motion, dtype=np.float64)
    if motion.ndim != 3 or motion.shape[-1] != 3:
        raise ValueError(f"motion must be (T, J, 3), got {motion.shape}")
    speed = body_speed(motion, fps)
    return speed / np.maximum(smooth(speed, fps, LEVEL_WINDOW_S), SPEED_FLOOR_MPS)


def dominant_rhythm_hz(speed: np.ndarray, fps: float = FPS,
                       band_hz: tuple[float, float] = RHYTHM_BAND_HZ) -> float | None:
    """speed (T,) m/s at fps -> the dominant rhythm in Hz (see the module docstring); None when
    the signal is shorter than MIN_RHYTHM_S, not finite or without variation in the band."""
    x = np.asarray(speed, dtype=np.float64)
    if len(x) < MIN_RHYTHM_S * fps or not np.all(np.isfinite(x)):
        return None
    x = (x - x.mean()) * np.hamming(len(x))
    n_fft = 1 << math.ceil(math.log2(max(len(x), fps / SPECTRUM_RESOLUTION_HZ)))
    power = np.abs(np.fft.rfft(x, n_fft)) ** 2
    freqs = np.fft.rfftfreq(n_fft, 1.0 / fps)
    inside = np.nonzero((freqs >= band_hz[0]) & (freqs <= band_hz[1]))[0]
    if len(inside) < 3 or not power[inside].max() > 0:
        return None
    k = int(inside[np.argmax(power[inside])])
    return float(freqs[k] + _parabolic_offset(power, k) * (freqs[1] - freqs[0]))


def _parabolic_offset(power: np.ndarray, k: int) -> float:
    """Bins (-0.5..0.5) from bin k to the vertex of the parabola through log power at k-1, k, k+1."""
    if k == 0 or k == len(power) - 1:
        return 0.0
    a, b, c = np.log(power[k - 1:k + 2] + 1e-300)
    denominator = a - 2 * b + c
    return 0.0 if denominator == 0 else float(np.clip(0.5 * (a - c) / denominator, -0.5, 0.5))


def nearest_ratio(rhythm_hz: float, tempo_bpm: float) -> tuple[float, float]:
    """-> (the simple ratio nearest rhythm / beat frequency, the relative distance to it)."""
    if not (tempo_bpm > 0 and rhythm_hz > 0):
        raise ValueError(f"rhythm ({rhythm_hz} Hz) and tempo ({tempo_bpm} BPM) must be positive")
    beat_hz = tempo_bpm / SECONDS_PER_MINUTE
    distances = [abs(rhythm_hz / (r * beat_hz) - 1.0) for r in SIMPLE_RATIOS]
    best = int(np.argmin(distances))
    return SIMPLE_RATIOS[best], float(distances[best])


def follows(rhythm_hz: float | None, tempo_bpm: float) -> bool:
    """Is the rhythm within FOLLOW_TOLERANCE of a simple ratio of the tempo? (None: no rhythm, False)."""
    return rhythm_hz is not None and nearest_ratio(rhythm_hz, tempo_bpm)[1] <= FOLLOW_TOLERANCE


def tempo_measures(motion: np.ndarray, tempo_bpm: float | None, fps: float = FPS) -> dict:
    """motion (T, 22, 3) metres -> {rhythm_hz, tempo_ratio, tempo_ratio_distance, tempo_follows}:
    the dominant rhythm (Hz), the nearest simple ratio of the tempo and its relative distance, and
    1.0 / 0.0 for following (within FOLLOW_TOLERANCE); the last three None without a tempo or rhythm."""
    rhythm = dominant_rhythm_hz(speed_signal(motion, fps), fps)
    out = {"rhythm_hz": rhythm, "tempo_ratio": None, "tempo_ratio_distance": None, "tempo_follows": None}
    if tempo_bpm and rhythm is not None:
        ratio, distance = nearest_ratio(rhythm, tempo_bpm)
        out.update(tempo_ratio=ratio, tempo_ratio_distance=distance,
                   tempo_follows=float(distance <= FOLLOW_TOLERANCE))
    return out


def sliding_rhythm(speed: np.ndarray, fps: float = FPS, window_s: float = FOLLOW_WINDOW_S,
                   hop_s: float = FOLLOW_HOP_S) -> tuple[np.ndarray, np.ndarray]:
    """speed (T,) m/s -> (centres (W,) seconds, rhythms (W,) Hz, NaN where a window has none) of
    centred windows of window_s every hop_s that lie inside the signal."""
    n, hop = int(round(window_s * fps)), max(1, int(round(hop_s * fps)))
    starts = np.arange(0, len(speed) - n + 1, hop)
    rhythms = [dominant_rhythm_hz(speed[s:s + n], fps) for s in starts]
    return (starts + n / 2) / fps, np.array([np.nan if r is None else r for r in rhythms])


def follow_time_s(motion: np.ndarray, change_s: float, new_tempo_bpm: float, until_s: float | None = None,
                  fps: float = FPS, window_s: float = FOLLOW_WINDOW_S) -> float | None:
    """Seconds from a tempo change at change_s (seconds on the motion's clock) until the dance
    follows new_tempo_bpm for good (see the module docstring); windows are read up to until_s (the
    next change, default the motion's end). motion (T, 22, 3) metres. None: it never follows, or
    no window fits between the change and until_s."""
    if not new_tempo_bpm or new_tempo_bpm <= 0:
        raise ValueError(f"the new tempo must be positive, got {new_tempo_bpm}")
    centres, rhythms = sliding_rhythm(speed_signal(motion, fps), fps, window_s)
    end = until_s if until_s is not None else math.inf
    keep = (centres >= change_s) & (centres + window_s / 2 <= end + 1e-9)
    centres, rhythms = centres[keep], rhythms[keep]
    if len(centres) == 0:
        return None
    ok = np.array([follows(None if np.isnan(r) else float(r), new_tempo_bpm) for r in rhythms])
    if not ok[-1]:
        return None
    last_bad = np.nonzero(~ok)[0]
    first_good = int(last_bad[-1]) + 1 if len(last_bad) else 0
    return float(centres[first_good] - change_s)


def main_tempo_bpm(info: dict) -> float | None:
    """The tempo a whole song is danced against: the one that holds longest in its `tempo_segments`
    (a constant or jumped-to segment's BPM, a ramp's mean), else its `tempo_bpm`; None without one.

    A song that jumps from 137 to 110 BPM after 25 of its 58 s is mostly a 110 BPM song: its
    `tempo_bpm` (the first tempo) would call a dance that follows the jump one that does not.
    """
    segments = sorted(info.get("tempo_segments") or [], key=lambda s: float(s["start_s"]))
    beats = info.get("beats") or []
    ends = [s.get("end_s", nxt["start_s"]) for s, nxt in zip(segments, segments[1:])]
    if segments:  # the last segment ends where its map says, else at the song's last beat
        ends.append(segments[-1].get("end_s", beats[-1] if beats else None))
    if len(segments) > 1 and all(e is not None for e in ends):
        spans = [float(e) - float(s["start_s"]) for s, e in zip(segments, ends)]
        longest = segments[int(np.argmax(spans))]
        return 0.5 * (float(longest["bpm_start"]) + float(longest["bpm_end"]))
    return info.get("tempo_bpm") or None


def tempo_changes(segments: list[dict] | None) -> list[tuple[float, float, float | None]]:
    """A stimulus's tempo map -> [(change_s, new_tempo_bpm, next_change_s or None)] for each jump.
    segments: [{start_s, bpm_start, bpm_end, ...}] in time order (the corpus's `tempo_segments`,
    docs/corpus.md); a change is a segment whose opening tempo differs from the last one's closing
    tempo by more than FOLLOW_TOLERANCE, the new tempo its opening tempo."""
    segments = sorted(segments or [], key=lambda s: float(s["start_s"]))
    jumps = [(float(b["start_s"]), float(b["bpm_start"])) for a, b in zip(segments, segments[1:])
             if abs(float(b["bpm_start"]) / float(a["bpm_end"]) - 1.0) > FOLLOW_TOLERANCE]
    return [(t, bpm, jumps[i + 1][0] if i + 1 < len(jumps) else None) for i, (t, bpm) in enumerate(jumps)]


def change_measures(motion: np.ndarray, changes: list[tuple[float, float, float | None]], start_s: float = 0.0,
                    fps: float = FPS) -> dict:
    """Each tempo change inside motion (T, 22, 3) metres, whose frame 0 is at start_s on the song's
    clock -> {tempo_changes: how many, tempo_changes_followed: the fraction followed, tempo_follow_time_s:
    the mean follow time of those followed} (None entries without a change inside the motion)."""
    duration_s = len(motion) / fps
    times = []
    inside = [(t - start_s, bpm, None if nxt is None else nxt - start_s) for t, bpm, nxt in changes
              if 0 <= t - start_s < duration_s]
    for t, bpm, nxt in inside:
        times.append(follow_time_s(motion, t, bpm, nxt, fps))
    followed = [x for x in times if x is not None]
    return {"tempo_changes": len(inside) or None,
            "tempo_changes_followed": len(followed) / len(inside) if inside else None,
            "tempo_follow_time_s": float(np.mean(followed)) if followed else None}
