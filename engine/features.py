"""Causal audio features at 30 Hz: pulse clarity and two sub-band fluxes (docs/features.md, v17).

Definition (§3 of the spec, the ground truth): 44.1 kHz mono float64, silence before the start,
output j (t = j/30 s) depends only on x[0 : 1470 j).

- Pulse clarity: 0.1 s Hann frames every 10 ms, total power P (Parseval, no FFT), onset o = diff(P)
  unrectified, 5 s window of 500 onsets, centred 'coeff' autocorrelation at lags 0.3-1.5 s times the
  Toiviainen-Snyder resonance curve; max (MIRtoolbox MaxAutocor) and entropy (EntropyAutocor); a gate
  (project extension) zeroes it for silence and steady tones.
- Sub-band flux: elliptic band-pass ellip(2, 3 dB, 40 dB) per band (50-100 Hz, 3200-6400 Hz), 50 ms
  Hamming frames every 25 ms, Euclidean distance of successive |rfft 4096| spectra, mean of the last
  200 values (5 s).

- Beat (beat=True; docs/features.md, "Beat"): an onset function at 100 Hz (rectified rises of the
  20 ms log energy of the raw signal and of the two flux bands), its exponentially forgetting
  autocorrelation read through a comb of period multiples with a tempo prior (tempo), and its circular
  mean at the tracked period over the last 3 s (phase, phase concentration). Outputs beat_sin, beat_cos
  = confidence x (sin, cos) of the phase (0 on each beat, 2 pi at the next).

Batch (`extract`) is the streaming object (`FeatureStream`) fed the whole signal in one push: the same
numba kernels, the same per-frame event loop, so batch == stream bitwise for any chunking. The only
work outside numba is the FFT of the 1-2 flux frames per hop (numpy pocketfft, preallocated output).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from engine.contract import ALL_FEATURE_NAMES, BEAT_FEATURE_NAMES, FEATURE_NAMES, FPS, HOP_SAMPLES, SAMPLE_RATE  # noqa: F401
from engine.resample import Resampler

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

# --- the beat tracker's numbers (docs/features.md, "Beat"; ODF frame units: 10 ms) ---------------
BEAT_ODF_HOP_SAMPLES = PC_HOP_SAMPLES  # 441 samples per ODF frame (one per pulse-clarity envelope frame), 10 ms
BEAT_ODF_RATE_HZ = SAMPLE_RATE / BEAT_ODF_HOP_SAMPLES  # 100 ODF values per second
BEAT_N_ODF_BANDS = 3  # raw signal, low band, high band
BEAT_ODF_FRAME_SAMPLES = 2 * BEAT_ODF_HOP_SAMPLES  # 882 samples (20 ms) of energy per ODF value: a 50-100 Hz
# tone's energy ripples by < 10 % in it (in 10 ms it swings by half, and the ripple reads as onsets)
BEAT_ODF_FLOOR_MS = 1e-8  # mean square floor (-80 dBFS) under the log: silence and tiny noise do not flicker
BEAT_ODF_MEAN_TAU_S = 1.0  # s, running mean removed before the autocorrelation
BEAT_ODF_THRESH = 0.2  # log units (0.9 dB): rises below this are the noise floor's flicker, not onsets
BEAT_ODF_WEIGHTS = (1.0, 1.0, 0.5)  # raw, low band, high band: hi-hats often subdivide the beat

BEAT_MIN_BPM, BEAT_MAX_BPM = 50.0, 200.0
BEAT_MIN_PERIOD = BEAT_ODF_RATE_HZ * 60.0 / BEAT_MAX_BPM  # 30 ODF frames
BEAT_MAX_PERIOD = BEAT_ODF_RATE_HZ * 60.0 / BEAT_MIN_BPM  # 120 ODF frames
BEAT_PERIOD_STEP = 0.25  # ODF frames between candidate periods
BEAT_N_PERIODS = int(round((BEAT_MAX_PERIOD - BEAT_MIN_PERIOD) / BEAT_PERIOD_STEP)) + 1  # 361 candidates
BEAT_COMB_MULTIPLES = 10  # multiples of a period the comb reads (those under BEAT_COMB_MAX_LAG)
BEAT_COMB_MAX_LAG = 300  # ODF frames (3 s): longest lag the comb reads
BEAT_ACF_LAGS = BEAT_COMB_MAX_LAG + 2  # lags 0..301 (the smoothing reads one past the comb's last)
BEAT_ACF_TAU_S = 2.5  # s, forgetting time constant of the autocorrelation
BEAT_PRIOR_PER_OCTAVE = 1.25  # tempo prior: x1.25 for each doubling of the tempo
BEAT_CONTINUITY_BONUS = 0.25  # comb score bonus for periods within BEAT_CONTINUITY_WIDTH of the current one
BEAT_CONTINUITY_WIDTH = 0.04  # relative period distance (Gaussian sigma) of the bonus
BEAT_PHASE_WINDOW = 300  # ODF frames (3 s) of the circular mean
BEAT_PHASE_TAU_S = 1.5  # s, weight decay of the circular mean
BEAT_ACT_FLOOR = 2.0  # ODF units: a weighted ODF sum this small counts as no onset activity
BEAT_ACF_FLOOR = 1.0  # ODF units^2: a zero-lag energy this small counts as no periodicity
BEAT_CONC_LO, BEAT_CONC_HI = 0.15, 0.45  # phase concentration mapped linearly onto confidence 0..1
BEAT_PER_LO, BEAT_PER_HI = 0.1, 0.5  # periodicity mapped linearly onto confidence 0..1
BEAT_ODF_RING = 512  # >= BEAT_PHASE_WINDOW and BEAT_ACF_LAGS, power of two

# beat float state, bf[...]: previous log energies per band, running ODF mean, tracked period (ODF
# frames), and the newest output's phase (rad), tempo (BPM), confidence, concentration, periodicity
BF_PREV_LOG = 0  # .. +BEAT_N_ODF_BANDS
BF_MEAN = 3
BF_PERIOD = 4
BF_PHASE, BF_BPM, BF_CONF, BF_CONC, BF_PERIODICITY = 5, 6, 7, 8, 9
N_BF = 10
# ring arrays, br[row, pos]: ODF, mean-removed ODF
BR_ODF, BR_CENTRED = 0, 1
# beat int state, bi[...]: ODF frames done
BI_FRAMES = 0
N_BI = 1

BEAT_ACF_DECAY = math.exp(-1.0 / (BEAT_ACF_TAU_S * BEAT_ODF_RATE_HZ))
BEAT_MEAN_DECAY = math.exp(-1.0 / (BEAT_ODF_MEAN_TAU_S * BEAT_ODF_RATE_HZ))
BEAT_PHASE_DECAY = math.exp(-1.0 / (BEAT_PHASE_TAU_S * BEAT_ODF_RATE_HZ))
BEAT_DEFAULT_PERIOD = BEAT_ODF_RATE_HZ * 0.5  # 120 BPM before any evidence

# Columns of the kernel's output rows. The first three are the model features, in FEATURE_NAMES order.
COL_PC, COL_LOW, COL_HIGH, COL_MAX_RAW, COL_ENT_RAW, COL_GATE, COL_ENTROPY = range(7)
# beat columns (filled only by a beat stream): confidence-scaled sin/cos of the phase, phase (rad),
# tempo (BPM), confidence (0..1)
COL_BEAT_SIN, COL_BEAT_COS, COL_BEAT_PHASE, COL_BEAT_BPM, COL_BEAT_CONF = range(7, 12)
N_COLS = 12
BEAT_COLS = np.array([COL_PC, COL_LOW, COL_HIGH, COL_BEAT_SIN, COL_BEAT_COS])

_NEED_FFT, _DONE = 1, 0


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
def advance(x, p, istate, fstate, raw_ring, band_ring, zi, sos, hann, hamm, rho, o_ring, p_ring, f_ring,
            fft_in, y_work, p_work, r_work, out, bf, bi, br, acf, prior, bwork):
    """The per-sample event loop of §4.2, from x[p]. Runs until x is used up or a flux frame needs its FFT.

    istate int64: [n, i_pc, i_fx, j, o_pos, f_pos, n_out_this_push]; fstate float64: [P_prev, power_norm].
    bf, bi, br, acf, prior, bwork: the beat tracker's state (engine/beat.py), empty arrays for no beat:
    an ODF frame at each PC frame, the beat columns at each output.
    Events at one sample are handled in the order PC frame, flux frame, output, so an output includes
    frames that end exactly at it. Returns (p, status): status 1 = fft_in holds a flux frame to finish
    with flux_update before calling again, 0 = x consumed.
    """
    raw_mask = raw_ring.shape[0] - 1
    band_mask = band_ring.shape[1] - 1
    n_bands = band_ring.shape[0]
    w_pc = o_ring.shape[0]
    w_fx = f_ring.shape[1]
    length = x.shape[0]
    while True:
        n = istate[0]
        # PC frame ending at n
        if n == PC_HOP_SAMPLES * (istate[1] + 1):
            istate[1] += 1
            power = frame_power(raw_ring, n, raw_mask, hann, PC_FFT)
            pos = istate[4]
            o_ring[pos] = power - fstate[0]
            p_ring[pos] = power
            fstate[0] = power
            istate[4] = (pos + 1) % w_pc
            if bf.shape[0] > 0:
                beat_odf_frame(raw_ring, band_ring, n, bf, bi, br, acf)
        # flux frame ending at n: hand the windowed frames to the caller's FFT
        if n == (FLUX_HOP_NUM * (istate[2] + 1)) // FLUX_HOP_DEN:
            window_band_frames(band_ring, n, hamm, fft_in)
            return p, 1
        # output boundary
        if n == HOP_SAMPLES * (istate[3] + 1):
            istate[3] += 1
            row = out[istate[6]]
            pos = istate[4]
            for i in range(w_pc):
                y_work[i] = o_ring[(pos + i) % w_pc]
                p_work[i] = p_ring[(pos + i) % w_pc]
            pulse_clarity(y_work, p_work, rho, r_work, fstate[1], row)
            fpos = istate[5]
            for b in range(n_bands):
                acc = 0.0
                for i in range(w_fx):
                    acc += f_ring[b, (fpos + i) % w_fx]
                row[1 + b] = acc / w_fx
            if bf.shape[0] > 0:
                beat_tempo(acf, prior, bf, bwork)
                beat_phase(br, bi, bf, n / BEAT_ODF_HOP_SAMPLES)
                conf = bf[BF_CONF]
                row[COL_BEAT_SIN] = conf * math.sin(bf[BF_PHASE])
                row[COL_BEAT_COS] = conf * math.cos(bf[BF_PHASE])
                row[COL_BEAT_PHASE] = bf[BF_PHASE]
                row[COL_BEAT_BPM] = bf[BF_BPM]
                row[COL_BEAT_CONF] = conf
            istate[6] += 1
        if p >= length:
            return p, 0
        nxt = min(PC_HOP_SAMPLES * (istate[1] + 1), (FLUX_HOP_NUM * (istate[2] + 1)) // FLUX_HOP_DEN,
                  HOP_SAMPLES * (istate[3] + 1))
        take = min(nxt - n, length - p)
        for q in range(take):
            v = x[p + q]
            raw_ring[(n + q) & raw_mask] = v
            for b in range(n_bands):
                u = v
                for s in range(sos.shape[1]):
                    yv = sos[b, s, 0] * u + zi[b, s, 0]
                    zi[b, s, 0] = sos[b, s, 1] * u - sos[b, s, 4] * yv + zi[b, s, 1]
                    zi[b, s, 1] = sos[b, s, 2] * u - sos[b, s, 5] * yv
                    u = yv
                band_ring[b, (n + q) & band_mask] = u
        istate[0] = n + take
        p += take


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


# --- beat tracker kernels (called from advance; state made by beat_state) -------------------------
def beat_period_prior() -> np.ndarray:
    """(BEAT_N_PERIODS,) float64 prior weight of each candidate period: (tempo / 200 BPM)^log2(1.25), max 1."""
    periods = BEAT_MIN_PERIOD + BEAT_PERIOD_STEP * np.arange(BEAT_N_PERIODS)
    return (BEAT_MIN_PERIOD / periods) ** math.log2(BEAT_PRIOR_PER_OCTAVE)


def beat_state() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fresh tracker state: bf (N_BF,), bi (N_BI,) int64, br (2, BEAT_ODF_RING), acf (BEAT_ACF_LAGS,),
    work (BEAT_N_PERIODS + BEAT_ACF_LAGS,) scratch."""
    bf = np.zeros(N_BF)
    bi = np.zeros(N_BI, dtype=np.int64)
    br = np.zeros((2, BEAT_ODF_RING))
    acf = np.zeros(BEAT_ACF_LAGS)
    work = np.zeros(BEAT_N_PERIODS + BEAT_ACF_LAGS)
    beat_reset(bf, bi, br, acf, work)
    return bf, bi, br, acf, work


