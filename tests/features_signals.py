"""Test signals for the feature tests, made with numpy (docs/audio-features.md §6.3)."""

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
