"""The feature stream: one per-sample event loop that runs every feature's kernels, batch and stream alike.

`FeatureStream.push(block)` feeds audio of any length; `extract` is the same object fed the whole signal
in one push: the same numba kernels in the same order, so batch == stream bitwise for any chunking
(docs/features.md §4). Per 44.1 kHz sample the loop fills the rings and band filters; at each 10 ms
envelope frame it adds a pulse-clarity onset and, when a beat or onset feature is asked for, one frame
of the beat tracker (engine/features/beat.py); at each 25 ms flux frame it hands the windowed band
frames to numpy's FFT; at each 1/30 s output it writes one row of every column.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from engine.contract import (ALL_FEATURE_NAMES, BEAT_FEATURE_NAMES, FEATURE_NAMES, FPS, HOP_SAMPLES,
                             QUICK_FEATURE_NAMES, SAMPLE_RATE)
from engine.features import beat as B
from engine.features.paper import (BAND_RING, FLUX_BANDS_HZ, FLUX_BINS, FLUX_FFT, FLUX_FRAME_SAMPLES,
                                   FLUX_HOP_DEN, FLUX_HOP_NUM, FLUX_WINDOW_FRAMES, N_BANDS, PC_FFT,
                                   PC_FRAME_SAMPLES, PC_HOP_SAMPLES, PC_N_LAGS, PC_WINDOW_FRAMES, RAW_RING,
                                   VALID_FROM_J, band_sos, flux_update, frame_power, matlab_hamming,
                                   matlab_hanning, pulse_clarity, resonance_curve, sanitize, window_band_frames)
from engine.features.quick import loudness, onset_strength
from engine.resample import Resampler

assert B.BEAT_HOP_SAMPLES == PC_HOP_SAMPLES  # the tracker runs on the pulse-clarity envelope grid

# Columns of the kernel's output rows. The first three are the model features, in FEATURE_NAMES order.
COL_PC, COL_LOW, COL_HIGH, COL_MAX_RAW, COL_ENT_RAW, COL_GATE, COL_ENTROPY = range(7)
# beat columns (filled only when the tracker runs): confidence-scaled sin/cos of the phase, phase (rad),
# tempo (BPM), confidence (0..1); then the quick features
COL_BEAT_SIN, COL_BEAT_COS, COL_BEAT_PHASE, COL_BEAT_BPM, COL_BEAT_CONF = range(7, 12)
COL_ONSET, COL_LOUDNESS = 12, 13
COL_BEAT_EVIDENCE, COL_BEAT_CONC, COL_BEAT_TEMPO_CONC = 14, 15, 16  # the confidence's inputs (beat.py)
N_COLS = 17
FEATURE_COLS = dict(zip(ALL_FEATURE_NAMES, (COL_PC, COL_LOW, COL_HIGH, COL_BEAT_SIN, COL_BEAT_COS,
                                            COL_ONSET, COL_LOUDNESS)))
BEAT_COLS = np.array([COL_PC, COL_LOW, COL_HIGH, COL_BEAT_SIN, COL_BEAT_COS])

# advance's return status: x used up, a flux frame waits for its FFT
_DONE, _NEED_FFT = 0, 1


@njit(cache=True)
def beat_and_quick_columns(row, n, trk, p_ring, p_pos, power_norm, odf_on, hmm_on):
    """The output at sample n: the beat columns (with hmm_on), onset (with odf_on) and loudness of row."""
    if hmm_on:
        B.beat_output(trk, n / B.BEAT_HOP_SAMPLES)
        bf = trk.bf
        conf = bf[B.BF_CONF]
        row[COL_BEAT_SIN] = conf * math.sin(bf[B.BF_PHASE])
        row[COL_BEAT_COS] = conf * math.cos(bf[B.BF_PHASE])
        row[COL_BEAT_PHASE] = bf[B.BF_PHASE]
        row[COL_BEAT_BPM] = bf[B.BF_BPM]
        row[COL_BEAT_CONF] = conf
        row[COL_BEAT_EVIDENCE] = bf[B.BF_EVIDENCE]
        row[COL_BEAT_CONC] = bf[B.BF_CONC]
        row[COL_BEAT_TEMPO_CONC] = bf[B.BF_TEMPO_CONC]
    row[COL_ONSET] = onset_strength(trk.odf, trk.bi[B.BI_FRAMES]) if odf_on else 0.0
    row[COL_LOUDNESS] = loudness(p_ring, p_pos, power_norm)


@njit(cache=True)
def advance(x, p, istate, fstate, raw_ring, band_ring, zi, sos, hann, hamm, rho, o_ring, p_ring, f_ring,
            fft_in, y_work, p_work, r_work, out, trk, mag, odf_on, hmm_on):
    """The per-sample event loop of §4.2, from x[p]. Runs until x is used up or a flux frame needs its FFT.

    istate int64: [n, i_pc, i_fx, j, o_pos, f_pos, n_out_this_push]; fstate float64: [P_prev, power_norm].
    trk, mag: the beat tracker's tables and state (engine/features/beat.py), mag (ODF_BINS,) scratch;
    odf_on: run its onset function at each PC frame (for the beat or the onset feature); hmm_on: also its
    forward filter, and the beat columns at each output. The loudness column is always written.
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
            if odf_on:
                B.odf_frame(raw_ring, n, trk, mag, hmm_on)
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
            beat_and_quick_columns(row, n, trk, p_ring, istate[4], fstate[1], odf_on, hmm_on)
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