def beat_reset(bf, bi, br, acf, work) -> None:
    """The tracker back to silence before the start: no onsets, 120 BPM, confidence 0."""
    for a in (bf, bi, br, acf, work):
        a[...] = 0
    bf[BF_PREV_LOG : BF_PREV_LOG + BEAT_N_ODF_BANDS] = math.log(BEAT_ODF_FLOOR_MS)
    bf[BF_PERIOD] = BEAT_DEFAULT_PERIOD


@njit(cache=True)
def band_log_energy(ring, end, mask, length):
    """log(mean over q < length of ring[(end - length + q) & mask]^2, plus BEAT_ODF_FLOOR_MS)."""
    acc = 0.0
    start = end - length
    for q in range(length):
        v = ring[(start + q) & mask]
        acc += v * v
    return math.log(acc / length + BEAT_ODF_FLOOR_MS)


@njit(cache=True)
def beat_odf_frame(raw_ring, band_ring, end, bf, bi, br, acf):
    """One ODF frame ending at sample `end`: rectified log-energy rises summed over the bands, pushed
    into the rings, and the forgetting autocorrelation acf (BEAT_ACF_LAGS,) updated with it."""
    raw_mask = raw_ring.shape[0] - 1
    band_mask = band_ring.shape[1] - 1
    odf = 0.0
    for b in range(BEAT_N_ODF_BANDS):
        if b == 0:
            c = band_log_energy(raw_ring, end, raw_mask, BEAT_ODF_FRAME_SAMPLES)
        else:
            c = band_log_energy(band_ring[b - 1], end, band_mask, BEAT_ODF_FRAME_SAMPLES)
        rise = c - bf[BF_PREV_LOG + b] - BEAT_ODF_THRESH
        bf[BF_PREV_LOG + b] = c
        if rise > 0.0:
            odf += BEAT_ODF_WEIGHTS[b] * rise
    mean = BEAT_MEAN_DECAY * bf[BF_MEAN] + (1.0 - BEAT_MEAN_DECAY) * odf
    bf[BF_MEAN] = mean
    mask = br.shape[1] - 1
    i = bi[BI_FRAMES]
    pos = i & mask
    br[BR_ODF, pos] = odf
    centred = odf - mean
    br[BR_CENTRED, pos] = centred
    for k in range(BEAT_ACF_LAGS):
        acf[k] = BEAT_ACF_DECAY * acf[k] + centred * br[BR_CENTRED, (i - k) & mask]
    bi[BI_FRAMES] = i + 1


