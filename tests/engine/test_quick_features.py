"""The quick features (onset, loudness: docs/features.md, "Quick features") and how fast every feature
answers a step change of the music: half of its new level within 0.5 s for the quick ones."""

from __future__ import annotations

import numpy as np
import pytest

from engine import features as F
from features_signals import FS, drums, sine

STEP_S = 6.0  # s of silence (or music) before the step
AFTER_S = 9.0  # s after it
HALF_RISE_MAX_S = 0.5  # the target for the quick features


def half_time(t: np.ndarray, v: np.ndarray, step_s: float) -> float:
    """Seconds from step_s until v is half-way from its level just before the step (median of the
    second before) to its new level (median of 5-8 s after); inf if it never gets there."""
    before = np.median(v[(t > step_s - 1.0) & (t <= step_s)])
    after = np.median(v[(t > step_s + 5.0) & (t <= step_s + 8.0)])
    mid = 0.5 * (before + after)
    late = t > step_s
    crossed = (v >= mid) if after > before else (v <= mid)
    hit = np.nonzero(late & crossed)[0]
    return float(t[hit[0]] - step_s) if len(hit) else float("inf")


def step_fields(up: bool) -> dict:
    music = drums(120, AFTER_S if up else STEP_S, seed=5)
    silence = np.zeros(int((STEP_S if up else AFTER_S) * FS))
    x = np.concatenate([silence, music] if up else [music, silence])
    return F.extract_all(x, FS, beat=True, quick=True)


@pytest.mark.parametrize("up", [True, False], ids=["silence-to-music", "music-to-silence"])
@pytest.mark.parametrize("name", F.QUICK_FEATURE_NAMES)
def test_quick_features_answer_a_step_within_half_a_second(name, up):
    f = step_fields(up)
    assert half_time(f["t"], f[name], STEP_S) <= HALF_RISE_MAX_S


def test_the_paper_features_answer_seconds_late():
    """Why the quick features exist: the 5 s windows reach half their new level only after a second or more."""
    f = step_fields(True)
    assert half_time(f["t"], f["sbf_low"], STEP_S) > 1.0
    assert half_time(f["t"], f["sbf_high"], STEP_S) > 1.0


@pytest.mark.parametrize("rms_dbfs", [-40.0, -20.0, -6.0])
def test_loudness_is_the_level_in_dbfs_mapped_onto_0_to_1(rms_dbfs):
    x = sine(440.0, 3.0, amp=np.sqrt(2) * 10 ** (rms_dbfs / 20))
    f = F.extract_all(x, FS, quick=True)
    assert np.median(f["loudness"][60:]) == pytest.approx((rms_dbfs + 80.0) / 80.0, abs=0.01)


def test_quick_features_in_silence_noise_and_a_steady_tone():
    silent = F.extract_all(np.zeros(4 * FS), FS, quick=True)
    assert np.all(silent["loudness"] == 0.0) and np.all(silent["onset"] == 0.0)
    tone = F.extract_all(sine(440.0, 4.0), FS, quick=True)
    hits = F.extract_all(drums(120, 4.0, seed=1), FS, quick=True)
    # after the first half second a held tone makes few onsets, drums many (steady noise reads as
    # busy as drums: its spectrum changes every frame)
    assert np.median(tone["onset"][15:]) < 0.1 * np.median(hits["onset"][15:])


def test_a_model_naming_the_quick_features_gets_them_in_its_order():
    x = drums(100, 6.0, seed=2)
    names = ["loudness", "pulse_clarity", "onset"]
    got = F.extract(x, FS, names=names)
    f = F.extract_all(x, FS, quick=True)
    assert got.shape == (len(f["t"]), 3)
    assert np.array_equal(got[:, 0], f["loudness"]) and np.array_equal(got[:, 2], f["onset"])
    assert np.array_equal(got[:, 1], f["pc"])


def test_the_quick_features_are_normalised_for_a_model_as_their_kind_asks():
    """onset is a flux (heavy-tailed, linear in gain): log10 z-scored, so a 10 dB louder drum loop is a
    shift, not a stretch; loudness is clipped to its 0..1 range, never rescaled by the training set."""
    from engine.normalise import apply_feature_norm, fit_feature_norm

    names = ("onset", "loudness")
    quiet = np.stack([F.extract_all(drums(120, 8.0, seed=s) * 0.1, FS, beat=True, quick=True)[n]
                      for s, n in zip((1, 1), names)], axis=1)
    loud = quiet.copy()
    loud[:, 0] *= 10.0  # the onset function of a louder take (linear in gain, as the fluxes)
    norm = fit_feature_norm(np.concatenate([quiet, loud]), names)
    assert [spec["kind"] for spec in norm] == ["log10_zscore", "clip"]
    assert (norm[1]["lo"], norm[1]["hi"]) == (0.0, 1.0)
    z_quiet, z_loud = apply_feature_norm(quiet, norm), apply_feature_norm(loud, norm)
    assert abs(float(z_quiet[:, 0].mean())) > 0.3  # the two takes sit either side of the training mean
    busy = quiet[:, 0] > 1e-2  # where there is onset energy the gain is a constant shift of the z-score
    shift = z_loud[busy, 0] - z_quiet[busy, 0]
    assert np.allclose(shift, shift.mean(), atol=0.02) and shift.mean() > 0
    assert np.array_equal(z_quiet[:, 1], np.clip(quiet[:, 1], 0, 1).astype(np.float32))
