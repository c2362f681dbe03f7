"""The causal beat tracker: an onset function of log-filtered spectral flux, forward-filtered through a
beat-pointer hidden Markov model (docs/features.md, "Beat").

Why this design: a forward filter over (beat period, position in the beat) is causal by construction,
follows tempo changes through its transitions, and its posterior says how sure it is of the phase, so
the confidence the model hears is a probability, not a hand-tuned score. The onset function is the one
that holds on recordings with many instruments (Böck, Krebs, Schedl 2012: log-filtered spectral flux),
not a few energy bands.

Units: ODF frames of BEAT_HOP_SAMPLES = 441 samples (10 ms, 100 Hz); ODF frame i ends at sample 441 i
(the pulse-clarity envelope grid of docs/features.md §3.1). The whole tracker runs inside the feature
stream's per-sample event loop (engine/features/stream.py): one `odf_frame` call per ODF frame, one
`beat_output` per 30 Hz output, the same numba code for batch and stream, so the two are bitwise equal.

State and tables live in one tuple of arrays, `Tracker` (made by `make_tracker`), handed to the kernels.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from engine.contract import SAMPLE_RATE

# --- the onset detection function (ODF) ------------------------------------------------------------
BEAT_HOP_SAMPLES = 441  # samples per ODF frame, 10 ms
BEAT_RATE_HZ = SAMPLE_RATE / BEAT_HOP_SAMPLES  # 100 ODF frames per second
ODF_FRAME_SAMPLES = 1024  # 23 ms Hann frame: a kick's attack is still sharp, the FFT is cheap
ODF_HALF = ODF_FRAME_SAMPLES // 2  # the real FFT runs as a complex FFT of half the length
ODF_BINS = ODF_HALF + 1  # 513 magnitude bins, 43 Hz apart
ODF_FMIN_HZ, ODF_FMAX_HZ = 40.0, 16_000.0  # filterbank range: kick fundamentals to cymbal air
ODF_BANDS_PER_OCTAVE = 4  # log-spaced triangles; narrower than a bin at the bottom: merged
ODF_BASS_HZ = 250.0  # kick and bass: the band that most often marks the beat...
ODF_BASS_GAIN = 1.0  # ...counts this much more
ODF_LOG_MUL = 1.0  # log(1 + mul * band magnitude), madmom's LogarithmicFilteredSpectrogram scale
ODF_DIFF_FRAMES = 2  # flux against the frame 20 ms before: soft attacks spread over two frames
ODF_RING = 512  # ODF history (frames), power of two

# --- the observation: the ODF standardised by its recent statistics ---------------------------------
OBS_TAU_S = 4.0  # s, time constant of the running mean and variance of the ODF
OBS_STD_FLOOR = 0.02  # ODF units: silence and near-silence standardise to 0 (no evidence either way)
OBS_BETA = 0.45  # log-likelihood ratio of a beat state per standard deviation of the ODF
OBS_Z_MIN, OBS_Z_MAX = -1.5, 5.0  # z clipped: one huge hit cannot decide the phase alone
OBS_Z_ONSET = 0.75  # a beat state is favoured above this z and penalised below: a beat expects an onset
BEAT_REGION_FRAMES = 3  # positions 0..2 after a beat are "on the beat", whatever the tempo, so a slow
# tempo's beat costs no more frames of evidence than a fast one's

# --- the beat-pointer model ---------------------------------------------------------------------------
BEAT_MIN_BPM, BEAT_MAX_BPM = 50.0, 200.0
BEAT_MIN_PERIOD = int(round(BEAT_RATE_HZ * 60.0 / BEAT_MAX_BPM))  # 30 frames
BEAT_MAX_PERIOD = int(round(BEAT_RATE_HZ * 60.0 / BEAT_MIN_BPM))  # 120 frames
TEMPO_LAMBDA = 100.0  # tempo change at a beat: exp(-lambda |P'/P - 1|) (madmom's transition lambda)
TEMPO_PRIOR_BPM = 115.0  # centre of the log-normal tempo prior (where people tap most often)
TEMPO_PRIOR_OCTAVES = 2.0  # its standard deviation, in octaves
TEMPO_PRIOR_POWER = 2.0  # its strength per beat at TEMPO_PRIOR_BPM
FORGET_PER_FRAME = 2e-4  # mixed towards the prior each frame (2 % a second): a wrong lock can always be left
PHASE_NEAR_REL = 0.06  # periods this close to the most likely one give the phase
ODF_DELAY_FRAMES = 1.5  # frames from an onset to its flux peak (half the frame, less the attack)

# --- confidence: how likely the phase is right (calibrated on the corpus, docs/features.md) ----------
EVIDENCE_TAU_S = 2.0  # s, running mean of the beat model's log-evidence over no beat, per frame
EVIDENCE_MIN = 1e-3  # nats/frame: less is no beat, confidence 0 (silence, DC, steady tones)
ACTIVE_TAU_S = 0.5  # s, a fast running mean of the ODF: when the music stops, so does the beat...
ACTIVE_FLOOR = 0.05  # ...as confidence x mean / (mean + this), ODF units (music reads 0.5-5)
CONF_EVIDENCE_W = 35.12  # logistic weights (bench/beat_calibrate.py on the tune split): evidence (nats/frame),
CONF_CONC_W = 0.332  # the logit of the phase concentration, and a bias
CONF_TEMPO_W = 0.314  # the logit of the mass near the most likely tempo
CONF_BIAS = -1.541

# float scalars bf[...]: running ODF mean and variance, evidence, newest outputs
BF_MEAN, BF_VAR, BF_EVIDENCE, BF_PHASE, BF_BPM, BF_CONF, BF_CONC, BF_SUM, BF_ACTIVE, BF_TEMPO_CONC = range(10)
N_BF = 10
# int scalars bi[...]: ODF frames done, frames since the posterior was last renormalised
BI_FRAMES, BI_PENDING = 0, 1
N_BI = 2
TRANS_FLOOR = 1e-6  # transitions below this are dropped (lambda 100: tempo ratios beyond ~14 %)


class Tracker(NamedTuple):
    """The tracker's tables (fixed) and state (reset by `tracker_reset`). Shapes in the comments."""
    window: np.ndarray  # (ODF_FRAME_SAMPLES,) periodic Hann
    bitrev: np.ndarray  # (ODF_HALF,) int64 bit-reversed indices of the complex FFT
    tw_re: np.ndarray  # (ODF_HALF // 2,) twiddles of the complex FFT
    tw_im: np.ndarray
    sp_re: np.ndarray  # (ODF_BINS,) twiddles of the real-FFT split
    sp_im: np.ndarray
    fb_start: np.ndarray  # (B + 1,) int64 CSR row starts of the filterbank
    fb_bin: np.ndarray  # (nnz,) int64 bins
    fb_w: np.ndarray  # (nnz,) weights (each triangle sums to 1)
    fb_gain: np.ndarray  # (B,) each band's share of the ODF
    periods: np.ndarray  # (T,) int64 beat periods, ODF frames
    offsets: np.ndarray  # (T + 1,) int64 start of each period's positions in the state vector
    trans: np.ndarray  # (T, T) tempo transition at a beat, rows sum to 1 (zero outside the band)
    band_lo: np.ndarray  # (T,) int64: the tempi j that can move to tempo k are band_lo[k] <= j < band_hi[k]
    band_hi: np.ndarray
    rest: np.ndarray  # (T,) the prior's weight of one state of each tempo (tempo prior, uniform position)
    rest_sum: float  # the sum of rest (BEAT_REGION_FRAMES x it: the prior's mass on the beat states)
    fft_re: np.ndarray  # (ODF_HALF,) work
    fft_im: np.ndarray
    logband: np.ndarray  # (ODF_DIFF_FRAMES + 1, B) ring of log band magnitudes
    odf: np.ndarray  # (ODF_RING,) ring of ODF values
    alpha: np.ndarray  # (S,) the posterior over states, up to the factor bf[BF_SUM]; tempo k's position q
    # lives at offsets[k] + (head[k] + q) % periods[k], so advancing every position is one head move
    head: np.ndarray  # (T,) int64
    ends: np.ndarray  # (T,) work
    bf: np.ndarray  # (N_BF,)
    bi: np.ndarray  # (N_BI,) int64