@njit(cache=True)
def beat_tempo(acf, prior, bf, work):
    """Tracked period (ODF frames) from the comb over the autocorrelation; writes bf[BF_PERIOD] and the
    periodicity (best comb mean / zero-lag energy) into bf[BF_PERIODICITY]. work: scratch (BEAT_N_PERIODS + BEAT_ACF_LAGS,)."""
    smooth = work[BEAT_N_PERIODS:]
    n_lags = acf.shape[0]
    smooth[0] = acf[0]
    for k in range(1, n_lags - 1):
        smooth[k] = 0.25 * acf[k - 1] + 0.5 * acf[k] + 0.25 * acf[k + 1]
    smooth[n_lags - 1] = acf[n_lags - 1]
    prev = bf[BF_PERIOD]
    best = -np.inf
    best_c = 0
    best_mean = 0.0
    for c in range(BEAT_N_PERIODS):
        period = BEAT_MIN_PERIOD + BEAT_PERIOD_STEP * c
        s = 0.0
        cnt = 0
        for m in range(1, BEAT_COMB_MULTIPLES + 1):
            lag = m * period
            if lag > BEAT_COMB_MAX_LAG:
                break
            k0 = int(lag)
            f = lag - k0
            s += (1.0 - f) * smooth[k0] + f * smooth[k0 + 1]
            cnt += 1
        mean = s / cnt
        d = math.log(period / prev) / BEAT_CONTINUITY_WIDTH
        score = mean * prior[c] * (1.0 + BEAT_CONTINUITY_BONUS * math.exp(-0.5 * d * d))
        work[c] = score
        if score > best:
            best = score
            best_c = c
            best_mean = mean
    # parabolic refinement between the neighbouring candidates
    shift = 0.0
    if 0 < best_c < BEAT_N_PERIODS - 1:
        a, b, c2 = work[best_c - 1], work[best_c], work[best_c + 1]
        den = a - 2.0 * b + c2
        if den < 0.0:
            shift = min(max(0.5 * (a - c2) / den, -0.5), 0.5)
    if best_mean > 0.0:
        period = BEAT_MIN_PERIOD + BEAT_PERIOD_STEP * (best_c + shift)
        bf[BF_PERIOD] = period
    bf[BF_PERIODICITY] = max(best_mean, 0.0) / (acf[0] + BEAT_ACF_FLOOR)


