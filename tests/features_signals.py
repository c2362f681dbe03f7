"""Test signals for the feature tests, made with numpy (docs/features.md §6.3)."""

from __future__ import annotations

import numpy as np

FS = 44_100  # Hz


def clicks(bpm: float, seconds: float, fs: int = FS, amp: float = 0.5, start_s: float = 0.0) -> np.ndarray:
    """Click track: 5 ms 2 kHz blips every 60/bpm s, the first at start_s. (N,) float64."""
    n = int(seconds * fs)
    x = np.zeros(n)
    blip_n = int(0.005 * fs)
    blip = amp * np.sin(2 * np.pi * 2000.0 * np.arange(blip_n) / fs)
    for t0 in np.arange(start_s, seconds, 60.0 / bpm):
        i = int(round(t0 * fs))
        m = min(blip_n, n - i)
        x[i : i + m] += blip[:m]
    return x


def sine(freq_hz: float, seconds: float, fs: int = FS, amp: float = 0.5) -> np.ndarray:
    return amp * np.sin(2 * np.pi * freq_hz * np.arange(int(seconds * fs)) / fs)


def bursts(freq_hz: float, seconds: float, fs: int = FS, amp: float = 0.5, rate_hz: float = 2.0) -> np.ndarray:
    """Sine gated on/off at rate_hz (half the period on)."""
    t = np.arange(int(seconds * fs)) / fs
    gate = (np.floor(t * rate_hz * 2) % 2 == 0).astype(np.float64)
    return amp * gate * np.sin(2 * np.pi * freq_hz * t)


def noise(seconds: float, fs: int = FS, std: float = 0.1, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, std, int(seconds * fs))


def resonance_peak(bpm: float, rho: np.ndarray, min_lag: int = 30, rate_hz: float = 100.0) -> float:
    """Expected MaxAutocor of a perfect metronome: max over the two nearest lags of (1 - tau/5 s) rho(tau)."""
    tau = 60.0 / bpm
    k = tau * rate_hz
    best = 0.0
    for lag in (int(np.floor(k)), int(np.ceil(k))):
        best = max(best, (1 - lag / (5 * rate_hz)) * rho[lag - min_lag])
    return best


def drums(bpm: float, seconds: float, fs: int = FS, seed: int = 0, start_s: float = 0.0) -> np.ndarray:
    """Syncopated 4/4 drum pattern, (N,) float64. In eighth notes of a bar: kick on 1, the 'and' of 2
    and 3 (positions 0, 3, 4), snare on 2 and 4 (2, 6), a hi-hat on every eighth (off-beats louder).
    Kick: 140 -> 50 Hz sweep, 0.15 s decay; snare: noise + 190 Hz, 60 ms; hat: differenced noise, 12 ms."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fs)
    x = np.zeros(n)
    t = np.arange(int(0.25 * fs)) / fs
    kick = np.sin(2 * np.pi * np.cumsum(50 + 90 * np.exp(-t / 0.03)) / fs) * np.exp(-t / 0.15)
    snare = (0.6 * rng.standard_normal(len(t)) + 0.4 * np.sin(2 * np.pi * 190 * t)) * np.exp(-t / 0.06)
    hn = rng.standard_normal(int(0.05 * fs))
    hat = 0.5 * np.diff(hn, prepend=0.0) * np.exp(-np.arange(len(hn)) / fs / 0.012)

    def add(i, sample, gain):
        m = min(len(sample), n - i)
        x[i : i + m] += gain * sample[:m]

    for k, t0 in enumerate(np.arange(start_s, seconds, 60.0 / bpm / 2)):
        i = int(round(t0 * fs))
        pos = k % 8
        add(i, hat, 0.25 if pos % 2 else 0.15)
        if pos in (0, 3, 4):
            add(i, kick, 0.7)
        if pos in (2, 6):
            add(i, snare, 0.5)
    return x


def tracked_beats(fields: dict) -> np.ndarray:
    """Beat times (s) the tracker reports: where the phase wraps from ~2 pi to ~0 between outputs,
    interpolated back with the tracked tempo. fields: extract_all(..., beat=True)."""
    from engine.features.beat import beat_times
    return beat_times(fields["t"], fields["beat_phase"], fields["beat_bpm"])


def f_measure(est: np.ndarray, ref: np.ndarray, tol_s: float = 0.07) -> float:
    """Beat-tracking F-measure (MIREX): greedy one-to-one matches within +-tol_s."""
    if len(est) == 0 or len(ref) == 0:
        return 0.0
    used = np.zeros(len(ref), bool)
    hits = 0
    for e in est:
        d = np.abs(ref - e)
        d[used] = np.inf
        k = int(np.argmin(d))
        if d[k] <= tol_s:
            used[k] = True
            hits += 1
    if hits == 0:
        return 0.0
    p, r = hits / len(est), hits / len(ref)
    return 2 * p * r / (p + r)


def phase_error_s(fields: dict, first_beat_s: float, period_s: float) -> np.ndarray:
    """|tracked phase - true phase| of a steady grid, in seconds, per output (J,)."""
    true = ((fields["t"] - first_beat_s) / period_s) % 1.0
    est = fields["beat_phase"] / (2 * np.pi)
    return np.abs(((est - true + 0.5) % 1.0) - 0.5) * period_s