def band_gains(centres_hz: np.ndarray) -> np.ndarray:
    """(B,) weight of each band in the ODF: every octave counts alike (the top octaves hold most bands,
    and hi-hats live there: summed plainly, they set a subdivision as the beat), the bass ODF_BASS_GAIN x."""
    octave = np.floor(np.log2(centres_hz / ODF_FMIN_HZ)).astype(int)
    per_octave = np.bincount(octave)[octave]
    g = 1.0 / per_octave
    g[centres_hz < ODF_BASS_HZ] *= ODF_BASS_GAIN
    return g / g.sum() * len(g)


def _filterbank() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Triangular filters on log-spaced centres, snapped to FFT bins and merged where they coincide."""
    freqs = np.arange(ODF_BINS) * SAMPLE_RATE / ODF_FRAME_SAMPLES
    n_oct = math.log2(ODF_FMAX_HZ / ODF_FMIN_HZ)
    centres = ODF_FMIN_HZ * 2.0 ** (np.arange(int(n_oct * ODF_BANDS_PER_OCTAVE) + 1) / ODF_BANDS_PER_OCTAVE)
    bins = np.unique(np.round(centres / freqs[1]).astype(np.int64))
    bins = bins[(bins > 0) & (bins < ODF_BINS - 1)]
    rows = []
    for lo, mid, hi in zip(bins[:-2], bins[1:-1], bins[2:]):
        w = np.zeros(ODF_BINS)
        w[lo:mid + 1] = np.linspace(0.0, 1.0, mid - lo + 1)
        w[mid:hi + 1] = np.linspace(1.0, 0.0, hi - mid + 1)
        rows.append(w / w.sum())
    centres = bins[1:-1] * freqs[1]
    start, idx, wts = [0], [], []
    for w in rows:
        nz = np.nonzero(w)[0]
        idx.extend(nz.tolist())
        wts.extend(w[nz].tolist())
        start.append(len(idx))
    return np.array(start, np.int64), np.array(idx, np.int64), np.array(wts), band_gains(centres)


def _fft_tables():
    n = ODF_HALF
    bits = n.bit_length() - 1
    bitrev = np.array([int(format(k, f"0{bits}b")[::-1], 2) for k in range(n)], np.int64)
    k = np.arange(n // 2)
    tw = np.exp(-2j * np.pi * k / n)
    ks = np.arange(ODF_BINS)
    sp = np.exp(-2j * np.pi * ks / ODF_FRAME_SAMPLES)
    return bitrev, tw.real.copy(), tw.imag.copy(), sp.real.copy(), sp.imag.copy()


def tempo_prior(periods: np.ndarray) -> np.ndarray:
    """(T,) log-normal weight of each period around TEMPO_PRIOR_BPM, max 1."""
    bpm = 60.0 * BEAT_RATE_HZ / periods
    return np.exp(-0.5 * (np.log2(bpm / TEMPO_PRIOR_BPM) / TEMPO_PRIOR_OCTAVES) ** 2)


@functools.lru_cache(maxsize=1)
def _tables() -> tuple:
    """The tracker's fixed tables, built once per process and shared (read only) by every stream:
    (window, bitrev, tw_re, tw_im, sp_re, sp_im, fb_start, fb_bin, fb_w, fb_gain, periods, offsets,
    trans, band_lo, band_hi, rest, rest_sum), in Tracker's order."""
    periods = np.arange(BEAT_MIN_PERIOD, BEAT_MAX_PERIOD + 1, dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(periods)]).astype(np.int64)
    prior = tempo_prior(periods)
    ratio = periods[None, :] / periods[:, None]
    # the prior is applied at each beat, raised to the period over a reference period: its pull per
    # second is then the same at every tempo (per beat, slow tempi would be favoured)
    ref_period = 60.0 * BEAT_RATE_HZ / TEMPO_PRIOR_BPM
    trans = np.exp(-TEMPO_LAMBDA * np.abs(ratio - 1.0))
    trans /= trans.sum(axis=1, keepdims=True)
    trans[trans < TRANS_FLOOR] = 0.0
    trans /= trans.sum(axis=1, keepdims=True)
    # not renormalised: a beat at an unlikely tempo loses mass, so the prior weighs the octaves
    # against each other (renormalised per row, it would only bend the +-14 % steps)
    trans *= prior[None, :] ** (TEMPO_PRIOR_POWER * periods / ref_period)
    nz = trans > 0.0
    band_lo = np.array([np.nonzero(nz[:, k])[0][0] for k in range(len(periods))], np.int64)
    band_hi = np.array([np.nonzero(nz[:, k])[0][-1] + 1 for k in range(len(periods))], np.int64)
    rest = prior / periods / np.sum(prior)
    rest_sum = sum(rest.tolist())  # summed in order, as a loop would
    fb_start, fb_bin, fb_w, fb_gain = _filterbank()
    bitrev, tw_re, tw_im, sp_re, sp_im = _fft_tables()
    n = np.arange(ODF_FRAME_SAMPLES)
    window = 0.5 - 0.5 * np.cos(2.0 * np.pi * n / ODF_FRAME_SAMPLES)
    return (window, bitrev, tw_re, tw_im, sp_re, sp_im, fb_start, fb_bin, fb_w, fb_gain, periods, offsets,
            trans, band_lo, band_hi, rest, rest_sum)


