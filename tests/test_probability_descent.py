"""P(α_max(H*) ≤ α*) below the separation altitude: conditional MC through the adiabatic descent
against plain Monte Carlo on `descent.track`, its H* = H limit, its gradients, and the descent
only helping."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import nanosat_jax  # noqa: F401  (float64)
from nanosat_jax import probability as P
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.presets import samsat_qb50_like
from nanosat_jax.sampling import NormalRates, SeparationSampler

ATM = USSA76()
H, H_STAR = 300e3, 250e3  # |a| grows 3.2× (a ≈ −1.9e-5 → −5.9e-5 s⁻²)
SAT = samsat_qb50_like()
DEG = np.pi / 180
ALPHA_STAR = 40 * DEG
SIGMA = (2e-3, 6e-3, 6e-3)
SAMPLER = SeparationSampler(NormalRates(*SIGMA), alpha0_range=(0.0, 40 * DEG))
DRAWS = P.RateNoise.draw(SAMPLER, jax.random.key(21), 2000)


def _quantities(x, H_star):
    """P at H_star (traced: one compilation serves every H*) for m0 = x[0] and rates σ · x[1]."""
    sat = eqx.tree_at(lambda t: t.m0, SAT, x[0])
    rates = NormalRates(*(s * x[1] for s in SIGMA))
    return P.descent_probability_samples(sat, DRAWS, rates, ALPHA_STAR, H, H_star, ATM)


@jax.jit
def _value_and_jacobian(x, H_star):
    f = lambda x: P._mean_se(_quantities(x, H_star))[0]  # noqa: E731
    return f(x), jax.jacfwd(f)(x), _quantities(x, H_star)


X0 = jnp.array([float(SAT.m0), 1.0])


def test_descent_estimate_matches_plain_monte_carlo_and_separation_limit():
    p_star_h, jac, samples = _value_and_jacobian(X0, H_STAR)
    se = float(jnp.std(samples) / np.sqrt(samples.size))
    mc = P.plain_monte_carlo(SAT, SAMPLER, jax.random.key(22), 20_000, ALPHA_STAR, H, ATM, block=20_000, H_star=H_STAR)
    assert 0.05 < mc["p"] < 0.95
    assert abs(float(p_star_h) - mc["p"]) < 2 * np.hypot(se, mc["p_se"]), (float(p_star_h), se, mc)
    # H* = H (traced) reproduces the separation-altitude closed form draw by draw, to the
    # rounding of the path's action solve on near-separatrix draws (~1e-6 on 1 draw in 1000).
    p_h, _, samples_h = _value_and_jacobian(X0, H)
    ref = P.probability_samples(SAT, DRAWS, SAMPLER.rates, ALPHA_STAR, H, ATM)
    np.testing.assert_allclose(samples_h, ref, rtol=0, atol=2e-6)
    assert np.mean(np.abs(np.asarray(samples_h - ref)) < 1e-9) > 0.99
    np.testing.assert_allclose(float(P.probability(SAT, DRAWS, SAMPLER.rates, ALPHA_STAR, H, ATM)[0]), float(p_h),
                               rtol=1e-8)
    # The descent only lowers α_max: P(H*) ≥ P(H), draw by draw, and markedly here.
    assert np.all(np.asarray(samples) >= np.asarray(ref) - 1e-12)
    assert float(p_star_h) > float(p_h) + 0.05


def test_descent_gradient_matches_finite_differences():
    """d P(H*)/d(m0, σ scale) vs central differences of the same estimator (common random numbers)."""
    _, jac, _ = _value_and_jacobian(X0, H_STAR)
    jac = np.asarray(jac)
    for i, h in enumerate((1e-5 * abs(float(SAT.m0)), 1e-5)):
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(_value_and_jacobian(X0 + e, H_STAR)[0]) - float(_value_and_jacobian(X0 - e, H_STAR)[0])) / (2 * h)
        np.testing.assert_allclose(jac[i], fd, rtol=1e-5)
    assert jac[0] < 0 and jac[1] < 0  # more restoring torque (m0 more negative) helps, faster rates hurt
