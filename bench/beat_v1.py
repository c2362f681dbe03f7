"""The project's previous beat tracker (engine/features.py up to 5ba868f), kept as a peer for the bench:
an onset function of 20 ms log-energy rises of the raw signal and the two flux bands, its forgetting
autocorrelation read through a comb (tempo), and its circular mean at the tracked period (phase).
docs/features.md ("Beat", the table) compares it with the current tracker, aubio and librosa.

`track_v1(x, sr) -> dict` of t, beat_phase, beat_bpm, beat_confidence per 1/30 s output, as
engine.features.extract_all gives them; x is resampled to 44.1 kHz first.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from engine.contract import HOP_SAMPLES, SAMPLE_RATE
from engine.features.paper import FLUX_BANDS_HZ, PC_HOP_SAMPLES, band_sos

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




def track_v1(x: np.ndarray, sr: int) -> dict[str, np.ndarray]:
    """x (N,) float at sr -> per output j = 1..J (t = j/30 s): t, beat_phase (rad), beat_bpm, beat_confidence."""
    import scipy.signal
    if sr != SAMPLE_RATE:
        g = math.gcd(SAMPLE_RATE, sr)
        x = scipy.signal.resample_poly(x, SAMPLE_RATE // g, sr // g)
    x = np.clip(np.nan_to_num(np.asarray(x, np.float64)), -1.0, 1.0)
    bands = np.stack([scipy.signal.sosfilt(band_sos(b), x) for b in FLUX_BANDS_HZ])
    n_odf = len(x) // BEAT_ODF_HOP_SAMPLES
    size = 1 << int(len(x) + BEAT_ODF_FRAME_SAMPLES + 1).bit_length()
    raw_ring = np.zeros(size)
    raw_ring[: len(x)] = x
    band_ring = np.zeros((2, size))
    band_ring[:, : len(x)] = bands
    bf, bi, br, acf, work = beat_state()
    prior = beat_period_prior()
    n_out = len(x) // HOP_SAMPLES
    out = {k: np.zeros(n_out) for k in ("t", "beat_phase", "beat_bpm", "beat_confidence")}
    i = 1
    for j in range(1, n_out + 1):
        end = HOP_SAMPLES * j
        while PC_HOP_SAMPLES * i <= end and i <= n_odf:
            beat_odf_frame(raw_ring, band_ring, PC_HOP_SAMPLES * i, bf, bi, br, acf)
            i += 1
        beat_tempo(acf, prior, bf, work)
        beat_phase(br, bi, bf, end / BEAT_ODF_HOP_SAMPLES)
        out["t"][j - 1] = j * HOP_SAMPLES / SAMPLE_RATE
        out["beat_phase"][j - 1] = bf[BF_PHASE]
        out["beat_bpm"][j - 1] = bf[BF_BPM]
        out["beat_confidence"][j - 1] = bf[BF_CONF]
    return out