def make_tracker() -> Tracker:
    """The shared tables and fresh state, reset to silence before the start."""
    tables = _tables()
    periods, offsets, fb_start = tables[10], tables[11], tables[6]
    n_bands = len(fb_start) - 1
    t = Tracker(*tables, np.zeros(ODF_HALF), np.zeros(ODF_HALF), np.zeros((ODF_DIFF_FRAMES + 1, n_bands)),
                np.zeros(ODF_RING), np.zeros(int(offsets[-1])), np.zeros(len(periods), np.int64),
                np.zeros(len(periods)), np.zeros(N_BF), np.zeros(N_BI, np.int64))
    tracker_reset(t)
    return t


def tracker_reset(t: Tracker) -> None:
    """Back to silence before the start: no onsets, the prior over tempo and phase, confidence 0."""
    for a in (t.logband, t.odf, t.bf, t.bi, t.head):
        a[...] = 0
    t.alpha[:] = np.repeat(t.rest, t.periods)
    t.bf[BF_SUM] = 1.0
    t.bf[BF_BPM] = TEMPO_PRIOR_BPM


# --- kernels ---------------------------------------------------------------------------------------
@njit(cache=True)
def _magnitudes(raw_ring, end, t, mag):
    """mag (ODF_BINS,) = |rfft(window * raw[end - 1024 : end])|, by a complex FFT of half the length."""
    mask = raw_ring.shape[0] - 1
    start = end - ODF_FRAME_SAMPLES
    re, im = t.fft_re, t.fft_im
    n = ODF_HALF
    for k in range(n):
        j = t.bitrev[k]
        re[j] = t.window[2 * k] * raw_ring[(start + 2 * k) & mask]
        im[j] = t.window[2 * k + 1] * raw_ring[(start + 2 * k + 1) & mask]
    size = 2
    while size <= n:
        half = size // 2
        step = n // size
        for s in range(0, n, size):
            for k in range(half):
                wr = t.tw_re[k * step]
                wi = t.tw_im[k * step]
                a = s + k
                b = a + half
                xr = re[b] * wr - im[b] * wi
                xi = re[b] * wi + im[b] * wr
                re[b] = re[a] - xr
                im[b] = im[a] - xi
                re[a] += xr
                im[a] += xi
        size *= 2
    for k in range(ODF_BINS):
        a = k % n
        b = (n - k) % n
        zr, zi = re[a], im[a]  # Z[k]
        cr, ci = re[b], -im[b]  # conj(Z[n - k])
        er, ei = 0.5 * (zr + cr), 0.5 * (zi + ci)  # even part
        dr, di = 0.5 * (zr - cr), 0.5 * (zi - ci)
        # odd part = -i * d * e^{-2 pi i k / N}
        pr = dr * t.sp_re[k] - di * t.sp_im[k]
        pi_ = dr * t.sp_im[k] + di * t.sp_re[k]
        xr = er + pi_
        xi = ei - pr
        mag[k] = math.sqrt(xr * xr + xi * xi)


