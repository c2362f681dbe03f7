"""The mixture sampler against the mixture it samples (docs/contract.md, "Sampling")."""

from __future__ import annotations

import numpy as np
import pytest

from engine.sampler import MixtureSampler, warm_up

K, D = 3, 66
N_DRAWS = 20_000  # dancers in one batch: one draw each from its own stream
SE_BOUND = 5.0  # standard errors: a false failure per dimension has probability ~6e-7


def softmax(x):
    e = np.exp(x - x.max())
    return e / e.sum()


def separated_mixture(batch):
    """Components far apart (means 0, 10, 20) so a draw's component is read off its position."""
    rng = np.random.default_rng(3)
    mu = np.zeros((K, D), np.float32)
    for k in range(K):
        mu[k] = 10.0 * k + rng.uniform(-0.5, 0.5, D)
    sigma = rng.uniform(0.2, 1.0, (K, D)).astype(np.float32)
    pi = np.array([0.3, -0.2, 0.6], np.float32)
    return (np.broadcast_to(pi, (batch, K)).copy(), np.broadcast_to(mu, (batch, K, D)).copy(),
            np.broadcast_to(sigma, (batch, K, D)).copy())


def component_of(draws):
    return np.clip(np.rint(draws.mean(axis=1) / 10.0), 0, K - 1).astype(int)


@pytest.fixture(scope="module")
def batch_inputs():
    warm_up()
    return separated_mixture(N_DRAWS)


@pytest.mark.parametrize("temperature", [1.0, 0.5, 2.0])
def test_component_frequencies_match_softmax_of_pi_over_temperature(batch_inputs, temperature):
    pi, mu, sigma = batch_inputs
    draws = MixtureSampler(seed=11, batch=N_DRAWS).sample(pi, mu, sigma, temperature=temperature).copy()
    freq = np.bincount(component_of(draws), minlength=K) / N_DRAWS
    p = softmax(pi[0].astype(np.float64) / temperature)
    se = np.sqrt(p * (1 - p) / N_DRAWS)
    assert np.all(np.abs(freq - p) < SE_BOUND * se), (freq, p)


@pytest.mark.parametrize("sigma_temperature", [1.0, 0.25])
def test_per_component_mean_and_variance_match_the_mixture(batch_inputs, sigma_temperature):
    pi, mu, sigma = batch_inputs
    draws = MixtureSampler(seed=5, batch=N_DRAWS).sample(pi, mu, sigma, sigma_temperature=sigma_temperature)
    draws = draws.astype(np.float64)
    comp = component_of(draws)
    for k in range(K):
        x = draws[comp == k]
        n = len(x)
        assert n > 1000
        sd = sigma[0, k].astype(np.float64) * np.sqrt(sigma_temperature)
        mean_err = np.abs(x.mean(axis=0) - mu[0, k])
        assert np.all(mean_err < SE_BOUND * sd / np.sqrt(n)), k
        var_rel_err = np.abs(x.var(axis=0, ddof=1) / sd ** 2 - 1.0)
        assert np.all(var_rel_err < SE_BOUND * np.sqrt(2.0 / (n - 1))), k


@pytest.mark.parametrize("temperature", [0.0, 1e-9, -1.0, float("nan")])
def test_temperature_at_or_below_zero_picks_the_most_likely_component(temperature):
    pi = np.array([[1.0, 1.1, 0.9]] * 500, np.float32)  # close logits: any real sampling would mix
    mu = np.broadcast_to(np.arange(K, dtype=np.float32)[:, None] * 10, (500, K, D)).copy()
    sigma = np.ones((500, K, D), np.float32)
    draws = MixtureSampler(seed=1, batch=500).sample(pi, mu, sigma, temperature=temperature)
    assert np.all(component_of(draws) == 1)


def test_small_positive_temperature_approaches_argmax():
    pi = np.array([[0.0, 0.1, -0.1]] * 2000, np.float32)
    mu = np.broadcast_to(np.arange(K, dtype=np.float32)[:, None] * 10, (2000, K, D)).copy()
    draws = MixtureSampler(seed=2, batch=2000).sample(pi, mu, np.ones_like(mu), temperature=1e-3)
    assert np.all(component_of(draws) == 1)  # p(other) ~ exp(-100)


def test_sigma_temperature_zero_returns_the_chosen_mean_exactly(batch_inputs):
    pi, mu, sigma = (a[:300] for a in batch_inputs)
    draws = MixtureSampler(seed=4, batch=300).sample(pi, mu, sigma, sigma_temperature=0.0)
    comp = component_of(draws)
    assert np.array_equal(draws, mu[np.arange(300), comp])
    assert len(set(comp)) == K  # the component is still sampled


