"""The paper's three features, pulse clarity and two sub-band fluxes: their numbers and numba kernels
(docs/features.md, v17; the event loop that runs them is engine/features/stream.py).

Definition (§3 of the spec, the ground truth): 44.1 kHz mono float64, silence before the start,
output j (t = j/30 s) depends only on x[0 : 1470 j).

- Pulse clarity: 0.1 s Hann frames every 10 ms, total power P (Parseval, no FFT), onset o = diff(P)
  unrectified, 5 s window of 500 onsets, centred 'coeff' autocorrelation at lags 0.3-1.5 s times the
  Toiviainen-Snyder resonance curve; max (MIRtoolbox MaxAutocor) and entropy (EntropyAutocor); a gate
  (project extension) zeroes it for silence and steady tones.
- Sub-band flux: elliptic band-pass ellip(2, 3 dB, 40 dB) per band (50-100 Hz, 3200-6400 Hz), 50 ms
  Hamming frames every 25 ms, Euclidean distance of successive |rfft 4096| spectra, mean of the last
  200 values (5 s).

The stream (engine/features/stream.py) calls these kernels from one per-sample event loop, so batch
== stream bitwise for any chunking. The only work outside numba is the FFT of the 1-2 flux frames per
hop (numpy pocketfft, preallocated output).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from engine.contract import SAMPLE_RATE

# --- the signal chain's numbers -------------------------------------------------------------------
# SAMPLE_RATE (Hz, the core's rate; other rates are resampled first), FPS (outputs per second),
# HOP_SAMPLES (1470 samples between outputs) and the feature names are the contract's.
WINDOW_S = 5.0  # s, the trailing analysis window of every feature

PC_FRAME_S = 0.1  # s, power-envelope frame (MIRtoolbox spectrogram frame)
PC_HOP_S = 0.01  # s, envelope hop (100 Hz)
PC_FRAME_SAMPLES = round(PC_FRAME_S * SAMPLE_RATE)  # 4410
PC_HOP_SAMPLES = round(PC_HOP_S * SAMPLE_RATE)  # 441
PC_FFT = 1 << (PC_FRAME_SAMPLES - 1).bit_length()  # 8192, MIRtoolbox 2^nextpow2
PC_RATE_HZ = SAMPLE_RATE / PC_HOP_SAMPLES  # 100 envelope samples per second
PC_WINDOW_FRAMES = round(WINDOW_S * PC_RATE_HZ)  # 500 onsets per window
PC_MIN_LAG_S, PC_MAX_LAG_S = 0.3, 1.5  # s, 200 and 40 BPM
PC_MIN_LAG = math.ceil(PC_MIN_LAG_S * PC_RATE_HZ - 1e-9)  # 30 envelope samples
PC_MAX_LAG = math.ceil(PC_MAX_LAG_S * PC_RATE_HZ - 1e-9)  # 150 envelope samples
PC_N_LAGS = PC_MAX_LAG - PC_MIN_LAG + 1  # 121
RESONANCE_CENTRE_S = 0.5  # s, Toiviainen-Snyder resonance peak
ENTROPY_EPS = 1e-12  # MIRtoolbox mirentropy's epsilons
GATE_RMS_MIN = 1e-4  # window RMS below -80 dBFS: silence, pulse clarity gated off
GATE_REL_MIN = 1e-3  # onset RMS relative to mean power below this: a steady tone, gated off

FLUX_FRAME_S = 0.05  # s, spectral frame of the flux
FLUX_FRAME_SAMPLES = round(FLUX_FRAME_S * SAMPLE_RATE)  # 2205
FLUX_HOP_NUM, FLUX_HOP_DEN = FLUX_FRAME_SAMPLES, 2  # hop 1102.5 samples: frame i ends at (2205 i) // 2
FLUX_FFT = 1 << (FLUX_FRAME_SAMPLES - 1).bit_length()  # 4096
FLUX_BINS = FLUX_FFT // 2 + 1  # 2049
FLUX_WINDOW_FRAMES = round(WINDOW_S * SAMPLE_RATE * FLUX_HOP_DEN / FLUX_HOP_NUM)  # 200 flux values
FLUX_BANDS_HZ = ((50.0, 100.0), (3200.0, 6400.0))  # MIRtoolbox 'SubBand' bands 2 and 8
FILTER_ORDER, FILTER_RIPPLE_DB, FILTER_STOP_DB = 2, 3.0, 40.0  # mirfilterbank 'Manual', ellip prototype

# First output whose windows hold no frame touching t < 0 (§3.3's intent). §3.3 says j >= 152, but output
# 152's onset window starts at o[7] = P[7] - P[6], and frame 6 spans x[-1764 : 2646): the start transient
# is still inside (a steady sine opens the gate there). Frame I_j - 500 starts at t >= 0 from j = 153.
VALID_FROM_J = 153
N_BANDS = len(FLUX_BANDS_HZ)

RAW_RING = 1 << PC_FRAME_SAMPLES.bit_length()  # 8192 >= 4410, power of two for mask indexing
BAND_RING = 1 << FLUX_FRAME_SAMPLES.bit_length()  # 4096 >= 2205

# --- windows and filters ----------------------------------------------------------------------------
def matlab_hanning(length: int) -> np.ndarray:
    """MATLAB hanning(L): symmetric Hann without zero end points, (L,) = np.hanning(L + 2)[1:-1]."""
    n = np.arange(1, length + 1, dtype=np.float64)
    return 0.5 - 0.5 * np.cos(2.0 * np.pi * n / (length + 1))


def matlab_hamming(length: int) -> np.ndarray:
    """MATLAB hamming(L): symmetric, (L,) = np.hamming(L)."""
    n = np.arange(length, dtype=np.float64)
    return 0.54 - 0.46 * np.cos(2.0 * np.pi * n / (length - 1))


# scipy.signal.ellip(2, 3, 40, band, btype="bandpass", fs=44100, output="sos") for the two bands,
# stored: importing scipy.signal costs ~1-2 s of `dancer run` start-up, and fixed coefficients keep
# training and live features identical whatever scipy version designs them (tests compare the two).
BAND_SOS_44K: dict[tuple[float, float], tuple[tuple[float, ...], ...]] = {
    (50.0, 100.0): (
        (0.009983562729804578, -0.019939508782856816, 0.00998356272980458, 1.0, -1.996936428786873, 0.99711205062495),
        (1.0, -1.9999962783392742, 1.0, 1.0, -1.9982738294247824, 0.998332352842127),
    ),
    (3200.0, 6400.0): (
        (0.03137463505386738, 0.035486409751242565, 0.03137463505386739, 1.0, -1.2092069774683243, 0.8375715161341362),
        (1.0, -1.985683872737089, 0.9999999999999999, 1.0, -1.671307756695407, 0.895119637869632),
    ),
}


def design_band_sos(band_hz: tuple[float, float], fs: int = SAMPLE_RATE) -> np.ndarray:
    """ellip(2, 3 dB, 40 dB) band-pass in SOS form (mirfilterbank 'Manual'), designed by scipy: (2, 6)."""
    import scipy.signal
    return scipy.signal.ellip(
        FILTER_ORDER, FILTER_RIPPLE_DB, FILTER_STOP_DB, list(band_hz), btype="bandpass", fs=fs, output="sos"
    ).astype(np.float64)


def band_sos(band_hz: tuple[float, float], fs: int = SAMPLE_RATE) -> np.ndarray:
    """The band-pass the features use, (2, 6) float64: stored for the project's bands at 44.1 kHz."""
    key = (float(band_hz[0]), float(band_hz[1]))
    if fs == SAMPLE_RATE and key in BAND_SOS_44K:
        return np.array(BAND_SOS_44K[key], dtype=np.float64)
    return design_band_sos(band_hz, fs)


