"""Differentiable design: estimators vs plain Monte Carlo, gradients vs finite differences, the
design parametrization, the planar lifetime (the optimiser itself: tests/test_optimise.py)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import nanosat_jax  # noqa: F401  (float64)
from nanosat_jax import design as D
from nanosat_jax import probability as P
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.orbit import circular_velocity, dynamic_pressure, gravity
from nanosat_jax.presets import samsat_qb50_like
from nanosat_jax.sampling import NormalRates, RayleighRates, SeparationSampler, UniformRates

ATM = USSA76()
H = 300e3
SAT = samsat_qb50_like()  # a(300 km) ≈ −2.5e-5 s⁻²
DEG = np.pi / 180


N = 50_000  # one block of `plain_monte_carlo`: every α_max evaluation shares one compilation


@eqx.filter_jit
def _alpha_max_of(satellite, states):
    return states.oscillation(satellite, H, ATM).alpha_max


@jax.jit
def _point_mass_probability(alpha_star, alpha0, psi, wx, w):
    """Closed-form P(α_max ≤ α*) per draw with a point mass at its own ω_t as conditional law."""
    wt = jnp.hypot(w[:, 1], w[:, 2])
    R = SAT.Jx * wx / SAT.Jn
    a = SAT.restoring_coefficient(H, ATM)
    return P.conditional_probability(alpha_star, alpha0, psi, R, a, lambda r: (wt <= r).astype(float))


def _amax(states):
    """Closed-form α_max of separation states (rad), in blocks of N (the compiled shape)."""
    out = []
    for i in range(0, states.alpha0.shape[0], N):
        block = jax.tree.map(lambda x: x[i : i + N], states)
        out.append(np.asarray(_alpha_max_of(SAT, block)))
    return np.concatenate(out)


@pytest.mark.parametrize(
    "rates, alpha0_range",
    [
        (NormalRates(1e-3, 4e-3, 6e-3), (0.0, 60 * DEG)),
        (UniformRates(2e-3, 8e-3, 6e-3), (0.0, 30 * DEG)),
    ],
)
def test_conditional_law_is_exact_per_draw(rates, alpha0_range):
    """With a point mass at each draw's own ω_t as 'conditional law', the closed form must return
    exactly the indicator α_max ≤ α* of the closed-form oscillation (incl. the corner α* ≈ π)."""
    sampler = SeparationSampler(rates, alpha0=5 * DEG, alpha0_range=alpha0_range)
    draws = P.RateNoise.draw(sampler, jax.random.key(3), N)
    amax = _amax(draws.states(rates))
    wx, th, _ = draws.direction(rates)
    for alpha_star in (20 * DEG, 60 * DEG, 120 * DEG, 175 * DEG):
        p = _point_mass_probability(alpha_star, draws.alpha0, th - draws.phi0, wx, draws.omega(rates))
        assert np.sum(np.asarray(p) != (amax <= alpha_star)) == 0


@pytest.mark.parametrize(
    "rates, alpha0_range, alpha_star",
    [
        (NormalRates(2e-3, 6e-3, 6e-3), None, 30 * DEG),
        (NormalRates(1e-3, 4e-3, 8e-3), (0.0, 40 * DEG), 90 * DEG),
        (UniformRates(2e-3, 1e-2, 8e-3), (0.0, 30 * DEG), 150 * DEG),
    ],
)
def test_probability_matches_plain_monte_carlo(rates, alpha0_range, alpha_star):
    sampler = SeparationSampler(rates, alpha0=5 * DEG, alpha0_range=alpha0_range)
    draws = P.RateNoise.draw(sampler, jax.random.key(0), 20_000)
    p, se = P.stabilization_probability(SAT, draws, rates, alpha_star, H, ATM)
    mc = P.plain_monte_carlo(SAT, sampler, jax.random.key(11), 2 * N, alpha_star, H, ATM)
    assert 0.02 < mc["p"] < 0.98
    assert abs(float(p) - mc["p"]) < 2 * np.hypot(float(se), mc["p_se"])
    # Rao–Blackwellization: the conditional estimator is far less noisy than the indicator.
    assert float(se) * np.sqrt(20_000) < 0.8 * mc["p_se"] * np.sqrt(2 * N)


def test_planar_fast_path_is_the_planar_limit():
    sigma = 5e-3
    rates = NormalRates(0.0, sigma, sigma)
    draws = P.RateNoise.draw(SeparationSampler(rates, alpha0=0.0), jax.random.key(1), 256)
    a = SAT.restoring_coefficient(H, ATM)
    estimate = jax.jit(lambda alpha_star: P.stabilization_probability(SAT, draws, rates, alpha_star, H, ATM))  # one compilation
    for alpha_star in (10 * DEG, 45 * DEG, 120 * DEG):
        p, se = estimate(alpha_star)
        np.testing.assert_allclose(float(p), float(P.planar_probability(alpha_star, a, sigma)), rtol=1e-12)
        assert float(se) < 1e-14  # exact: nothing left to average in the planar limit
    # The design rule makes the planar law equal p*.
    a_req = P.planar_required_a(30 * DEG, 0.9, sigma)
    np.testing.assert_allclose(float(P.planar_probability(30 * DEG, -a_req, sigma)), 0.9, rtol=1e-13)
    assert float(P.planar_probability(30 * DEG, 1e-5, sigma)) == 0.0  # unstable: never within α*


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_gradients_match_finite_differences():
    """AD of the conditional-MC P, E[β̄] and the 90 % quantile (here in the α* ≈ 175° corner) vs
    central differences of the same estimators (common random numbers), w.r.t. the satellite
    (m0, Jx) and a common factor on the rate σ's."""
    sampler = SeparationSampler(NormalRates(2e-3, 6e-3, 6e-3), alpha0_range=(0.0, 20 * DEG))
    draws = P.RateNoise.draw(sampler, jax.random.key(2), 4000)

    def quantities(x):
        sat = eqx.tree_at(lambda t: (t.m0, t.Jx), SAT, (x[0], x[1]))
        rates = NormalRates(2e-3 * x[2], 6e-3 * x[2], 6e-3 * x[2])
        return jnp.stack([
            P.stabilization_probability(sat, draws, rates, 40 * DEG, H, ATM)[0],
            P.expected_beta(sat, draws, rates, H, ATM)[0] * 10,
            P.quantile(sat, draws, rates, 0.9, H, ATM),
        ])  # fmt: skip

    # One compilation serves the Jacobian and the shifted evaluations.
    value_and_jac = jax.jit(lambda x: (quantities(x), jax.jacfwd(quantities)(x)))
    x0 = jnp.array([float(SAT.m0), float(SAT.Jx), 1.0])
    jac = np.asarray(value_and_jac(x0)[1])
    for i, h in enumerate((1e-5, 1e-7, 1e-5)):
        e = jnp.zeros(3).at[i].set(h)
        fd = np.asarray((value_and_jac(x0 + e)[0] - value_and_jac(x0 - e)[0]) / (2 * h))
        np.testing.assert_allclose(jac[:, i], fd, rtol=2e-4, atol=1e-9 * np.abs(jac).max())
    assert np.all(np.abs(jac[:, 0]) > 0) and np.all(np.abs(jac[:, 2]) > 0)


