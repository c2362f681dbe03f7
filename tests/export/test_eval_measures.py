"""Each evaluation measure on motion built by hand, where the right answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from engine.contract import FPS
from export import measures
from export.evaluate import measures as em


def sine_motion(seconds=4.0, amp_m=0.1, freq_hz=1.0, axis=0):
    """Every joint but the root swings amp sin(2 pi f t) along one axis: (T, 22, 3)."""
    t = np.arange(int(seconds * FPS)) / FPS
    m = np.zeros((len(t), 22, 3))
    m[:, :, 2] = np.linspace(-1.0, 0.8, 22)  # a fixed offset per joint must not change speeds
    m[:, :, axis] += amp_m * np.sin(2 * np.pi * freq_hz * t)[:, None]
    m[:, 11] = 0.0  # root-centred
    return m


def test_sine_motion_has_the_analytic_mean_speed_acceleration_and_jerk():
    amp, freq = 0.1, 1.0
    w = 2 * np.pi * freq
    m = sine_motion(amp_m=amp, freq_hz=freq)  # 4 whole periods: |sin| and |cos| average 2/pi
    moving = 21 / 22
    speeds = em.mean_speeds(m)
    assert speeds["hands"] == pytest.approx(amp * w * 2 / np.pi, rel=0.01)
    assert speeds["body"] == pytest.approx(moving * amp * w * 2 / np.pi, rel=0.01)
    # differences of order n belong to the stencil's centre, t + n h / 2; the analytic values there:
    t = np.arange(len(m)) / FPS
    acc = amp * w**2 * np.abs(np.sin(w * (t[:-2] + 1 / FPS)))
    jerk = amp * w**3 * np.abs(np.cos(w * (t[:-3] + 1.5 / FPS)))
    jit = em.jitter(m)
    assert jit["accel_mps2"] == pytest.approx(moving * acc.mean(), rel=0.01)
    assert jit["jerk_mps3"] == pytest.approx(moving * jerk.mean(), rel=0.01)


def test_jitter_grows_with_frame_to_frame_noise_but_speed_barely_changes():
    m = sine_motion()
    noisy = m + np.random.default_rng(0).normal(0, 0.003, m.shape)
    assert em.jitter(noisy)["jerk_mps3"] > 10 * em.jitter(m)["jerk_mps3"]


def test_distance_to_is_the_mean_joint_offset():
    m = sine_motion()
    shifted = m + np.array([0.03, 0.04, 0.0])  # 5 cm at every joint
    assert em.distance_to(shifted, m) == pytest.approx(0.05)
    assert em.distance_to(m, m) == 0.0


def beat_motion(period_s=0.5, offset_s=0.2, seconds=6.0):
    """Hands move with speed 1 - cos(2 pi (t - offset) / period): it drops to 0 on every beat."""
    t = np.arange(int(seconds * FPS)) / FPS
    w = 2 * np.pi / period_s
    x = t - np.sin(w * (t - offset_s)) / w
    m = np.zeros((len(t), 22, 3))
    m[:, :, 0] = 0.2 * x[:, None]
    m[:, 11] = 0.0
    return m, np.arange(offset_s + period_s, seconds - period_s, period_s)


def test_motion_that_slows_on_every_beat_aligns_perfectly():
    m, beats = beat_motion()
    score = em.beat_alignment(beats, em.kinematic_beats(m))
    assert score == pytest.approx(1.0, abs=1e-9)


def test_beats_a_quarter_period_off_score_low_and_no_beats_is_undefined():
    m, beats = beat_motion()
    off = em.beat_alignment(beats + 0.125, em.kinematic_beats(m))
    assert off == pytest.approx(np.exp(-0.125**2 / (2 * em.BEAT_SIGMA_S**2)), rel=1e-6)
    assert off < 0.05
    assert em.beat_alignment(np.zeros(0), em.kinematic_beats(m)) is None
    assert em.beat_alignment(beats, np.zeros(0)) == 0.0


def test_the_half_beats_move_with_a_tempo_change_and_skip_a_beatless_passage():
    """A jump from 104 to 125 BPM: each half beat lies midway between its neighbours on both sides
    of the jump (the grid shifted by half the first period misses the second tempo's by 48 ms), and
    a passage without beats has no half beat in it."""
    slow, fast = np.arange(0.0, 10.0, 60 / 104), 10.0 + np.arange(0.0, 10.0, 60 / 125)
    beats = np.concatenate([slow, fast[fast > slow[-1] + 0.3], 30.0 + np.arange(0.0, 5.0, 60 / 125)])
    half = em.half_beats(beats)
    assert np.all(np.diff(half) > 0)
    late = half[(half > 12.0) & (half < 19.0)]
    assert np.allclose(late - fast[np.searchsorted(fast, late) - 1], 30 / 125)  # midway at the new tempo
    assert not np.any((half > 20.5) & (half < 29.9))  # the gap between 20 s and 30 s: no half beat
    assert len(half) == len(beats) - 2  # every neighbouring pair but the one across the gap
    assert em.half_beats(beats[:1]).size == 0


def test_beats_from_tempo_are_evenly_spaced():
    b = em.beats_from_tempo(120, 3.0, offset_s=0.1)
    assert np.allclose(np.diff(b), 0.5) and b[0] == pytest.approx(0.1) and b[-1] < 3.0


def test_identical_sets_have_zero_fid_k_and_faster_motion_does_not():
    rng = np.random.default_rng(1)
    real = [sine_motion(seconds=6, amp_m=a, freq_hz=f) + rng.normal(0, 0.002, (180, 22, 3))
            for a, f in ((0.1, 1.0), (0.15, 0.8), (0.08, 1.3))]
    assert em.fid_k(real, real) == pytest.approx(0.0, abs=1e-8)
    faster = [sine_motion(seconds=6, amp_m=a, freq_hz=2 * f) for a, f in ((0.1, 1.0), (0.15, 0.8), (0.08, 1.3))]
    assert em.fid_k(real, faster) > 1.0


def test_frechet_distance_of_shifted_gaussians_is_the_squared_shift():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(4000, 3))
    assert em.frechet_distance(a, a + np.array([3.0, 0.0, 4.0])) == pytest.approx(25.0, rel=1e-9)


def test_kinetic_features_of_a_horizontal_sine_have_no_vertical_energy():
    f = em.kinetic_features(sine_motion(axis=1)).reshape(22, 3)
    assert np.all(f[:, 1] < 1e-12)  # vertical kinetic energy
    assert f[5, 0] == pytest.approx(0.5 * (0.1 * 2 * np.pi) ** 2 / 2, rel=0.02)  # mean of v^2/2 = (A w)^2 / 4


def test_mixture_nll_matches_scipy_for_one_component_and_for_duplicates():
    rng = np.random.default_rng(3)
    mu = rng.normal(size=(5, 1, 66))
    sigma = rng.uniform(0.1, 0.5, size=(5, 1, 66))
    x = rng.normal(size=(5, 66))
    expected = -norm.logpdf(x, mu[:, 0], sigma[:, 0]).sum(axis=1)
    assert np.allclose(em.mixture_nll(np.zeros((5, 1)), mu, sigma, x), expected)
    # two equal components with any weights are the same density
    dup = em.mixture_nll(rng.normal(size=(5, 2)), np.repeat(mu, 2, 1), np.repeat(sigma, 2, 1), x)
    assert np.allclose(dup, expected)


def test_nll_in_metres_is_the_unit_nll_plus_the_log_jacobian():
    rng = np.random.default_rng(4)
    lo, hi = -rng.uniform(0.1, 1, 66), rng.uniform(0.1, 1, 66)
    span = hi - lo
    mu_u, sig_u, x_u = rng.uniform(0, 1, 66), rng.uniform(0.01, 0.1, 66), rng.uniform(0, 1, 66)
    nll_u = em.mixture_nll(np.zeros((1, 1)), mu_u[None, None], sig_u[None, None], x_u[None])[0]
    nll_m = -norm.logpdf(lo + x_u * span, lo + mu_u * span, sig_u * span).sum()
    assert nll_u + em.log_jacobian_m(lo, hi) == pytest.approx(nll_m, rel=1e-9)


def test_constant_velocity_is_exact_on_linear_motion_and_hold_is_off_by_one_step():
    t = np.arange(50)[:, None]
    units = 0.01 * t * np.ones((1, 66))
    assert np.allclose(em.baseline_errors(units, "constant_velocity"), 0.0)
    assert np.allclose(em.baseline_errors(units, "hold"), 0.01)
    with pytest.raises(ValueError):
        em.baseline_errors(units, "oracle")


def test_gaussian_nll_matches_scipy_and_std_is_floored():
    rng = np.random.default_rng(5)
    e = rng.normal(0.1, 0.2, size=(1000, 4))
    mean, std = em.fit_gaussian(e)
    assert np.allclose(em.gaussian_nll(e, mean, std), -norm.logpdf(e, mean, std).sum(axis=1))
    _, std0 = em.fit_gaussian(np.zeros((10, 2)))
    assert np.all(std0 == em.BASELINE_MIN_STD)


def test_lagged_correlation_finds_the_lag_and_is_undefined_for_silence():
    rng = np.random.default_rng(6)
    f = rng.normal(size=300)
    m = np.concatenate([np.zeros(9), f[:-9]])  # the body answers 9 frames later
    assert measures.lagged_correlation(f, m, 9) == pytest.approx(1.0)
    assert abs(measures.lagged_correlation(f, m, 0)) < 0.2
    assert measures.lagged_correlation(np.zeros(300), m, 9) is None


def test_stability_tells_a_dancing_body_from_a_frozen_and_an_exploding_one():
    lo = np.full(66, -1.0)
    hi = np.full(66, 1.0)
    dance = sine_motion(seconds=30)
    ref = em.mean_speeds(dance)["body"]
    ok = em.stability(dance, lo, hi, ref)
    assert ok["stable"] and ok["in_range_fraction"] == 1.0 and ok["frozen_windows"] == 0
    frozen = em.stability(np.repeat(dance[:1], 900, axis=0), lo, hi, ref)
    assert not frozen["stable"] and frozen["frozen_windows"] == 3
    blown = dance.copy()
    blown[600:] *= np.linspace(1, 100, 300)[:, None, None]
    bad = em.stability(blown, lo, hi, ref)
    assert not bad["stable"] and bad["exploded"] and bad["in_range_fraction"] < 1.0
    nan = dance.copy()
    nan[-1, 0, 0] = np.nan
    assert em.stability(nan, lo, hi, ref)["exploded"]


def test_first_bad_frame_is_when_a_run_first_leaves_the_range_or_folds():
    """first_bad_s: the run's length for a body that never leaves; else the time of the first frame
    out of the coordinate range (with its margin) or breaking the body rule, even if it comes back."""
    from engine.plausibility import fit_body_range, limits
    from engine.skeleton import INDEX
    lo, hi = np.full(66, -1.0), np.full(66, 1.0)
    dance = sine_motion(seconds=30)
    ref = em.mean_speeds(dance)["body"]
    assert em.stability(dance, lo, hi, ref)["first_bad_s"] == pytest.approx(30.0)
    out = dance.copy()
    out[450:460, 3, 0] = 5.0  # 15 s in, one joint 5 m out for a third of a second, then back
    assert em.stability(out, lo, hi, ref)["first_bad_s"] == pytest.approx(15.0)
    out[300, 5, 2] = np.nan  # 10 s in, a non-finite frame
    assert em.stability(out, lo, hi, ref)["first_bad_s"] == pytest.approx(10.0)
    bounds = limits(fit_body_range(dance))
    folded = dance.copy()
    folded[600:, INDEX["head"]] = folded[600:, INDEX["root"]]  # 20 s in, the head drops to the pelvis
    run = em.stability(folded, lo, hi, ref, body_bounds=bounds)
    assert run["first_bad_s"] == pytest.approx(20.0) and run["collapsed_fraction"] == pytest.approx(1 / 3)
    assert em.stability(folded, lo, hi, ref)["first_bad_s"] == pytest.approx(30.0)  # without the body rule


def test_spread_drops_undefined_values():
    s = em.spread([1.0, None, 3.0, float("nan")])
    assert s["n"] == 2 and s["mean"] == 2.0 and s["std"] == pytest.approx(np.sqrt(2))
    assert em.spread([None])["mean"] is None


def test_the_couplings_and_evaluate_share_one_correlation_and_one_speed():
    """coupling_r is export.measures.pearson at its lag (0 where pearson is undefined), and the body
    speed of the couplings is evaluate's mean joint speed: one convention each."""
    rng = np.random.default_rng(2)
    motion = np.cumsum(rng.normal(0, 0.01, size=(400, 22, 3)), axis=0)
    feats = np.abs(rng.normal(0.5, 0.2, size=(400, 3)))
    r = measures.coupling_r(motion, feats, "body_speed", "pulse_clarity", lag_s=0.3, valid_from=0)
    m = measures.smooth(measures.body_speed(motion))
    assert r == measures.lagged_correlation(feats[:, 0], m, 9)
    assert np.array_equal(measures.body_speed(motion), em.joint_speed(motion).mean(axis=1))
    assert measures.coupling_r(motion, np.zeros((400, 3)), "body_speed", "pulse_clarity") == 0.0
    assert measures.pearson(np.ones(50), rng.normal(size=50)) is None
