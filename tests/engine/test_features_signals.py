"""Signal properties of the features (docs/features.md §6.3; thresholds from the spec's table)."""

from __future__ import annotations

import numpy as np
import pytest

from engine import features as F
from features_signals import FS, bursts, clicks, noise, resonance_peak, sine

SECONDS = 10.0  # long enough for 148 valid outputs, short enough to keep the suite fast


def valid_mean(fields, name):
    return float(np.mean(fields[name][fields["valid"]]))


@pytest.fixture(scope="module")
def click120():
    return F.extract_all(clicks(120, SECONDS), FS)


def test_click_track_120_bpm_has_a_clear_pulse(click120):
    assert valid_mean(click120, "pc") >= 0.85
    assert valid_mean(click120, "pc_entropy") <= 0.6
    assert click120["pc_gate"][click120["valid"]].all()


@pytest.mark.parametrize("bpm", [90, 60, 180])
def test_click_tracks_follow_the_metronome_formula(bpm):
    f = F.extract_all(clicks(bpm, SECONDS), FS)
    expected = resonance_peak(bpm, F.resonance_curve())
    # A non-integer lag (90 BPM: 66.7 envelope samples) splits the peak over two lags: allow 0.03 more below.
    lo = expected - (0.03 if (6000 / bpm) % 1 == 0 else 0.06)
    pc = valid_mean(f, "pc")
    assert lo <= pc <= expected + 0.03, (bpm, pc, expected)


def test_clicks_in_noise_at_minus_20_db_keep_their_pulse():
    x = clicks(120, SECONDS) + noise(SECONDS, std=0.5 / np.sqrt(2) * 0.1, seed=3)
    assert valid_mean(F.extract_all(x, FS), "pc") >= 0.8


def test_white_noise_has_no_clear_pulse():
    f = F.extract_all(noise(SECONDS, std=0.1, seed=1), FS)
    assert valid_mean(f, "pc") <= 0.3
    assert valid_mean(f, "pc_entropy") >= 0.7


def test_silence_is_exactly_zero():
    f = F.extract_all(np.zeros(int(6 * FS)), FS)
    for name in ("pc_max_raw", "pc_ent_raw", "pc", "sbf_low", "sbf_high"):
        assert np.all(f[name] == 0.0), name
    assert not f["pc_gate"].any()
    assert np.all(f["pc_entropy"] == 1.0)


@pytest.mark.parametrize("freq_hz", [440.0, 75.0])
def test_steady_sine_is_gated_to_zero(freq_hz):
    f = F.extract_all(sine(freq_hz, 7.0), FS)
    v = f["valid"]
    assert not f["pc_gate"][v].any()
    assert np.all(f["pc"][v] == 0.0)
    assert np.all(f["pc_entropy"][v] == 1.0)


def test_low_bursts_excite_the_low_band_and_high_bursts_the_high_band():
    low = F.extract_all(bursts(75.0, SECONDS), FS)
    high = F.extract_all(bursts(4800.0, SECONDS), FS)
    assert valid_mean(low, "sbf_low") >= 10 * valid_mean(low, "sbf_high")
    assert valid_mean(high, "sbf_high") >= 10 * valid_mean(high, "sbf_low")


def test_steady_low_tone_has_far_less_flux_than_low_bursts():
    steady = F.extract_all(sine(75.0, SECONDS), FS)
    burst = F.extract_all(bursts(75.0, SECONDS), FS)
    assert valid_mean(steady, "sbf_low") < 0.25 * valid_mean(burst, "sbf_low")


def test_level_scales_flux_linearly_and_leaves_pulse_clarity_unchanged():
    x = clicks(120, 7.0) + noise(7.0, std=0.02, seed=5)
    a = F.extract_all(x, FS)
    b = F.extract_all(0.01 * x, FS)
    v = a["valid"]
    np.testing.assert_allclose(b["pc"][v], a["pc"][v], rtol=0, atol=1e-9)
    for name in ("sbf_low", "sbf_high"):
        np.testing.assert_allclose(b[name][v] / a[name][v], 0.01, rtol=1e-9)


def test_warm_up_rises_and_valid_starts_once_the_window_is_past_the_start(click120):
    pc = click120["pc_max_raw"]
    per_second = pc[[29, 59, 89, 119, 149]]  # outputs at t = 1..5 s
    assert np.all(np.diff(per_second) >= 0)
    assert 0.45 <= per_second[0] <= 0.6  # spec: (events - 1) / events -> 0.50 at 1 s
    j = np.arange(1, len(pc) + 1)
    np.testing.assert_array_equal(click120["valid"], j >= 153)  # spec says 152; see VALID_FROM_J
    np.testing.assert_allclose(click120["t"], j / 30)