def test_probability_gradient_matches_plain_mc_differences():
    """dP/dσ of the conditional estimator vs a large CRN plain (indicator) Monte Carlo difference."""
    alpha_star = 45 * DEG
    sampler = SeparationSampler(NormalRates(2e-3, 6e-3, 6e-3), alpha0_range=(0.0, 20 * DEG))
    small = P.RateNoise.draw(sampler, jax.random.key(5), 20_000)
    big = P.RateNoise.draw(sampler, jax.random.key(6), 4 * N)
    rates_at = lambda s: NormalRates(2e-3 * s, 6e-3 * s, 6e-3 * s)  # noqa: E731
    estimate = lambda s: P.stabilization_probability(SAT, small, rates_at(s), alpha_star, H, ATM)[0]  # noqa: E731
    # One program gives the estimate and its derivative, at s = 1 and at the shifted s.
    value_and_grad = jax.jit(jax.value_and_grad(estimate))
    est = lambda s: value_and_grad(s)[0]  # noqa: E731
    g = float(value_and_grad(1.0)[1])
    h = 0.05
    up = (_amax(big.states(rates_at(1 + h))) <= alpha_star).astype(float)
    dn = (_amax(big.states(rates_at(1 - h))) <= alpha_star).astype(float)
    diff = (up - dn) / (2 * h)
    fd, fd_se = diff.mean(), diff.std() / np.sqrt(diff.size)
    # Curvature bias of a ±5 % central difference, from the smooth estimator itself.
    bias = abs(float(_fd(est, 1.0, h)) - g)
    assert abs(g - fd) < 2 * fd_se + bias, (g, fd, fd_se, bias)


