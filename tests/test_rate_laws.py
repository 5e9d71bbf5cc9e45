"""The rate laws' own pieces (`sampling.AbstractRates`): standardized draws and their map to rates
against scipy.stats, the conditional law of ω_t given θ against quadrature of the joint density
along the ray and against the marginal law, pathwise gradients against finite differences, and
the errors. (``sample`` itself: tests/test_sampling_statistics.py; the estimators built on these
pieces: tests/test_design.py.)"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
from scipy import stats

import nanosat_jax  # noqa: F401  (float64)
from nanosat_jax import design as D
from nanosat_jax.rate_noise import RateNoise
from nanosat_jax.sampling import AbstractRates, NormalRates, RayleighRates, SeparationSampler, UniformRates

N = 20_000  # every draw of the file has N rows: a random draw compiles once per shape
KEY = jax.random.key(11)
LAWS = {
    "normal": NormalRates(2e-3, 4e-3, 7e-3),  # σy ≠ σz: the conditional law depends on θ
    "uniform": UniformRates(2e-3, 8e-3, 5e-3),
    "rayleigh": RayleighRates(5e-3, 2e-3),
}


def _rates(name, key=KEY, n=N):
    law = LAWS[name]
    return np.asarray(law.from_standard(law.standard_draws(key, n)))


@pytest.mark.parametrize("name", ["normal", "uniform"])
def test_standard_draws_give_the_component_laws(name):
    law = LAWS[name]
    w = _rates(name)
    if name == "normal":
        marginals = [stats.norm(scale=s) for s in (2e-3, 4e-3, 7e-3)]
    else:
        marginals = [stats.uniform(loc=-h, scale=2 * h) for h in (2e-3, 8e-3, 5e-3)]
    for i, m in enumerate(marginals):
        assert stats.kstest(w[:, i], m.cdf).pvalue > 1e-3
    # Independent components: no correlation beyond sampling noise (|r| ≲ 4/√N).
    assert np.all(np.abs(np.corrcoef(w.T)[np.triu_indices(3, 1)]) < 4 / np.sqrt(N))
    # These two laws scale the very draws of ``sample`` (the same key gives the same rates).
    np.testing.assert_array_equal(w, law.sample(KEY, N))


def test_rayleigh_standard_draws_give_magnitude_direction_and_axial_laws():
    w = _rates("rayleigh")
    assert stats.kstest(w[:, 0], stats.norm(scale=2e-3).cdf).pvalue > 1e-3
    assert stats.kstest(np.hypot(w[:, 1], w[:, 2]), stats.rayleigh(scale=5e-3).cdf).pvalue > 1e-3
    assert stats.kstest(np.arctan2(w[:, 2], w[:, 1]), stats.uniform(loc=-np.pi, scale=2 * np.pi).cdf).pvalue > 1e-3


@pytest.mark.parametrize("name", sorted(LAWS))
def test_standard_draws_are_parameter_free_and_are_what_rate_noise_draws(name):
    law = LAWS[name]
    other = jax.tree.map(lambda x: 3.0 * x, law)
    e = law.standard_draws(KEY, N)
    np.testing.assert_array_equal(e, other.standard_draws(KEY, N))
    draws = RateNoise.draw(SeparationSampler(law, alpha0_range=(0.0, 0.5)), KEY, N)
    np.testing.assert_array_equal(draws.noise, law.standard_draws(jax.random.split(KEY, 3)[0], N))
    np.testing.assert_array_equal(draws.omega(law), law.from_standard(draws.noise))


@pytest.mark.parametrize("name", sorted(LAWS))
def test_conditional_direction_is_the_direction_of_the_rates(name):
    law = LAWS[name]
    e = law.standard_draws(KEY, N)
    w = np.asarray(law.from_standard(e))
    wx, c, s, _ = law.conditional_transverse(e)
    wx2, theta, _ = law.conditional_direction(e)
    wt = np.hypot(w[:, 1], w[:, 2])
    np.testing.assert_array_equal(wx, w[:, 0])
    np.testing.assert_array_equal(wx2, w[:, 0])
    np.testing.assert_allclose(np.stack([wt * c, wt * s]), w[:, 1:].T, rtol=0, atol=1e-17)
    np.testing.assert_allclose(np.stack([np.cos(theta), np.sin(theta)]), np.stack([c, s]), rtol=0, atol=1e-14)
    if name == "rayleigh":  # the drawn angle itself, in [0, 2π)
        np.testing.assert_array_equal(theta, 2 * np.pi * e[:, 2])


def _ray_cdf(density, theta, r, r_hi):
    """P(ω_t ≤ r | θ) from the joint density of (ωy, ωz) along the ray at θ (Jacobian ρ)."""
    g = lambda rho: rho * density(rho * np.cos(theta), rho * np.sin(theta))  # noqa: E731
    total = scipy.integrate.quad(g, 0.0, r_hi, epsabs=0, epsrel=1e-12, limit=200)[0]
    return np.array([scipy.integrate.quad(g, 0.0, x, epsabs=0, epsrel=1e-12, limit=200)[0] for x in r]) / total


THETAS = np.array([0.3, 1.2, 2.0, 3.5, 5.5])  # every quadrant, away from the axes


def test_normal_conditional_cdf_is_the_joint_density_along_the_ray():
    law = LAWS["normal"]
    sy, sz = 4e-3, 7e-3
    density = lambda y, z: stats.norm.pdf(y, scale=sy) * stats.norm.pdf(z, scale=sz)  # noqa: E731
    r = np.array([0.5e-3, 2e-3, 5e-3, 9e-3, 15e-3])
    for scale in (0.4, 2.7):  # the draw's own magnitude must not matter, only its direction
        e = np.stack([np.full(THETAS.shape, 0.3), scale * np.cos(THETAS) / sy, scale * np.sin(THETAS) / sz], axis=1)
        _, c, s, cdf = law.conditional_transverse(e)
        np.testing.assert_allclose(np.stack([c, s]), np.stack([np.cos(THETAS), np.sin(THETAS)]), rtol=0, atol=1e-15)
        got = np.asarray(jax.vmap(cdf)(r[:, None] * np.ones(THETAS.shape)))  # (r, θ)
        want = np.stack([_ray_cdf(density, th, r, 0.2) for th in THETAS], axis=1)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_uniform_conditional_cdf_is_the_joint_density_along_the_ray():
    law = LAWS["uniform"]
    wy, wz = 8e-3, 5e-3
    rho = np.linspace(0.0, np.hypot(wy, wz), 400_001)  # the rectangle's edge is a jump: a fine grid
    for th in THETAS:
        inside = (np.abs(rho * np.cos(th)) <= wy) & (np.abs(rho * np.sin(th)) <= wz)
        mass = scipy.integrate.cumulative_trapezoid(rho * inside, rho, initial=0.0)
        t = 0.6 / max(abs(np.cos(th)) / wy, abs(np.sin(th)) / wz)  # a draw inside, at 60 % of the edge
        e = np.array([[0.1, t * np.cos(th) / wy, t * np.sin(th) / wz]])
        _, c, s, cdf = law.conditional_transverse(e)
        np.testing.assert_allclose([c[0], s[0]], [np.cos(th), np.sin(th)], rtol=0, atol=1e-15)
        r = rho[::20_000]
        np.testing.assert_allclose(np.asarray(jax.vmap(cdf)(r[:, None]))[:, 0], mass[::20_000] / mass[-1],
                                   rtol=0, atol=5e-5)


def test_rayleigh_conditional_cdf_is_rayleigh_whatever_the_direction():
    law = LAWS["rayleigh"]
    e = law.standard_draws(KEY, N)
    r = np.array([1e-3, 5e-3, 12e-3])
    _, _, _, cdf = law.conditional_transverse(e)
    got = np.asarray(jax.vmap(cdf)(r[:, None] * np.ones(N)))
    np.testing.assert_allclose(got, np.repeat(stats.rayleigh(scale=5e-3).cdf(r)[:, None], N, axis=1), rtol=1e-13)


@pytest.mark.parametrize("name", sorted(LAWS))
def test_conditional_cdfs_average_to_the_marginal_law_of_the_magnitude(name):
    """E_θ[F(r | θ)] = P(ω_t ≤ r): the mean of the draws' conditional CDFs against the empirical
    CDF of ω_t from independent ``sample`` draws, within 5 standard errors."""
    law = LAWS[name]
    _, _, _, cdf = law.conditional_transverse(law.standard_draws(KEY, N))
    m = 10 * N  # ten independent blocks of N (one compiled shape)
    w = np.concatenate([np.asarray(law.sample(jax.random.fold_in(jax.random.key(99), i), N)) for i in range(10)])
    wt = np.sort(np.hypot(w[:, 1], w[:, 2]))
    for q in (0.1, 0.5, 0.9):
        r = np.quantile(wt, q)
        f = np.asarray(cdf(r))
        ecdf = np.searchsorted(wt, r, side="right") / m
        se = np.sqrt(ecdf * (1 - ecdf) / m + f.var() / N)
        assert abs(f.mean() - ecdf) < 5 * se, (q, f.mean(), ecdf, se)


@pytest.mark.parametrize("name, make, params", [
    ("normal", NormalRates, (2e-3, 4e-3, 7e-3)),
    ("uniform", UniformRates, (2e-3, 8e-3, 5e-3)),
    ("rayleigh", RayleighRates, (5e-3, 2e-3)),
])
def test_reparametrized_means_have_pathwise_gradients(name, make, params):
    """d/dθ of a smooth mean of the rates plus the mean conditional CDF at a fixed r, by autodiff
    and by central differences on the same standardized draws."""
    e = LAWS[name].standard_draws(KEY, N)

    def f(p):
        law = make(*p)
        w = law.from_standard(e)
        return jnp.mean(jnp.sqrt(jnp.sum(w * w, axis=1))) + jnp.mean(law.conditional_transverse(e)[3](4e-3))

    p = jnp.asarray(params)
    g = jax.grad(f)(p)
    for i in range(len(params)):
        h = 1e-6 * params[i]
        fd = (f(p.at[i].add(h)) - f(p.at[i].add(-h))) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-6)
    # The module itself differentiates (its parameters are the pytree leaves).
    gm = jax.grad(lambda law: f(jnp.stack(jax.tree.leaves(law))))(make(*params))
    np.testing.assert_allclose(np.stack(jax.tree.leaves(gm)), g, rtol=1e-14)


def test_transverse_sigma_of_each_law():
    assert float(RayleighRates(5e-3, 2e-3).transverse_sigma()) == 5e-3
    assert float(D.planar_sigma(NormalRates(1e-3, 4e-3, 4e-3))) == 4e-3
    with pytest.raises(ValueError, match="sigma_y.*sigma_z"):
        LAWS["normal"].transverse_sigma()
    # Inside a trace the values are unknown: no check (the caller validated them).
    assert float(jax.jit(lambda law: law.transverse_sigma())(LAWS["normal"])) == 4e-3
    with pytest.raises(TypeError, match="UniformRates"):
        D.planar_sigma(LAWS["uniform"])


class _Other(eqx.Module):
    """A rate sampler that is no `AbstractRates`."""

    sigma: float = 1e-3

    def sample(self, key, n):
        return self.sigma * jax.random.normal(key, (n, 3))


def test_unknown_samplers_and_incomplete_laws_raise_type_error():
    msg = "no conditional law for rate sampler _Other"
    with pytest.raises(TypeError, match=msg):
        RateNoise.draw(SeparationSampler(_Other()), KEY, N)
    draws = RateNoise.draw(SeparationSampler(LAWS["normal"]), KEY, N)
    for method in (draws.omega, draws.states, draws.transverse, draws.direction):
        with pytest.raises(TypeError, match=msg):
            method(_Other())
    with pytest.raises(TypeError, match="_Other"):
        D.planar_sigma(_Other())
    with pytest.raises(TypeError):
        AbstractRates()

    class Incomplete(AbstractRates):
        def sample(self, key, n):
            return jnp.zeros((n, 3))

    with pytest.raises(TypeError):
        Incomplete()
