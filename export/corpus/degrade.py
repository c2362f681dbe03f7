"""The song as a microphone in a room hears it: reverb, 48 kHz, noise, a limiter.

1. Room: convolution with a synthetic impulse response (direct path 1.0 at t = 0, so the beats do
   not move; a few early reflections in the first 40 ms; then exponentially decaying, low-passed
   noise that falls 60 dB in RT60, drawn from RT60_RANGE_S), at the direct-to-reverberant ratio
   drawn from DRR_RANGE_DB. The output keeps the input's length (the tail past the end is cut).
2. 48 kHz: scipy.signal.resample_poly (44 100 -> 48 000 is up 160, down 147), as a 48 kHz
   interface records it.
3. Level and noise: scaled to INPUT_RMS_DBFS, then white Gaussian noise at SNR_DB below the
   signal's RMS (over the whole file), the microphone's and the room's hiss.
4. Limiter: a look-ahead peak limiter (gain reaches its minimum LOOKAHEAD_S before a peak, holds
   RELEASE_S, ramps back), so |out| <= LIMIT_THRESHOLD < 1 without clipping.
"""

from __future__ import annotations

from math import gcd

import numpy as np
from scipy import ndimage, signal

RT60_RANGE_S = (0.4, 0.8)  # seconds: reverberation time (60 dB decay), drawn per song
DRR_RANGE_DB = (0.0, 6.0)  # dB: direct-to-reverberant energy ratio, drawn per song
EARLY_REFLECTIONS = 8
EARLY_WINDOW_S = (0.003, 0.040)  # seconds: where the early reflections fall
LATE_START_S = 0.008  # seconds: the diffuse tail starts after the first reflections
LATE_LOWPASS_HZ = 5000.0  # walls absorb the highs: the tail is darker than the direct sound
OUT_SAMPLE_RATE_HZ = 48_000
INPUT_RMS_DBFS = -18.0  # the microphone preamp's level: music RMS before the limiter
SNR_DB = 20.0  # signal RMS / noise RMS, dB
LIMIT_THRESHOLD = 0.95  # full-scale units: the limiter's ceiling
LOOKAHEAD_S = 0.005  # seconds: the gain is down before the peak arrives
RELEASE_S = 0.060  # seconds: the gain holds this long after a peak before it recovers


def room_impulse_response(rt60_s: float, drr_db: float, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
    """(L,) float64, L ~ 1.2 * RT60 * sample_rate; ir[0] = 1 (the direct path, no delay)."""
    n = int(1.2 * rt60_s * sample_rate)
    t = np.arange(n) / sample_rate
    decay = np.exp(-6.907755 * t / rt60_s)  # 60 dB over rt60_s: ln(1000) = 6.9078
    reverb = np.zeros(n)
    delays = rng.uniform(*EARLY_WINDOW_S, EARLY_REFLECTIONS)
    for d in delays:
        reverb[int(d * sample_rate)] += rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.7) * np.exp(-6.907755 * d / rt60_s)
    late = rng.normal(0.0, 1.0, n) * decay * (t >= LATE_START_S)
    b, a = signal.butter(2, LATE_LOWPASS_HZ / (sample_rate / 2))
    late = signal.lfilter(b, a, late)
    # early and late share the reverberant energy; scale it to the drawn direct-to-reverberant ratio
    early_e, late_e = float(np.sum(reverb**2)), float(np.sum(late**2))
    reverb = reverb / np.sqrt(early_e) * np.sqrt(0.3) + late / np.sqrt(late_e) * np.sqrt(0.7)
    reverb *= 10.0 ** (-drr_db / 20.0)
    reverb[0] = 1.0  # the direct path: unit gain, no delay
    return reverb