@njit(cache=True)
def beat_phase(br, bi, bf, t_out):
    """Beat phase at time t_out (ODF frame units, frame i ends at i) from the ODF's circular mean over
    the last BEAT_PHASE_WINDOW frames at the tracked period; writes phase, concentration, confidence, tempo."""
    period = bf[BF_PERIOD]
    mask = br.shape[1] - 1
    i = bi[BI_FRAMES] - 1  # newest frame
    w_step = 2.0 * math.pi / period
    cr, ci = 1.0, 0.0  # exp(i w k), rotated step by step
    sr, si = math.cos(w_step), math.sin(w_step)
    zr, zi = 0.0, 0.0
    total = 0.0
    g = 1.0
    n = min(BEAT_PHASE_WINDOW, i + 1)
    for k in range(n):
        v = g * br[BR_ODF, (i - k) & mask]
        zr += v * cr
        zi += v * ci
        total += v
        cr, ci = cr * sr - ci * si, cr * si + ci * sr
        g *= BEAT_PHASE_DECAY
    conc = math.sqrt(zr * zr + zi * zi) / (total + BEAT_ACT_FLOOR)
    # arg z = 2 pi (frames since the last onset frame) / period; an onset in frame i lies at i - 0.5
    phi = math.atan2(zi, zr) + w_step * (t_out - (i + 1) + 0.5)
    phi = phi % (2.0 * math.pi)
    conf_c = min(max((conc - BEAT_CONC_LO) / (BEAT_CONC_HI - BEAT_CONC_LO), 0.0), 1.0)
    conf_p = min(max((bf[BF_PERIODICITY] - BEAT_PER_LO) / (BEAT_PER_HI - BEAT_PER_LO), 0.0), 1.0)
    bf[BF_PHASE] = phi
    bf[BF_CONC] = conc
    bf[BF_CONF] = conf_c * conf_p
    bf[BF_BPM] = 60.0 * BEAT_ODF_RATE_HZ / period