@njit(cache=True)
def odf_value(raw_ring, end, t, mag):
    """The ODF of the frame ending at sample `end`: sum over bands of the rise of log(1 + |X| band mean)
    against ODF_DIFF_FRAMES frames before, half-wave rectified. Pushes the band logs into t.logband."""
    _magnitudes(raw_ring, end, t, mag)
    i = t.bi[BI_FRAMES]
    rows = t.logband.shape[0]
    cur = i % rows
    old = (i + 1) % rows  # ODF_DIFF_FRAMES frames back: the oldest row of the ring
    odf = 0.0
    n_bands = t.fb_start.shape[0] - 1
    for b in range(n_bands):
        e = 0.0
        for q in range(t.fb_start[b], t.fb_start[b + 1]):
            e += t.fb_w[q] * mag[t.fb_bin[q]]
        v = math.log(1.0 + ODF_LOG_MUL * e)
        t.logband[cur, b] = v
        d = v - t.logband[old, b]
        if d > 0.0 and i >= ODF_DIFF_FRAMES:
            odf += t.fb_gain[b] * d
    return odf


@njit(cache=True)
def hmm_step(t, odf):
    """One frame of the forward filter: positions advance (one head move per tempo), a beat's end moves
    to a (new) tempo's start, the ODF weighs the beat states. Updates the evidence. The posterior is
    left unnormalised (its sum in bf[BF_SUM]); `renormalise` mixes in the prior and rescales it."""
    bf = t.bf
    a = math.exp(-1.0 / (OBS_TAU_S * BEAT_RATE_HZ))
    mean = a * bf[BF_MEAN] + (1.0 - a) * odf
    var = a * bf[BF_VAR] + (1.0 - a) * (odf - mean) * (odf - mean)
    bf[BF_MEAN] = mean
    bf[BF_VAR] = var
    fast = math.exp(-1.0 / (ACTIVE_TAU_S * BEAT_RATE_HZ))
    bf[BF_ACTIVE] = fast * bf[BF_ACTIVE] + (1.0 - fast) * odf
    sd = math.sqrt(var)
    z = (odf - mean) / (sd + OBS_STD_FLOOR)
    z = min(max(z, OBS_Z_MIN), OBS_Z_MAX)
    activity = sd / (sd + OBS_STD_FLOOR)  # 0 in silence: no onsets is no evidence either way
    gain = math.exp(OBS_BETA * activity * (z - OBS_Z_ONSET)) - 1.0  # a beat state's likelihood over another's, less one
    alpha = t.alpha
    n_t = t.periods.shape[0]
    for k in range(n_t):  # the last position of each tempo becomes its new first
        p = t.periods[k]
        h = t.head[k] - 1
        if h < 0:
            h += p
        t.head[k] = h
        t.ends[k] = alpha[t.offsets[k] + h]
    beat_mass = 0.0
    leak = 0.0  # what the tempo prior takes at the beats (the transitions' rows sum to less than 1)
    for k in range(n_t):
        leak += t.ends[k]
    for k in range(n_t):
        s = 0.0
        for j in range(t.band_lo[k], t.band_hi[k]):
            s += t.ends[j] * t.trans[j, k]
        leak -= s
        o = t.offsets[k]
        p = t.periods[k]
        h = t.head[k]
        alpha[o + h] = s
        for q in range(BEAT_REGION_FRAMES):
            i = o + (h + q) % p
            beat_mass += alpha[i]
            alpha[i] *= 1.0 + gain
    prev = bf[BF_SUM] - leak
    total = 1.0 + gain * beat_mass / prev  # the prediction's likelihood of this frame
    null = 1.0 + gain * BEAT_REGION_FRAMES * t.rest_sum  # the same, for a model that knows no phase
    bf[BF_SUM] = prev * total
    b = math.exp(-1.0 / (EVIDENCE_TAU_S * BEAT_RATE_HZ))
    bf[BF_EVIDENCE] = b * bf[BF_EVIDENCE] + (1.0 - b) * (math.log(total) - math.log(null))
    t.bi[BI_PENDING] += 1