def resonance_curve() -> np.ndarray:
    """Toiviainen-Snyder resonance at lags PC_MIN_LAG..PC_MAX_LAG: (121,) float64, max-normalised."""
    tau_s = np.arange(PC_MIN_LAG, PC_MAX_LAG + 1, dtype=np.float64) / PC_RATE_HZ
    rho = np.maximum(1.0 - 0.25 * np.log2(tau_s / RESONANCE_CENTRE_S) ** 2, 0.0)
    return rho / rho.max()


# --- numba kernels (one per step of the chain; shared by batch and stream) -------------------------
@njit(cache=True)
def sos_filter_inplace(sos, x, zi):
    """Direct-form II transposed biquads, scipy.signal.sosfilt's recursion. x (n,) filtered in place;
    zi (sections, 2) carried across calls."""
    n_sec = sos.shape[0]
    for n in range(x.shape[0]):
        v = x[n]
        for s in range(n_sec):
            y = sos[s, 0] * v + zi[s, 0]
            zi[s, 0] = sos[s, 1] * v - sos[s, 4] * y + zi[s, 1]
            zi[s, 1] = sos[s, 2] * v - sos[s, 5] * y
            v = y
        x[n] = v


@njit(cache=True)
def frame_power(buf, end, mask, window, n_fft):
    """sum_{k=0}^{N/2} |rfft_N(w * frame)|^2 by Parseval (even N), frame = buf[(end - L + i) & mask].

    = 0.5 * (N * sum (w x)^2 + (sum w x)^2 + (sum (-1)^i w x)^2).
    """
    length = window.shape[0]
    start = end - length
    s_sq = 0.0
    s_dc = 0.0
    s_ny = 0.0
    for i in range(0, length - 1, 2):
        v0 = window[i] * buf[(start + i) & mask]
        v1 = window[i + 1] * buf[(start + i + 1) & mask]
        s_sq += v0 * v0 + v1 * v1
        s_dc += v0 + v1
        s_ny += v0 - v1
    if length % 2 == 1:
        v0 = window[length - 1] * buf[(start + length - 1) & mask]
        s_sq += v0 * v0
        s_dc += v0
        s_ny += v0
    return 0.5 * (n_fft * s_sq + s_dc * s_dc + s_ny * s_ny)