def apply_room(audio: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """Causal convolution, same length as `audio` (N,)."""
    return signal.fftconvolve(audio, ir)[: len(audio)]


def resample(audio: np.ndarray, sr_in: int, sr_out: int = OUT_SAMPLE_RATE_HZ) -> np.ndarray:
    """(N,) at sr_in -> (round(N * sr_out / sr_in),) at sr_out (polyphase, zero phase)."""
    g = gcd(sr_in, sr_out)
    return signal.resample_poly(audio, sr_out // g, sr_in // g)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def add_noise(audio: np.ndarray, snr_db: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(audio + noise, noise): white Gaussian noise with RMS exactly rms(audio) / 10^(snr/20)."""
    noise = rng.normal(0.0, 1.0, audio.shape)
    noise *= rms(audio) / (10.0 ** (snr_db / 20.0)) / rms(noise)
    return audio + noise, noise


def limiter_gain(audio: np.ndarray, sample_rate: int, threshold: float = LIMIT_THRESHOLD,
                 lookahead_s: float = LOOKAHEAD_S, release_s: float = RELEASE_S) -> np.ndarray:
    """(N,) gain in (0, 1] with gain * |audio| <= threshold everywhere.

    The needed gain min(1, threshold/|x|) is taken as a minimum over [t - release, t + lookahead]
    (g1), then averaged over [t - lookahead, t]; every g1 in that average already includes t's
    need, so the smooth gain never lets a peak through.
    """
    need = np.minimum(1.0, threshold / np.maximum(np.abs(audio), 1e-12))
    n = len(need)
    a = max(1, int(round(lookahead_s * sample_rate)))
    r = max(0, int(round(release_s * sample_rate)))
    r += (r + a) % 2  # an odd window, so a centred minimum filter has a whole half-width
    half = (r + a) // 2
    ext = np.pad(need, (r + a, a), mode="constant", constant_values=1.0)  # ext[k] = need[k - r - a]
    # g1[m] (m = 0..n+a-1, time u = m - a) = min of need over [u - r, u + a] = ext[m .. m + r + a]
    g1 = ndimage.minimum_filter1d(ext, r + a + 1, mode="nearest")[half: half + n + a]
    # gain[t] = mean of g1 over u in [t - a, t], i.e. m in [t, t + a]
    c = np.concatenate([[0.0], np.cumsum(g1)])
    return np.minimum((c[a + 1: a + 1 + n] - c[:n]) / (a + 1), 1.0)


def limit(audio: np.ndarray, sample_rate: int) -> np.ndarray:
    return audio * limiter_gain(audio, sample_rate)


def degrade(audio: np.ndarray, sample_rate: int, seed: int) -> tuple[np.ndarray, dict]:
    """(N,) clean mono -> ((M,) float64 at OUT_SAMPLE_RATE_HZ, within [-LIMIT_THRESHOLD, ...],
    parameters drawn: {"rt60_s", "drr_db", "snr_db", "sample_rate", "seed"})."""
    rng = np.random.default_rng(seed)
    rt60_s = float(rng.uniform(*RT60_RANGE_S))
    drr_db = float(rng.uniform(*DRR_RANGE_DB))
    wet = apply_room(np.asarray(audio, dtype=np.float64), room_impulse_response(rt60_s, drr_db, sample_rate, rng))
    x = resample(wet, sample_rate, OUT_SAMPLE_RATE_HZ)
    level = rms(x)
    if level > 0:
        noisy, _ = add_noise(x * (10.0 ** (INPUT_RMS_DBFS / 20.0) / level), SNR_DB, rng)
    else:  # silence: the noise alone, at the level it would have under music
        noisy = rng.normal(0.0, 10.0 ** ((INPUT_RMS_DBFS - SNR_DB) / 20.0), x.shape)
    out = limit(noisy, OUT_SAMPLE_RATE_HZ)
    return out, {"rt60_s": rt60_s, "drr_db": drr_db, "snr_db": SNR_DB, "sample_rate": OUT_SAMPLE_RATE_HZ,
                 "seed": int(seed)}