@njit(cache=True)
def renormalise(t):
    """The posterior back to sum 1, with FORGET_PER_FRAME of mass per frame since the last call returned
    to the prior: a silence forgets the beat in a few seconds, and a wrong lock can always be left."""
    n = t.bi[BI_PENDING]
    if n == 0:
        return
    forget = 1.0 - (1.0 - FORGET_PER_FRAME) ** n
    keep = (1.0 - forget) / t.bf[BF_SUM]
    alpha = t.alpha
    for k in range(t.periods.shape[0]):
        add = forget * t.rest[k]
        for q in range(t.offsets[k], t.offsets[k + 1]):
            alpha[q] = keep * alpha[q] + add
    t.bf[BF_SUM] = 1.0
    t.bi[BI_PENDING] = 0


@njit(cache=True)
def odf_frame(raw_ring, end, t, mag, run_hmm):
    """One ODF frame ending at sample `end`: the ODF into its ring and, with run_hmm, the filter step."""
    odf = odf_value(raw_ring, end, t, mag)
    i = t.bi[BI_FRAMES]
    t.odf[i & (ODF_RING - 1)] = odf
    if run_hmm:
        hmm_step(t, odf)
    t.bi[BI_FRAMES] = i + 1


@njit(cache=True)
def beat_output(t, t_out):
    """Tempo, phase and confidence at time t_out (ODF frame units: frame i ends at i) from the posterior.

    Phase: the circular mean over all states of 2 pi (position + frames since the newest frame +
    ODF_DELAY_FRAMES) / period, so 0 falls on the beat itself, not on its flux peak. Writes bf."""
    renormalise(t)
    bf = t.bf
    alpha = t.alpha
    newest = t.bi[BI_FRAMES] - 1
    lead = t_out - newest + ODF_DELAY_FRAMES
    n_t = t.periods.shape[0]
    best = -1.0
    best_k = 0
    for k in range(n_t):
        m = _period_mass(t, k)
        t.ends[k] = m
        if m > best:
            best = m
            best_k = k
    # the phase of the periods within PHASE_NEAR_REL of the most likely one: an octave's hypotheses
    # would average to nonsense; their mass elsewhere lowers the concentration instead
    zr, zi = 0.0, 0.0
    p_best = t.periods[best_k]
    near = 0.0
    for k in range(n_t):
        p = t.periods[k]
        if abs(p - p_best) > PHASE_NEAR_REL * p_best:
            continue
        near += t.ends[k]
        o = t.offsets[k]
        h = t.head[k]
        step = 2.0 * math.pi / p
        cr, ci = math.cos(step * lead), math.sin(step * lead)
        sr, si = math.cos(step), math.sin(step)
        for q in range(p):
            v = alpha[o + (h + q) % p]
            zr += v * cr
            zi += v * ci
            cr, ci = cr * sr - ci * si, cr * si + ci * sr
    conc = min(math.sqrt(zr * zr + zi * zi), 1.0 - 1e-9)
    period = float(p_best)
    if 0 < best_k < n_t - 1:  # parabola through the neighbouring periods' masses
        m0 = t.ends[best_k - 1]
        m2 = t.ends[best_k + 1]
        den = m0 - 2.0 * best + m2
        if den < 0.0:
            period += min(max(0.5 * (m0 - m2) / den, -0.5), 0.5)
    near = min(max(near, 1e-9), 1.0 - 1e-9)
    x = (CONF_EVIDENCE_W * bf[BF_EVIDENCE] + CONF_CONC_W * math.log(max(conc, 1e-9) / (1.0 - conc))
         + CONF_TEMPO_W * math.log(near / (1.0 - near)) + CONF_BIAS)
    active = bf[BF_ACTIVE] / (bf[BF_ACTIVE] + ACTIVE_FLOOR)
    bf[BF_PHASE] = math.atan2(zi, zr) % (2.0 * math.pi)
    bf[BF_CONC] = conc
    bf[BF_TEMPO_CONC] = near
    bf[BF_CONF] = active / (1.0 + math.exp(-x)) if bf[BF_EVIDENCE] > EVIDENCE_MIN else 0.0
    bf[BF_BPM] = 60.0 * BEAT_RATE_HZ / period


@njit(cache=True)
def _period_mass(t, k):
    s = 0.0
    for q in range(t.offsets[k], t.offsets[k + 1]):
        s += t.alpha[q]
    return s


def beat_times(t: np.ndarray, phase: np.ndarray, bpm: np.ndarray) -> np.ndarray:
    """Beat times (s) from the outputs' t, beat_phase and beat_bpm (each (J,)): where the phase wraps
    from near 2 pi to near 0 between outputs, placed back by the phase it had reached at the tempo."""
    wraps = np.where(phase[1:] < phase[:-1] - np.pi)[0] + 1
    return t[wraps] - phase[wraps] / (2 * np.pi) * 60.0 / bpm[wraps]