@njit(cache=True)
def autocorr_coeff(y, r):
    """Centre y (W,) in place, r[k - PC_MIN_LAG] = sum_i y[i] y[i+k] / sum y^2 for k in PC_MIN_LAG..PC_MAX_LAG.

    Returns e = sum y^2 of the centred window; r is all zero when e == 0 (MIRtoolbox 'coeff').
    """
    w = y.shape[0]
    mean = 0.0
    for i in range(w):
        mean += y[i]
    mean /= w
    e = 0.0
    for i in range(w):
        y[i] -= mean
        e += y[i] * y[i]
    # Loop over i outside, lags inside: each lag keeps its own accumulator (summed in ascending i, the
    # plain dot-product order), and the inner loop over lags vectorises without reassociation. The lag
    # range is a compile-time constant on purpose: as run-time arguments the kernel is 2.5x slower.
    min_lag = PC_MIN_LAG
    n_lags = PC_N_LAGS
    acc = np.zeros(n_lags)
    for i in range(w - min_lag):
        yi = y[i]
        top = min(n_lags, w - i - min_lag)
        base = i + min_lag
        for k in range(top):
            acc[k] += yi * y[base + k]
    for k in range(n_lags):
        r[k] = acc[k] / e if e > 0.0 else 0.0
    return e


@njit(cache=True)
def entropy_autocor(a):
    """MIRtoolbox mirentropy of an autocorrelation curve a (K,): normalised entropy of max(a, 0)."""
    total = 0.0
    for k in range(a.shape[0]):
        if a[k] > 0.0:
            total += a[k]
    h = 0.0
    denom = total + ENTROPY_EPS
    for k in range(a.shape[0]):
        if a[k] > 0.0:
            p = a[k] / denom
            h -= p * math.log(p + ENTROPY_EPS)
    return h / math.log(a.shape[0])