def drop_stale_kernels() -> bool:
    """Drop this package's cached kernels that call into another of its files when any of them changed.

    numba's cache checks a function against its own file only: advance (here) compiles in the
    kernels of paper.py, beat.py and quick.py, and quick.py reads beat.py's constants, so after an
    edit there the cache would hand back the old code. A hash of the four files is kept beside the
    cache; when it differs, those functions' cache entries are flushed and recompiled. -> dropped."""
    import hashlib
    from pathlib import Path

    from engine.features import quick
    here = Path(__file__).parent
    digest = hashlib.sha1(b"".join((here / n).read_bytes() for n in SOURCE_FILES)).hexdigest()
    dropped = False
    for fn in (advance, beat_and_quick_columns, quick.onset_strength, quick.loudness):
        cache = getattr(fn, "_cache", None)
        folder = getattr(cache, "_cache_path", None)
        if folder is None:  # caching off
            continue
        marker = Path(folder) / f"{fn.__module__}.{fn.__name__}.sources"
        try:
            if marker.read_text() == digest:
                continue
        except OSError:
            pass
        cache.flush()
        dropped = True
        try:
            marker.write_text(digest)
        except OSError:  # a read-only cache: numba compiles in memory then
            pass
    return dropped


SOURCE_FILES = ("paper.py", "beat.py", "quick.py", "stream.py")
drop_stale_kernels()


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

    FeatureStream(sample_rate=44100, channels=None, beat=False, names=None). `push(block)` takes (n,) or
    (n, C) int/float audio at `sample_rate` and returns (n_new, 3) float64 rows [pulse_clarity, flux_low,
    flux_high] ((n_new, 5) with beat_sin, beat_cos for beat=True; (n_new, len(names)) for a model's
    feature list, names from ALL_FEATURE_NAMES), equal bitwise to the matching rows of `extract` on the
    concatenated input. Non-finite samples become 0 (counted in `.bad_samples`) and values are clipped
    to [-1, 1], identically in `extract`.
    """

    def __init__(self, sample_rate: int = SAMPLE_RATE, channels: int | None = None, beat: bool = False,
                 names=None):
        self.sample_rate = int(sample_rate)
        self.channels = channels
        # names (a model's feature list) picks the columns push returns, in that order; it switches the
        # tracker on for a beat feature and its onset function for the onset feature. None: the 3
        # features, or the 5 with beat=True.
        self._cols = None
        if names is not None:
            self._cols = feature_columns(names)
            self._names = tuple(names)
            beat = any(n in BEAT_FEATURE_NAMES for n in names)
            self._odf_on = beat or "onset" in names
        else:
            self._names = FEATURE_NAMES + BEAT_FEATURE_NAMES if beat else FEATURE_NAMES
            self._odf_on = bool(beat)
        self.beat = bool(beat)
        self._tracker = B.make_tracker()  # ~60 kB; unused (never stepped) without a beat or onset feature
        self._mag = np.zeros(B.ODF_BINS)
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
        self._out1 = np.empty((2, N_COLS))  # reused for pushes that can complete at most 2 outputs
        self._clean = np.empty(4 * HOP_SAMPLES)  # sanitised copy of a typical block, reused
        self.reset()

    def reset(self) -> None:
        """Back to the start: silence before the next sample, no outputs yet."""
        for a in (self._raw_ring, self._band_ring, self._zi, self._o_ring, self._p_ring, self._f_ring,
                  self._m_prev, self._istate):
            a[...] = 0
        self._fstate[0] = 0.0
        self._fstate[1] = PC_FFT / 2 * float(np.sum(self._hann**2))
        self._resampler.reset()
        B.tracker_reset(self._tracker)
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
        while True:
            p, status = advance(x, p, ist, self._fstate, self._raw_ring, self._band_ring, self._zi, self._sos,
                                self._hann, self._hamm, self._rho, self._o_ring, self._p_ring, self._f_ring,
                                self._fft_in, self._y_work, self._p_work, self._r_work, out,
                                self._tracker, self._mag, self._odf_on, self.beat)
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
        bf = self._tracker.bf
        return float(bf[B.BF_BPM]), float(bf[B.BF_PHASE]), float(bf[B.BF_CONF])

    def push(self, block) -> np.ndarray:
        """block (n,) or (n, C) -> (n_new, 3) float64 [pulse_clarity, flux_low, flux_high], (n_new, 5)
        with beat_sin, beat_cos for a beat stream, or (n_new, len(names))."""
        rows = self._push_rows(block)
        if self._cols is not None:
            return rows[:, self._cols]
        return rows[:, BEAT_COLS] if self.beat else rows[:, :3].copy()

    def push_all(self, block) -> dict[str, np.ndarray]:
        """Like push, but every field of §3.3 for the new outputs (each (n_new,)), as extract_all."""
        j_end = self.n_outputs
        rows = self._push_rows(block).copy()
        return _fields(rows, np.arange(j_end + 1, j_end + 1 + rows.shape[0]), self.beat, self._odf_on)


def _fields(rows: np.ndarray, j: np.ndarray, beat: bool = False, onset: bool = False) -> dict[str, np.ndarray]:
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
            "beat_evidence": rows[:, COL_BEAT_EVIDENCE].copy(),
            "beat_concentration": rows[:, COL_BEAT_CONC].copy(),
            "beat_tempo_concentration": rows[:, COL_BEAT_TEMPO_CONC].copy(),
        })
    if onset:
        out["onset"] = rows[:, COL_ONSET].copy()
    out["loudness"] = rows[:, COL_LOUDNESS].copy()
    return out


def feature_columns(names) -> np.ndarray:
    """A model's feature list -> (F,) int64 columns of the stream's rows that give them, in order.

    Raises ValueError naming the features this engine does not compute.
    """
    names = list(names)
    unknown = [n for n in names if n not in ALL_FEATURE_NAMES]
    if unknown or not names:
        raise ValueError(f"unknown feature(s) {', '.join(map(repr, unknown)) or '(none listed)'}; "
                         f"this engine computes {', '.join(ALL_FEATURE_NAMES)}")
    return np.array([FEATURE_COLS[n] for n in names], dtype=np.int64)


def extract(audio, sample_rate: int, beat: bool = False, names=None) -> np.ndarray:
    """audio (N,) or (N, C) int/float at sample_rate -> (J, 3) float64 [pulse_clarity, flux_low, flux_high],
    or (J, 5) with beat_sin, beat_cos when beat=True, or (J, len(names)) for a model's feature list.

    J = floor(N_44k / 1470), N_44k the length after resampling to 44.1 kHz (N itself at 44.1 kHz).
    Row j-1 is output j at t = j/30 s, computed from the audio before that instant.
    """
    return FeatureStream(sample_rate, beat=beat, names=names).push(audio)


def extract_all(audio, sample_rate: int, beat: bool = False, quick: bool = False) -> dict[str, np.ndarray]:
    """Every field of §3.3, each (J,): t (s), pc_max_raw, pc_ent_raw, pc_gate (bool), pc, pc_entropy,
    sbf_low, sbf_high, valid (bool), loudness; with beat=True also beat_sin, beat_cos, beat_phase (rad,
    0 on a beat), beat_bpm (the tracked tempo), beat_confidence (0..1) and its inputs beat_evidence
    (nats per frame), beat_concentration (of the phase, 0..1) and beat_tempo_concentration (0..1); with beat or quick, onset."""
    names = list(FEATURE_NAMES) + (list(BEAT_FEATURE_NAMES) if beat else []) + (list(QUICK_FEATURE_NAMES) if quick else [])
    return FeatureStream(sample_rate, names=names).push_all(audio)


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
    FeatureStream(SAMPLE_RATE, names=ALL_FEATURE_NAMES).push(block)
