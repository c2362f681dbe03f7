"""Each kernel against an independent reference (docs/features.md §6.1)."""

from __future__ import annotations

import librosa
import numpy as np
import scipy.signal
import scipy.stats

from engine import features as F
from features_signals import FS, clicks, noise

RNG = np.random.default_rng(42)


def test_frame_power_matches_rfft_by_parseval():
    w = F.matlab_hanning(F.PC_FRAME_SAMPLES)
    buf = np.zeros(8192)
    buf[: F.PC_FRAME_SAMPLES] = RNG.uniform(-1, 1, F.PC_FRAME_SAMPLES)
    got = F.frame_power(buf, F.PC_FRAME_SAMPLES, 8191, w, F.PC_FFT)
    want = np.sum(np.abs(np.fft.rfft(w * buf[: F.PC_FRAME_SAMPLES], F.PC_FFT)) ** 2)
    assert abs(got - want) / want < 1e-12


def test_windows_are_matlabs():
    assert np.max(np.abs(F.matlab_hanning(4410) - np.hanning(4412)[1:-1])) <= 1e-15  # 2 ulp
    assert np.max(np.abs(F.matlab_hamming(2205) - np.hamming(2205))) <= 1e-15


def test_sos_kernel_equals_scipy_sosfilt_bitwise():
    x = RNG.normal(size=20000)
    for band in F.FLUX_BANDS_HZ:
        sos = F.band_sos(band)
        y = x.copy()
        F.sos_filter_inplace(sos, y, np.zeros((sos.shape[0], 2)))
        assert np.array_equal(y, scipy.signal.sosfilt(sos, x)), band


def test_stream_filter_equals_scipy_sosfilt():
    """The filter inside the event loop (the band ring) equals sosfilt of the same input."""
    x = RNG.uniform(-0.5, 0.5, 3000)
    s = F.FeatureStream(FS)
    s.push(x)
    for b, band in enumerate(F.FLUX_BANDS_HZ):
        ring = s._band_ring[b, : len(x)]
        assert np.array_equal(ring, scipy.signal.sosfilt(F.band_sos(band), x))


def test_band_filters_have_the_specified_response():
    for lo, hi in F.FLUX_BANDS_HZ:
        freqs = np.array([lo, hi, lo / 2, hi * 2, lo / 4, hi * 4])
        _, h = scipy.signal.sosfreqz(F.band_sos((lo, hi)), worN=freqs, fs=FS)
        db = 20 * np.log10(np.abs(h))
        np.testing.assert_allclose(db[:2], -3.0, atol=0.1)
        assert np.all(db[2:4] <= -25), db
        assert np.all(db[4:][freqs[4:] < FS / 2] <= -50), db


def test_autocorrelation_matches_np_correlate():
    y = RNG.normal(size=F.PC_WINDOW_FRAMES)
    r = np.zeros(F.PC_N_LAGS)
    e = F.autocorr_coeff(y.copy(), r)
    yc = y - y.mean()
    full = np.correlate(yc, yc, "full")[len(yc) - 1 :]
    want = full[F.PC_MIN_LAG : F.PC_MAX_LAG + 1] / full[0]
    np.testing.assert_allclose(r, want, rtol=0, atol=1e-12)
    assert abs(e - full[0]) / full[0] < 1e-12
    lib = librosa.autocorrelate(yc)
    np.testing.assert_allclose(r, lib[F.PC_MIN_LAG : F.PC_MAX_LAG + 1] / lib[0], rtol=0, atol=1e-12)


def test_entropy_matches_scipy():
    a = RNG.normal(size=F.PC_N_LAGS)
    want = scipy.stats.entropy(np.maximum(a, 0)) / np.log(F.PC_N_LAGS)
    assert abs(F.entropy_autocor(a) - want) < 1e-9