# --- input conversion -------------------------------------------------------------------------------
def _to_mono_float(block, channels=None) -> np.ndarray:
    """(n,) or (n, C) int/float -> (n,) float64, ints scaled to [-1, 1], channels averaged."""
    a = np.asarray(block)
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"audio must be an int or float array, got dtype {a.dtype}")
    if a.ndim == 2:
        if channels is not None and a.shape[1] != channels:
            raise ValueError(f"expected {channels} channels, got a block of shape {a.shape}")
    elif a.ndim != 1:
        raise ValueError(f"audio must be (N,) or (N, C), got shape {a.shape}")
    if np.issubdtype(a.dtype, np.integer):
        info = np.iinfo(a.dtype)
        half = float(2 ** (info.bits - 1))
        offset = half if info.min == 0 else 0.0
        a = (a.astype(np.float64) - offset) / half
    else:
        a = a.astype(np.float64, copy=False)
    if a.ndim == 2:
        a = a.mean(axis=1) if a.shape[1] != 1 else a[:, 0]
    return np.ascontiguousarray(a)


# --- the public objects -----------------------------------------------------------------------------
class FeatureStream:
    """Incremental features: push audio blocks of any length, get the outputs completed so far.

    FeatureStream(sample_rate=44100, channels=None). `push(block)` takes (n,) or (n, C) int/float
    audio at `sample_rate` and returns (n_new, 3) float64 rows [pulse_clarity, flux_low, flux_high],
    equal bitwise to the matching rows of `extract` on the concatenated input. Non-finite samples
    become 0 (counted in `.bad_samples`) and values are clipped to [-1, 1], identically in `extract`.
    """

    def __init__(self, sample_rate: int = SAMPLE_RATE, channels: int | None = None, beat: bool = False,
                 names=None):
        self.sample_rate = int(sample_rate)
        self.channels = channels
        # names (a model's feature list) picks the columns push returns, in that order, and switches the
        # beat on when it asks for a beat feature; None: the 3 features, or the 5 with beat=True
        self._cols = None
        if names is not None:
            beat, self._cols = feature_columns(names)
            self._names = tuple(names)
        self.beat = bool(beat)
        if names is None:
            self._names = ALL_FEATURE_NAMES if self.beat else FEATURE_NAMES
        # the beat tracker's state (bf, bi, br, acf, work); empty arrays (same types) switch it off in advance
        if self.beat:
            self._beat = beat_state()
            self._beat_prior = beat_period_prior()
        else:
            self._beat = (np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((2, 0)), np.zeros(0), np.zeros(0))
            self._beat_prior = np.zeros(0)
        self._resampler = Resampler(self.sample_rate, SAMPLE_RATE)
        self._sos = np.ascontiguousarray(np.stack([band_sos(b) for b in FLUX_BANDS_HZ]))  # (bands, 2, 6)
        self._hann = matlab_hanning(PC_FRAME_SAMPLES)
        self._hamm = matlab_hamming(FLUX_FRAME_SAMPLES)
        self._rho = resonance_curve()
        self._raw_ring = np.zeros(RAW_RING)
        self._band_ring = np.zeros((N_BANDS, BAND_RING))
        self._zi = np.zeros((N_BANDS, self._sos.shape[1], 2))
        self._o_ring = np.zeros(PC_WINDOW_FRAMES)
        self._p_ring = np.zeros(PC_WINDOW_FRAMES)
        self._f_ring = np.zeros((N_BANDS, FLUX_WINDOW_FRAMES))
        self._m_prev = np.zeros((N_BANDS, FLUX_BINS))
        self._fft_in = np.zeros((N_BANDS, FLUX_FFT))
        self._spec = np.zeros((N_BANDS, FLUX_BINS), dtype=np.complex128)
        self._y_work = np.zeros(PC_WINDOW_FRAMES)
        self._p_work = np.zeros(PC_WINDOW_FRAMES)
        self._r_work = np.zeros(PC_N_LAGS)
        self._istate = np.zeros(7, dtype=np.int64)
        self._fstate = np.zeros(2)
        self._out1 = np.empty((2, N_COLS))
        self._clean = np.empty(4 * HOP_SAMPLES)  # sanitised copy of a typical block, reused  # reused for pushes that can complete at most 2 outputs
        self.reset()

    def reset(self) -> None:
        """Back to the start: silence before the next sample, no outputs yet."""
        for a in (self._raw_ring, self._band_ring, self._zi, self._o_ring, self._p_ring, self._f_ring,
                  self._m_prev, self._istate):
            a[...] = 0
        self._fstate[0] = 0.0
        self._fstate[1] = PC_FFT / 2 * float(np.sum(self._hann**2))
        self._resampler.reset()
        if self.beat:
            beat_reset(*self._beat)
        self.bad_samples = 0

    @property
    def n_outputs(self) -> int:
        """Outputs produced since the start (or the last reset)."""
        return int(self._istate[3])

    @property
    def n_samples(self) -> int:
        """Samples consumed at 44.1 kHz (after resampling)."""
        return int(self._istate[0])

    def _push_rows(self, block) -> np.ndarray:
        if type(block) is np.ndarray and block.dtype == np.float64 and block.ndim == 1:
            x = block  # the live engine's usual block: skip the conversion
        else:
            x = _to_mono_float(block, self.channels)
        clean = self._clean[: x.shape[0]] if x.shape[0] <= self._clean.shape[0] else np.empty(x.shape[0])
        self.bad_samples += sanitize(x, clean)
        if not self._resampler.identity:
            clean = self._resampler.process(clean)
        x = clean
        n_max = (int(self._istate[0]) + x.shape[0]) // HOP_SAMPLES - int(self._istate[3])
        out = self._out1 if n_max <= self._out1.shape[0] else np.empty((n_max, N_COLS))
        ist = self._istate
        ist[6] = 0
        p = 0
        bf, bi, br, acf, bwork = self._beat
        while True:
            p, status = advance(x, p, ist, self._fstate, self._raw_ring, self._band_ring, self._zi, self._sos,
                                self._hann, self._hamm, self._rho, self._o_ring, self._p_ring, self._f_ring,
                                self._fft_in, self._y_work, self._p_work, self._r_work, out,
                                bf, bi, br, acf, self._beat_prior, bwork)
            if status == _DONE:
                break
            np.fft.rfft(self._fft_in, axis=1, out=self._spec)
            flux_update(self._spec, self._m_prev, self._f_ring, ist)
        return out[: int(ist[6])]

    @property
    def names(self) -> tuple[str, ...]:
        """The columns push returns: FEATURE_NAMES, then BEAT_FEATURE_NAMES for a beat stream, or `names`."""
        return self._names

    @property
    def n_features(self) -> int:
        return len(self.names)

    @property
    def beat_now(self) -> tuple[float, float, float] | None:
        """(tempo BPM, phase rad, confidence 0..1) at the newest output of a beat stream, else None."""
        if not self.beat:
            return None
        bf = self._beat[0]
        return float(bf[BF_BPM]), float(bf[BF_PHASE]), float(bf[BF_CONF])

    def push(self, block) -> np.ndarray:
        """block (n,) or (n, C) -> (n_new, 3) float64 [pulse_clarity, flux_low, flux_high], or (n_new, 5)
        with beat_sin, beat_cos for a beat stream."""
        rows = self._push_rows(block)
        if self._cols is not None:
            return rows[:, self._cols]
        return rows[:, BEAT_COLS] if self.beat else rows[:, :3].copy()

    def push_all(self, block) -> dict[str, np.ndarray]:
        """Like push, but every field of §3.3 for the new outputs (each (n_new,)), as extract_all."""
        j_end = self.n_outputs
        rows = self._push_rows(block).copy()
        return _fields(rows, np.arange(j_end + 1, j_end + 1 + rows.shape[0]), self.beat)


