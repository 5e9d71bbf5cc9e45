"""Estimators below the separation altitude against plain Monte Carlo on `descent.track`:
P(α_max(H*) ≤ α*) by conditional MC through the adiabatic descent, E[β̄](H*) and the α_max
percentiles at H* on the descended draws; their H* = H limits, their gradients against finite
differences, the descent only helping, and a design requirement at H* confirmed by plain MC."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nanosat_jax  # noqa: F401  (float64)
from nanosat_jax import design as D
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
    """(P, dP/dx, the per-draw samples): value and samples are the primal of the forward-mode
    pass, so the estimator is compiled once rather than three times."""

    def f(x):
        samples = _quantities(x, H_star)
        p = jnp.mean(samples)
        return p, (p, samples)

    jac, (value, samples) = jax.jacfwd(f, has_aux=True)(x)
    return value, jac, samples


X0 = jnp.array([float(SAT.m0), 1.0])
N_MC = 20_000


@pytest.fixture(scope="module")
def plain_mc():
    """Independent plain Monte Carlo at H* (fresh samples, `descent.track` on a 2 km grid)."""
    return P.plain_monte_carlo(SAT, SAMPLER, jax.random.key(22), N_MC, ALPHA_STAR, H, ATM, block=N_MC, H_star=H_STAR)


FEW = P.RateNoise.draw(SAMPLER, jax.random.key(5), 256)


@jax.jit
def _threshold(n_iter):
    """`descent_threshold` on FEW after ``n_iter`` secant trips, traced: one compilation serves
    every trip count (the search loop runs a traced number of times)."""
    th = P.descent_threshold(SAT, FEW, NormalRates(*SIGMA), ALPHA_STAR, H, H_STAR, ATM, n_iter=n_iter)
    return th.w_star, th.regular, th.converged, th.residual


def test_threshold_search_reports_convergence():
    """The default trips converge on every regular draw (final Newton step ≤ 1e-9 relative);
    two trips leave ω_t* off by ~1e-4 and every regular draw flagged unconverged."""
    w, regular, ok, residual = map(np.asarray, _threshold(P.DESCENT_ROOT_TRIPS))
    assert regular.sum() > 100 and ok.all()
    assert np.abs(residual[regular]).max() < 1e-12  # α_max(H*; ω_t*) − α*, rad
    w2, _, ok2, _ = map(np.asarray, _threshold(2))
    assert not ok2[regular].any()
    assert np.median(np.abs(w2 - w)[regular] / w[regular]) > 1e-6


def test_estimators_surface_unconverged_draws():
    """Two threshold trips: `stabilization_probability` at H* warns with the count of unconverged
    draws, and ``return_converged`` gives `descent_threshold`'s flags; E[β̄] and the quantile at H*
    give their paths' flags (every solve converges on these draws) and the same values either way."""
    rates = NormalRates(*SIGMA)
    _, regular, ok2, _ = map(np.asarray, _threshold(2))
    kw = dict(H_star=H_STAR, n_iter=2)
    with pytest.warns(UserWarning, match=rf"stabilization_probability: .* did not converge for {(~ok2).sum()} of 256 draws"):
        p2, se2 = P.stabilization_probability(SAT, FEW, rates, ALPHA_STAR, H, ATM, **kw)
    q2, qse2, flags = P.stabilization_probability(SAT, FEW, rates, ALPHA_STAR, H, ATM, return_converged=True, **kw)
    assert flags.shape == (256,) and flags.dtype == bool and (~ok2).sum() > 100
    np.testing.assert_array_equal(flags, ok2)
    assert (float(q2), float(qse2)) == (float(p2), float(se2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # converged: no warning
        b, b_se = P.expected_beta(SAT, FEW, rates, H, ATM, H_star=H_STAR)
        b_f, b_se_f, b_ok = P.expected_beta(SAT, FEW, rates, H, ATM, H_star=H_STAR, return_converged=True)
        _, sep_ok = P.quantile(SAT, FEW, rates, 0.9, H, ATM, return_converged=True)
    assert b_ok.shape == (256,) and b_ok.all() and sep_ok.shape == (256,) and sep_ok.all()
    assert (float(b_f), float(b_se_f)) == (float(b), float(b_se))


def test_near_separatrix_roots_converge_inside_the_estimator_as_alone():
    """Draws separating just inside the separatrix (π − α_max < 1e-3 rad at H: 1 + x1 ~ 1e-8 and
    R + G, the pole's constant term, a small difference) pass the roots' residual test inside the
    H* estimator's compiled program as they do alone. Each root must be tested against the copy
    of the cubic it was found on: a copy of R + G rounded in another kernel (another FMA
    contraction) is thousands of ulps of that residual away, and the flag would then depend on how
    XLA fuses the program around the roots. The draws come from another rate law, rescaled onto
    this file's σ (one compilation with the test above)."""
    rates = NormalRates(*SIGMA)
    other = SeparationSampler(NormalRates.article(4e-3), alpha0_range=(0.0, 10 * DEG))
    pool = P.RateNoise.draw(other, jax.random.key(0), 10_000)
    osc = P.oscillations(SAT, pool, other.rates, H, ATM)
    near = np.flatnonzero(np.pi - np.asarray(osc.alpha_max) < 1e-3)
    assert 3 <= near.size <= 64 and np.asarray(osc.converged)[near].all()
    r = other.rates
    scale = np.array([r.sigma_x, r.sigma_y, r.sigma_z]) / np.array(SIGMA)
    k = near.size
    d = P.RateNoise(jnp.concatenate([pool.noise[near] * scale, FEW.noise[k:]]),
                    jnp.concatenate([pool.alpha0[near], FEW.alpha0[k:]]), jnp.concatenate([pool.phi0[near], FEW.phi0[k:]]))
    alone = P.oscillations(SAT, d, rates, H, ATM)
    np.testing.assert_allclose(np.asarray(alone.alpha_max)[:k], np.asarray(osc.alpha_max)[near], rtol=1e-12)
    _, _, ok = P.expected_beta(SAT, d, rates, H, ATM, H_star=H_STAR, return_converged=True)
    assert np.asarray(alone.converged).all() and np.asarray(ok).all()


def test_descent_estimate_matches_plain_monte_carlo_and_separation_limit(plain_mc):
    p_star_h, jac, samples = _value_and_jacobian(X0, H_STAR)
    se = float(jnp.std(samples) / np.sqrt(samples.size))
    mc = plain_mc
    assert 0.05 < mc["p"] < 0.95
    assert abs(float(p_star_h) - mc["p"]) < 2 * np.hypot(se, mc["p_se"]), (float(p_star_h), se, mc)
    # H* = H (traced) reproduces the separation-altitude closed form draw by draw, to the
    # rounding of the path's action solve on near-separatrix draws (~1e-6 on 1 draw in 1000).
    p_h, _, samples_h = _value_and_jacobian(X0, H)
    ref = P.probability_samples(SAT, DRAWS, SAMPLER.rates, ALPHA_STAR, H, ATM)
    np.testing.assert_allclose(samples_h, ref, rtol=0, atol=2e-6)
    assert np.mean(np.abs(np.asarray(samples_h - ref)) < 1e-9) > 0.99
    # The estimates are the means of those draws (which may differ by ~2e-6 × 1 % ≈ 2e-8).
    np.testing.assert_allclose(float(P.stabilization_probability(SAT, DRAWS, SAMPLER.rates, ALPHA_STAR, H, ATM)[0]),
                               float(jnp.mean(ref)), rtol=1e-14)
    np.testing.assert_allclose(float(p_h), float(jnp.mean(samples_h)), rtol=1e-14)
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


PS = (0.5, 0.9)


@jax.jit
def _statistics(x, H_star, draws):
    """(E[β̄] (m²/kg), the PS-quantiles of α_max (rad)) at H_star for m0 = x[0] and rates σ · x[1],
    their Jacobian w.r.t. x (forward mode) and the per-draw β̄(H*), α_max(H*): one compilation
    (H_star and the draws traced) serves every test below."""

    def f(x):
        sat = eqx.tree_at(lambda t: t.m0, SAT, x[0])
        rates = NormalRates(*(s * x[1] for s in SIGMA))
        osc = P.descent_oscillations(sat, draws, rates, H, H_star, ATM)
        beta = osc.mean_ballistic_coefficient(sat.ballistic_coeffs)
        v = jnp.stack([jnp.mean(beta)] + [P.kernel_quantile(osc.alpha_max, p, osc.stabilized) for p in PS])
        return v, (v, beta, osc.alpha_max, osc.stabilized)

    jac, aux = jax.jacfwd(f, has_aux=True)(x)
    return aux, jac


def _rank_band(p, n_est, n_mc, k=3.0):
    """k σ band of the plain-MC ECDF at an estimated p-quantile: both the estimate (n_est draws)
    and the plain sample (n_mc) carry a binomial rank error p(1 − p)/n."""
    return k * np.sqrt(p * (1 - p) * (1 / n_est + 1 / n_mc))


def test_beta_and_percentiles_at_h_star_match_plain_monte_carlo(plain_mc):
    (v, beta, amax, _), _ = _statistics(X0, H_STAR, DRAWS)
    n = beta.shape[0]
    se = float(jnp.std(beta)) / np.sqrt(n)
    assert abs(float(v[0]) - plain_mc["beta"]) < 3 * np.hypot(se, plain_mc["beta_se"]), (float(v[0]), se, plain_mc)
    mc_amax = np.asarray(plain_mc["alpha_max"])
    for p, q in zip(PS, np.asarray(v[1:])):
        rank = np.mean(mc_amax <= q)
        assert abs(rank - p) < _rank_band(p, n, mc_amax.size), (p, q, rank)
    # The descent lowers α_max (and with it β̄) markedly against the separation altitude.
    sep = P.oscillations(SAT, DRAWS, SAMPLER.rates, H, ATM)
    assert np.all(np.asarray(amax) <= np.asarray(sep.alpha_max) + 1e-12)
    assert float(v[1]) < float(P.quantile(SAT, DRAWS, SAMPLER.rates, PS[0], H, ATM)) - 0.1


def test_beta_and_percentiles_at_h_star_equal_to_h_are_the_separation_ones():
    """Traced H* = H: the descended draws are the separation oscillations, so E[β̄] is the
    separation estimator to rounding and the kernel quantile lies within the sampling error of
    the separation conditional-CDF quantile (a different estimator of the same percentile)."""
    (v, beta, amax, stabilized), _ = _statistics(X0, H, DRAWS)
    sep = P.oscillations(SAT, DRAWS, SAMPLER.rates, H, ATM)
    np.testing.assert_allclose(amax, sep.alpha_max, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(beta, sep.mean_ballistic_coefficient(SAT.ballistic_coeffs), rtol=1e-10)
    np.testing.assert_allclose(float(v[0]), float(P.expected_beta(SAT, DRAWS, SAMPLER.rates, H, ATM)[0]), rtol=1e-10)
    np.testing.assert_array_equal(stabilized, sep.stabilized)
    n = beta.shape[0]
    for p, q in zip(PS, np.asarray(v[1:])):
        q_sep = P.quantile(SAT, DRAWS, SAMPLER.rates, p, H, ATM)
        F_sep = float(P.stabilization_probability(SAT, DRAWS, SAMPLER.rates, q, H, ATM)[0])  # the smooth CDF at q
        assert abs(F_sep - p) < _rank_band(p, n, n), (p, q, float(q_sep), F_sep)


def test_beta_and_percentile_gradients_match_finite_differences():
    """d(E[β̄], q50, q90)(H*)/d(m0, σ scale) vs central differences of the same estimators on the
    same draws."""
    _, jac = _statistics(X0, H_STAR, DRAWS)
    jac = np.asarray(jac)
    for i, h in enumerate((1e-5 * abs(float(SAT.m0)), 1e-5)):
        e = jnp.zeros(2).at[i].set(h)
        fd = (np.asarray(_statistics(X0 + e, H_STAR, DRAWS)[0][0]) - np.asarray(_statistics(X0 - e, H_STAR, DRAWS)[0][0]))
        np.testing.assert_allclose(jac[:, i], fd / (2 * h), rtol=1e-5)
    # More restoring torque (m0 more negative) and slower rates lower α_max and β̄.
    assert np.all(jac > 0)


def test_rotating_and_unstable_draws_stay_finite():
    """Planar separations fast enough to rotate over the top at H (captured on the way down or
    still rotating at H*), and an unstable satellite (m0 > 0): finite values and gradients."""
    # Planar: ωx = 0 and α0 = 0 (R = G = 0), transverse σ = 12 mrad/s (x[1] = 2).
    planar = P.RateNoise(DRAWS.noise.at[:, 0].set(0.0), jnp.zeros_like(DRAWS.alpha0), DRAWS.phi0)
    x = jnp.array([float(SAT.m0), 2.0])
    over = ~np.asarray(P.oscillations(SAT, planar, NormalRates(*(2 * s for s in SIGMA)), H, ATM).stabilized)
    (v, beta, amax, stabilized), jac = _statistics(x, H_STAR, planar)
    stabilized = np.asarray(stabilized)
    assert over.sum() > 50 and np.any(over & stabilized) and np.any(~stabilized)  # captured, and not
    assert np.all(np.isfinite(np.asarray(beta))) and np.all(np.isfinite(np.asarray(jac)))
    np.testing.assert_array_equal(np.asarray(amax)[~stabilized], np.pi)
    # Unstable: no α_max (π) and the isotropic-tumbling β̄ Σ a_σi ⟨cos^i⟩, ⟨cos^i⟩ = 1/(i + 1) (i even).
    (v, beta, amax, stabilized), jac = _statistics(jnp.array([-float(SAT.m0), 1.0]), H_STAR, DRAWS)
    c = np.asarray(SAT.ballistic_coeffs)
    iso = sum(c[i] / (i + 1) for i in range(0, c.size, 2))
    np.testing.assert_allclose(beta, iso, rtol=1e-12)
    assert not np.any(np.asarray(stabilized)) and np.all(np.asarray(v[1:]) == np.pi)
    assert np.all(np.isfinite(np.asarray(jac)))


def test_design_requirement_at_h_star_agrees_with_confirm(plain_mc):
    """`design.probability_of` and `design.expected_beta_of` with a `Requirement(H_star=...)` against
    the independent plain Monte Carlo of `design.confirm` at H*."""
    d = D.CubeSatDesign(cm_x=0.04, feather_count=0, num=31)
    req = D.Requirement(ALPHA_STAR, 0.5, H, SAMPLER, ATM, H_star=H_STAR)
    p, beta = eqx.filter_jit(lambda d: (D.probability_of(d, req, DRAWS), D.expected_beta_of(d, req, DRAWS)))(d)
    mc = D.confirm(d, req, jax.random.key(24), n=N_MC)
    n = DRAWS.alpha0.shape[0]
    assert 0.05 < mc["p"] < 0.95
    # Conditional MC is never noisier than the indicator (variance ≤ p(1 − p)); β̄(H*) per draw
    # has the plain sample's spread.
    assert abs(float(p) - mc["p"]) < 3 * np.hypot(np.sqrt(mc["p"] * (1 - mc["p"]) / n), mc["p_se"]), (float(p), mc)
    beta_se = mc["beta_se"] * np.sqrt(N_MC / n)
    assert abs(float(beta) - mc["beta"]) < 3 * np.hypot(beta_se, mc["beta_se"]), (float(beta), mc)


def test_descent_estimators_split_across_devices_agree_with_one_device(tmp_path):
    """On several CPU devices each computes its share of the draws (shard_map, the draws padded to
    a multiple of the count): E[β̄](H*) and its forward derivative in σ as on one device."""
    import os
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        """
        import sys, jax, numpy as np
        sys.path.insert(0, sys.argv[2])
        import test_probability_descent as t
        print(len(jax.devices()))
        np.save(sys.argv[1], np.asarray(t._beta_and_slope()))
        """
    )
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=3"}
    path = tmp_path / "split.npy"
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", script, str(path), os.path.dirname(__file__)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "3"
    split, one = np.load(path), np.asarray(_beta_and_slope())
    assert one[2] != 0.0  # the derivative is not trivially zero
    np.testing.assert_allclose(split, one, rtol=1e-13, atol=0)


def _beta_and_slope():
    """(E[β̄](H*), its standard error, dE[β̄]/dσ_y) for 50 draws (not a multiple of 3)."""
    draws = P.RateNoise.draw(SAMPLER, jax.random.key(4), 50)

    def mean(sy):
        rates = NormalRates(SIGMA[0], sy, SIGMA[2])
        return P.expected_beta(SAT, draws, rates, 300e3, ATM, H_star=250e3)

    (m, se), (dm, _) = jax.jvp(mean, (jnp.asarray(SIGMA[1]),), (jnp.asarray(1.0),))
    return jnp.stack([m, se, dm])