def test_same_seed_reproduces_and_reset_restarts_the_stream():
    pi, mu, sigma = separated_mixture(2)
    a, b, c = MixtureSampler(seed=7, batch=2), MixtureSampler(seed=7, batch=2), MixtureSampler(seed=8, batch=2)
    seq_a = [a.sample(pi, mu, sigma).copy() for _ in range(5)]
    seq_b = [b.sample(pi, mu, sigma).copy() for _ in range(5)]
    seq_c = [c.sample(pi, mu, sigma).copy() for _ in range(5)]
    assert all(np.array_equal(x, y) for x, y in zip(seq_a, seq_b))
    assert not any(np.array_equal(x, y) for x, y in zip(seq_a, seq_c))
    a.reset()
    assert np.array_equal(a.sample(pi, mu, sigma), seq_a[0])


def test_changing_temperature_does_not_shift_the_stream():
    pi, mu, sigma = separated_mixture(1)
    a, b = MixtureSampler(seed=9), MixtureSampler(seed=9)
    a.sample(pi, mu, sigma, sigma_temperature=0.0)
    b.sample(pi, mu, sigma, temperature=0.3)
    assert np.array_equal(a.sample(pi, mu, sigma), b.sample(pi, mu, sigma))


def test_dancers_in_a_batch_have_independent_streams_that_ignore_batch_size():
    n_steps = 400
    pi = np.zeros((4, K), np.float32)
    mu = np.zeros((4, K, D), np.float32)
    sigma = np.ones((4, K, D), np.float32)
    four, one = MixtureSampler(seed=3, batch=4), MixtureSampler(seed=3, batch=1)
    rows = np.stack([four.sample(pi, mu, sigma).copy() for _ in range(n_steps)])  # (T, 4, D)
    solo = np.stack([one.sample(pi[:1], mu[:1], sigma[:1]).copy() for _ in range(n_steps)])
    assert np.array_equal(rows[:, 0], solo[:, 0])  # dancer 0's stream is the same in any batch
    flat = rows.transpose(1, 0, 2).reshape(4, -1).astype(np.float64)
    corr = np.corrcoef(flat)
    bound = SE_BOUND / np.sqrt(flat.shape[1])
    assert np.all(np.abs(corr[np.triu_indices(4, 1)]) < bound), corr
    assert np.all(np.abs(flat.mean(axis=1)) < bound) and np.all(np.abs(flat.std(axis=1) - 1) < 0.02)


def test_nan_inputs_do_not_crash_and_are_flagged_per_dancer():
    pi, mu, sigma = separated_mixture(4)
    pi[1, 0] = np.nan
    mu[2, :, 5] = np.nan
    sigma[3, :, 7] = np.inf
    sampler = MixtureSampler(seed=0, batch=4)
    out = sampler.sample(pi, mu, sigma)
    assert np.all(np.isfinite(out))
    assert sampler.last_bad.tolist() == [False, True, True, True]
    assert sampler.any_bad
    assert sampler.sample(pi, mu, sigma, sigma_temperature=0.0)[2, 5] == 0.5  # UNIT_MID for a NaN mean
    pi[:] = np.nan
    out = sampler.sample(pi, mu, sigma, sigma_temperature=0.0)
    assert np.array_equal(out[0], mu[0, 0])  # no usable logit: component 0
    pi[:] = 0.0
    sampler.sample(pi, separated_mixture(4)[1], separated_mixture(4)[2])
    assert not sampler.any_bad  # the flag describes the last draw only


def test_minus_infinity_logit_is_a_zero_weight_not_an_error():
    pi, mu, sigma = separated_mixture(2000)
    pi[:, 2] = -np.inf
    sampler = MixtureSampler(seed=0, batch=2000)
    comp = component_of(sampler.sample(pi, mu, sigma))
    assert not sampler.any_bad and not np.any(comp == 2) and np.any(comp == 1)


def test_extreme_logits_do_not_overflow():
    pi, mu, sigma = separated_mixture(100)
    pi[:] = np.array([3e4, -3e4, 2.9e4], np.float32)
    comp = component_of(MixtureSampler(seed=0, batch=100).sample(pi, mu, sigma, temperature=1.0))
    assert np.all(comp == 0)  # exp(-1000) for the runner-up


def test_shape_mismatch_is_a_clear_error():
    pi, mu, sigma = separated_mixture(2)
    with pytest.raises(ValueError, match="batch 3"):
        MixtureSampler(batch=3).sample(pi, mu, sigma)


def test_float64_inputs_are_accepted_and_output_is_float32():
    pi, mu, sigma = separated_mixture(1)
    out = MixtureSampler(seed=0).sample(pi.astype(np.float64), mu.astype(np.float64), sigma.astype(np.float64))
    assert out.dtype == np.float32 and out.shape == (1, D)