def _fields(rows: np.ndarray, j: np.ndarray, beat: bool = False) -> dict[str, np.ndarray]:
    out = {
        "t": j / FPS,
        "pc_max_raw": rows[:, COL_MAX_RAW].copy(),
        "pc_ent_raw": rows[:, COL_ENT_RAW].copy(),
        "pc_gate": rows[:, COL_GATE] > 0.5,
        "pc": rows[:, COL_PC].copy(),
        "pc_entropy": rows[:, COL_ENTROPY].copy(),
        "sbf_low": rows[:, COL_LOW].copy(),
        "sbf_high": rows[:, COL_HIGH].copy(),
        "valid": j >= VALID_FROM_J,
    }
    if beat:
        out.update({
            "beat_sin": rows[:, COL_BEAT_SIN].copy(),
            "beat_cos": rows[:, COL_BEAT_COS].copy(),
            "beat_phase": rows[:, COL_BEAT_PHASE].copy(),
            "beat_bpm": rows[:, COL_BEAT_BPM].copy(),
            "beat_confidence": rows[:, COL_BEAT_CONF].copy(),
        })
    return out


def feature_columns(names) -> tuple[bool, np.ndarray]:
    """A model's feature list -> (beat needed, (F,) columns of the stream's rows that give them in order).

    Raises ValueError naming the features this engine does not compute.
    """
    names = list(names)
    unknown = [n for n in names if n not in ALL_FEATURE_NAMES]
    if unknown or not names:
        raise ValueError(f"unknown feature(s) {', '.join(map(repr, unknown)) or '(none listed)'}; "
                         f"this engine computes {', '.join(ALL_FEATURE_NAMES)}")
    col_of = dict(zip(ALL_FEATURE_NAMES, BEAT_COLS.tolist()))
    return any(n in BEAT_FEATURE_NAMES for n in names), np.array([col_of[n] for n in names], dtype=np.int64)