def test_quantile_matches_empirical_percentile():
    sampler = SeparationSampler(RayleighRates(6e-3, 2e-3))
    draws = P.RateNoise.draw(sampler, jax.random.key(7), 20_000)
    mc = P.plain_monte_carlo(SAT, sampler, jax.random.key(8), 2 * N, np.pi, H, ATM)
    amax = np.sort(np.asarray(mc["alpha_max"]))
    quantile = jax.jit(lambda p: P.quantile(SAT, draws, sampler.rates, p, H, ATM))
    for p in (0.5, 0.9):
        q = float(quantile(p))
        # Binomial 2σ band of the empirical p-quantile.
        k = 2 * np.sqrt(p * (1 - p) * amax.size)
        lo, hi = amax[int(p * amax.size - k)], amax[int(p * amax.size + k)]
        assert lo - 1e-3 <= q <= hi + 1e-3, (p, q, lo, hi)


def test_design_parametrization_is_consistent():
    d = D.CubeSatDesign(cm_x=0.02, deployed_units=0.5, feather_length=0.15, feather_cant=0.4, num=31)

    def along_length(L):
        """The design's (satellite, summary) at feather length L and their tangents along it."""
        return jax.jvp(lambda L: d.replace(feather_length=L).evaluate(), (L,), (jnp.ones_like(L),))

    # One program (run eagerly, the chain compiles dozens of small programs and summarize twice).
    (sat, summary), (jac, _) = jax.jit(along_length)(jnp.asarray(0.15))
    assert float(sat.mass) == pytest.approx(2.6 + 0.5 * 0.3 + 4 * 2.5 * 0.15 * 0.1)
    assert float(sat.l) == pytest.approx(3.5 * 0.1135)
    assert float(summary.margin) > 0 and float(sat.m0) < 0
    # One variable moves the whole chain: feather length → mass, m0, β series and inertia.
    for name in ("mass", "Jx", "Jn", "m0"):
        assert abs(float(getattr(jac, name))) > 0, name
    assert np.all(np.abs(np.asarray(jac.ballistic_coeffs)) > 0)
    assert float(d.cm_offset()) == pytest.approx(0.02 - 0.25 * 0.1135)


def test_planar_lifetime():
    sampler = SeparationSampler(NormalRates(1e-3, 3e-3, 3e-3))
    draws = P.RateNoise.draw(sampler, jax.random.key(13), 256)

    def life(m0, s):
        sat = eqx.tree_at(lambda t: t.m0, SAT, m0)
        rates = NormalRates(1e-3 * s, 3e-3 * s, 3e-3 * s)
        return D.planar_lifetime(sat, draws, rates, ATM, H, 250e3, n_heights=26)

    f = jax.jit(lambda x: jax.jvp(life, (x[0], x[1]), (jnp.asarray(1.0), jnp.asarray(0.0))))
    m0 = float(SAT.m0)
    t, dt = f(jnp.array([m0, 1.0]))
    h = 1e-4
    fd = (f(jnp.array([m0 + h, 1.0]))[0] - f(jnp.array([m0 - h, 1.0]))[0]) / (2 * h)
    assert float(dt) == pytest.approx(float(fd), rel=1e-5)
    assert float(dt) < 0  # a larger restoring torque (m0 more negative) lowers β̄: longer life
    # Vanishing rates: α_max ≡ 0, so the lifetime is the plain eq. (2) integral with β(0).
    t0 = float(f(jnp.array([m0, 1e-7]))[0])
    beta0 = float(SAT.ballistic_coefficient(0.0))
    speed = lambda h: 2 * beta0 * float(dynamic_pressure(h, ATM) * circular_velocity(h) / gravity(h))  # noqa: E731
    ref = scipy.integrate.quad(lambda h: 1 / speed(h), 250e3, H, limit=200)[0]
    assert t0 == pytest.approx(ref, rel=2e-3)
    assert float(t) < t0