@njit(cache=True)
def pulse_clarity(y, p_win, rho, r, power_norm, out_row):
    """Pulse clarity of one window. y (W,) onsets (overwritten), p_win (W,) frame powers, rho (K,).

    Writes pc_max_raw, pc_ent_raw, gate, gated pc (clipped 0..1) and gated entropy into out_row.
    power_norm = N/2 * sum(w^2) turns a mean frame power into a mean square of x.
    """
    w = y.shape[0]
    e = autocorr_coeff(y, r)
    best = -np.inf
    for k in range(r.shape[0]):
        r[k] *= rho[k]
        if r[k] > best:
            best = r[k]
    ent = entropy_autocor(r)
    mean_p = 0.0
    for i in range(w):
        mean_p += p_win[i]
    mean_p /= w
    rms_win = math.sqrt(max(mean_p, 0.0) / power_norm)
    rel = math.sqrt(e / w) / mean_p if mean_p > 0.0 else 0.0
    gate = rms_win >= GATE_RMS_MIN and rel >= GATE_REL_MIN
    out_row[3] = best
    out_row[4] = ent
    out_row[5] = 1.0 if gate else 0.0
    out_row[0] = min(max(best, 0.0), 1.0) if gate else 0.0
    out_row[6] = ent if gate else 1.0


@njit(cache=True)
def flux_update(spec, m_prev, f_ring, istate):
    """Finish one flux frame: spec (bands, bins) complex rfft of the windowed band frames.

    Per band: M = |spec|, F = ||M - M_prev||_2, M_prev <- M, push F into f_ring (bands, 200).
    """
    pos = istate[5]
    for b in range(spec.shape[0]):
        acc = 0.0
        for k in range(spec.shape[1]):
            re = spec[b, k].real
            im = spec[b, k].imag
            m = math.sqrt(re * re + im * im)  # not abs(): numba's complex abs (hypot) is 10x slower
            d = m - m_prev[b, k]
            acc += d * d
            m_prev[b, k] = m
        f_ring[b, pos] = math.sqrt(acc)
    istate[5] = (pos + 1) % f_ring.shape[1]
    istate[2] += 1


@njit(cache=True)
def window_band_frames(band_ring, end, window, fft_in):
    """fft_in[b, :L] = window * band_ring[b][end - L : end] (ring-indexed), zeros up to the FFT length."""
    length = window.shape[0]
    mask = band_ring.shape[1] - 1
    start = end - length
    for b in range(band_ring.shape[0]):
        for i in range(length):
            fft_in[b, i] = window[i] * band_ring[b, (start + i) & mask]
        for i in range(length, fft_in.shape[1]):
            fft_in[b, i] = 0.0


@njit(cache=True)
def sanitize(x, out):
    """out = x with NaN/Inf replaced by 0 and values clipped to [-1, 1]; returns the non-finite count."""
    bad = 0
    for i in range(x.shape[0]):
        v = x[i]
        if not math.isfinite(v):
            bad += 1
            v = 0.0
        elif v > 1.0:
            v = 1.0
        elif v < -1.0:
            v = -1.0
        out[i] = v
    return bad


def flux_spectra(x_b: np.ndarray, ends) -> np.ndarray:
    """|rfft_4096(hamming * x_b[e - 2205 : e])| for each frame end e (zero before the start).

    x_b (n,) band signal, ends (n_frames,) ints -> (n_frames, 2049). The stream's windowing kernel and
    magnitude, for checking against an independent STFT with any hop.
    """
    size = 1 << int(x_b.shape[0] + FLUX_FFT).bit_length()
    buf = np.zeros((1, size))
    buf[0, : x_b.shape[0]] = x_b
    hamm = matlab_hamming(FLUX_FRAME_SAMPLES)
    fft_in = np.zeros((1, FLUX_FFT))
    spec = np.zeros((1, FLUX_BINS), dtype=np.complex128)
    out = np.zeros((len(ends), FLUX_BINS))
    for row, end in enumerate(ends):
        window_band_frames(buf, int(end), hamm, fft_in)
        np.fft.rfft(fft_in, axis=1, out=spec)
        out[row] = np.sqrt(spec[0].real ** 2 + spec[0].imag ** 2)
    return out


