"""Samplers (explicit keys, right laws) and the statistics helpers, against scipy.stats."""

import jax
import numpy as np
import pytest
from scipy import stats

from nanosat_jax import sampling, statistics

N = 20_000  # every draw of the file has N rows: a random draw compiles once per shape


def test_same_key_same_draws_and_different_keys_differ():
    s = sampling.SeparationSampler(sampling.NormalRates.article(0.01), alpha0_range=(0.0, 0.2))
    a = s.sample(jax.random.PRNGKey(3), N)
    b = s.sample(jax.random.PRNGKey(3), N)
    c = s.sample(jax.random.PRNGKey(4), N)
    for x, y in ((a.omega, b.omega), (a.alpha0, b.alpha0), (a.phi0, b.phi0)):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a.omega, c.omega)


@pytest.mark.parametrize(
    "rates, law",
    [
        (sampling.NormalRates(0.1, 0.3, 0.3), lambda i: stats.norm(scale=[0.1, 0.3, 0.3][i]).cdf),
        (sampling.UniformRates(0.1, 0.2, 0.3), lambda i: stats.uniform(loc=-[0.1, 0.2, 0.3][i], scale=2 * [0.1, 0.2, 0.3][i]).cdf),
    ],
)
def test_rate_components_follow_their_law(rates, law):
    omega = np.asarray(rates.sample(jax.random.PRNGKey(0), N))
    for i in range(3):
        assert stats.kstest(omega[:, i], law(i)).pvalue > 1e-3


def test_rayleigh_magnitude_and_uniform_direction():
    omega = np.asarray(sampling.RayleighRates(0.2, 0.05).sample(jax.random.PRNGKey(1), N))
    mag = np.hypot(omega[:, 1], omega[:, 2])
    assert stats.kstest(mag, stats.rayleigh(scale=0.2).cdf).pvalue > 1e-3
    assert stats.kstest(np.arctan2(omega[:, 2], omega[:, 1]), stats.uniform(loc=-np.pi, scale=2 * np.pi).cdf).pvalue > 1e-3
    assert stats.kstest(omega[:, 0], stats.norm(scale=0.05).cdf).pvalue > 1e-3
    # Reparametrized: the draws scale exactly with σ, so d(sample)/dσ = sample/σ.
    g = jax.grad(lambda s: sampling.RayleighRates(s, 0.0).sample(jax.random.PRNGKey(1), N)[:, 1].sum())(0.2)
    np.testing.assert_allclose(g, omega[:, 1].sum() / 0.2 * 1.0, rtol=1e-12)


def test_phi0_uniform_and_alpha0_options():
    s = sampling.SeparationSampler(sampling.NormalRates.article(0.01), alpha0=0.3)
    states = s.sample(jax.random.PRNGKey(2), N)
    np.testing.assert_array_equal(states.alpha0, 0.3)
    assert stats.kstest(np.asarray(states.phi0), stats.uniform(scale=2 * np.pi).cdf).pvalue > 1e-3


@pytest.mark.parametrize(
    "bad",
    [lambda: sampling.NormalRates(-0.1, 0.1, 0.1), lambda: sampling.UniformRates(0.1, np.nan, 0.1),
     lambda: sampling.SeparationSampler(sampling.NormalRates.article(0.1), alpha0=4.0),
     lambda: sampling.SeparationSampler(sampling.NormalRates.article(0.1), alpha0_range=(0.3, 0.1))],
)
def test_bad_sampler_parameters_raise(bad):
    with pytest.raises(ValueError):
        bad()


def test_summary_against_scipy_and_density_estimates_integrate_to_one():
    x = np.random.default_rng(0).gamma(2.0, 1.5, 50_000)
    s = statistics.summarize(x)
    np.testing.assert_allclose(s["mean"], x.mean(), rtol=1e-12)
    np.testing.assert_allclose(s["std"], x.std(ddof=1), rtol=1e-12)
    np.testing.assert_allclose(s["skewness"], stats.skew(x), rtol=1e-10)
    np.testing.assert_allclose(s["excess_kurtosis"], stats.kurtosis(x), rtol=1e-10)
    np.testing.assert_allclose(s["percentiles"]["90"], np.percentile(x, 90), rtol=1e-12)
    grid = np.linspace(-5, 40, 2001)
    kde = statistics.kde_density(x, grid)
    np.testing.assert_allclose(np.trapezoid(kde, grid), 1.0, rtol=1e-4)
    # The KDE tracks the true gamma density where it is smooth.
    mid = (grid > 2) & (grid < 10)
    np.testing.assert_allclose(kde[mid], stats.gamma(2.0, scale=1.5).pdf(grid[mid]), rtol=0.05, atol=2e-3)
    centres, dens = statistics.histogram_density(x, 80)
    np.testing.assert_allclose(np.sum(dens) * (centres[1] - centres[0]), 1.0, rtol=1e-12)
    xs, p = statistics.ecdf(x)
    assert np.all(np.diff(xs) >= 0) and p[-1] == 1.0
    np.testing.assert_allclose(np.interp(3.0, xs, p), stats.gamma(2.0, scale=1.5).cdf(3.0), atol=0.01)