def extract(audio, sample_rate: int, beat: bool = False, names=None) -> np.ndarray:
    """audio (N,) or (N, C) int/float at sample_rate -> (J, 3) float64 [pulse_clarity, flux_low, flux_high],
    or (J, 5) with beat_sin, beat_cos when beat=True, or (J, len(names)) for a model's feature list.

    J = floor(N_44k / 1470), N_44k the length after resampling to 44.1 kHz (N itself at 44.1 kHz).
    Row j-1 is output j at t = j/30 s, computed from the audio before that instant.
    """
    return FeatureStream(sample_rate, beat=beat, names=names).push(audio)


def extract_all(audio, sample_rate: int, beat: bool = False) -> dict[str, np.ndarray]:
    """Every field of §3.3, each (J,): t (s), pc_max_raw, pc_ent_raw, pc_gate (bool), pc, pc_entropy,
    sbf_low, sbf_high, valid (bool); with beat=True also beat_sin, beat_cos, beat_phase (rad, 0 on a
    beat), beat_bpm (the tracked tempo), beat_confidence (0..1)."""
    return FeatureStream(sample_rate, beat=beat).push_all(audio)


def align_to_frames(features: np.ndarray, n_frames: int) -> np.ndarray:
    """features (J, F) from extract -> (n_frames, F): row t is what the engine has at motion frame t.

    Frame t (time t/30 s) sees output t (which ends at t/30 s) only after it is computed, so row t is
    features[t - 1] for t >= 1, the silence vector (zeros) for t = 0, and the last row past the end.
    """
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2:
        raise ValueError(f"features must be (J, F), got shape {f.shape}")
    n_frames = int(n_frames)
    out = np.zeros((max(n_frames, 0), f.shape[1]))
    if n_frames <= 1 or f.shape[0] == 0:
        return out
    idx = np.minimum(np.arange(n_frames - 1), f.shape[0] - 1)
    out[1:] = f[idx]
    return out


def warm_up() -> None:
    """Compile or load from cache every kernel the live path uses (44.1 kHz and resampled input)."""
    rng = np.random.default_rng(0)
    block = rng.uniform(-0.1, 0.1, HOP_SAMPLES + 1)
    FeatureStream(SAMPLE_RATE).push(block)
    FeatureStream(48_000).push(block)
    FeatureStream(SAMPLE_RATE, beat=True).push(block)