def test_flux_spectra_match_librosa_stft():
    x = RNG.normal(size=20000)
    hop = 1000
    lib = np.abs(librosa.stft(x, n_fft=4096, hop_length=hop, win_length=2205, window=np.hamming(2205), center=False))
    n_frames = lib.shape[1]
    off = (4096 - 2205) // 2  # librosa centres the short window in the n_fft frame
    ends = np.arange(n_frames) * hop + off + 2205
    got = F.flux_spectra(x, ends)
    assert np.max(np.abs(got - lib.T)) / np.max(lib) < 1e-12


def numpy_reference(x):
    """Vectorised pure numpy/scipy re-implementation of §3 (FFT power, cumulative sums)."""
    n = len(x)
    J = n // 1470
    pad = np.concatenate([np.zeros(4410), x])
    i_pc = np.arange(1, n // 441 + 1)
    idx = (441 * i_pc)[:, None] + np.arange(4410)[None, :]  # frame i in padded coordinates
    P = np.sum(np.abs(np.fft.rfft(np.hanning(4412)[1:-1] * pad[idx], 8192, axis=1)) ** 2, axis=1)
    P = np.concatenate([[0.0], P])
    o = np.concatenate([np.zeros(500), np.diff(P)])  # o[i] at index i + 499 (i >= 1)
    Pp = np.concatenate([np.zeros(500), P[1:]])
    rho = F.resonance_curve()
    fluxes = []
    for band in F.FLUX_BANDS_HZ:
        xb = np.concatenate([np.zeros(2205), scipy.signal.sosfilt(F.band_sos(band), x)])
        i_fx = np.arange(1, (2 * n + 1) // 2205 + 1)
        ends = (2205 * i_fx) // 2
        M = np.abs(np.fft.rfft(np.hamming(2205) * xb[ends[:, None] + np.arange(2205)[None, :]], 4096, axis=1))
        Fb = np.linalg.norm(np.diff(np.vstack([np.zeros(2049), M]), axis=0), axis=1)
        c = np.concatenate([np.zeros(200), np.cumsum(Fb)])
        fluxes.append(c)
    out = np.zeros((J, 3))
    for j in range(1, J + 1):
        I = (10 * j) // 3
        y = o[I : I + 500] - o[I : I + 500].mean()
        full = np.correlate(y, y, "full")[499:]
        a = rho * (full[30:151] / full[0] if full[0] > 0 else 0)
        mp = Pp[I : I + 500].mean()
        rms = np.sqrt(mp / (4096 * np.sum(np.hanning(4412)[1:-1] ** 2)))
        gate = rms >= 1e-4 and np.sqrt(np.mean(y**2)) / mp >= 1e-3 if mp > 0 else False
        out[j - 1, 0] = np.clip(a.max(), 0, 1) if gate else 0
        IF = (2 * 1470 * j + 1) // 2205
        for b, c in enumerate(fluxes):
            out[j - 1, 1 + b] = (c[IF + 199] - c[IF - 1]) / 200
    return out


def test_whole_pipeline_matches_a_numpy_reimplementation():
    x = clicks(120, 6.0) + noise(6.0, std=0.05, seed=9)
    got = F.extract(x, FS)
    want = numpy_reference(x)
    np.testing.assert_allclose(got[:, 0], want[:, 0], rtol=1e-9, atol=1e-12)
    # the cumulative-sum window mean loses a few digits against the ring's direct sum
    np.testing.assert_allclose(got[:, 1:], want[:, 1:], rtol=1e-9, atol=1e-9 * want[:, 1:].max())


def test_stored_band_filters_are_scipys_ellip_design():
    """The engine ships the two SOS filters as constants (no scipy import at start-up); they must be
    scipy's ellip(2, 3, 40) band-pass designs at 44.1 kHz, to float64 round-off."""
    for band in F.FLUX_BANDS_HZ:
        np.testing.assert_allclose(F.band_sos(band), F.design_band_sos(band), rtol=1e-12, atol=1e-15)
    assert "scipy.signal" not in F.__dict__ and not hasattr(F, "scipy")
