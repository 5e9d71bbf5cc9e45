"""The adiabatic drift equation of nanosat_jax.descent against the action solve, eq. (8) and limits."""

import functools

import nanosat_jax  # noqa: F401  (enables float64 first)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nanosat_jax import descent, monte_carlo, sampling
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.ballistic import CosSeries
from nanosat_jax.closed_form import Oscillation
from mp_reference import polyroots
from nanosat_jax.descent import alpha_max_eq8, at_altitude
from nanosat_jax.presets import samsat_qb50_like

SAT, ATM = samsat_qb50_like(), USSA76()
A_PATH = -1e-5 * jnp.geomspace(1.0, 27.0, 41)  # |a| grows 27× (as from 380 to ~230 km)


@jax.jit
def _article_paths(al0, R, G):
    osc0 = Oscillation.from_alpha_max(al0, R, G, A_PATH[0])
    ode, ode_ok = descent.track(osc0, A_PATH, "article", return_converged=True)
    J0 = osc0.action()
    solve, solve_ok = jax.vmap(lambda ak: at_altitude(osc0, ak, n_iter=40, action=J0, return_converged=True))(A_PATH)
    return ode.alpha_max, solve.alpha_max, ode_ok, solve_ok


def test_planar_path_matches_exact_eq8_and_quarter_power_law():
    """R = G = 0: the exact planar invariant (eq. 8 solved exactly) at every amplitude."""
    al0 = jnp.asarray([1e-6, 1e-3, 0.3, 1.5, 2.5, 3.0])
    ode, solve, *_ = _article_paths(al0, jnp.zeros(6), jnp.zeros(6))
    exact = alpha_max_eq8(al0[None, :], A_PATH[0], A_PATH[:, None], variant="exact")
    np.testing.assert_allclose(ode, exact, rtol=1e-8, atol=0)
    np.testing.assert_allclose(ode, solve, rtol=1e-8, atol=0)
    # Small amplitude: the harmonic oscillator's α_max ∝ |a|^(−1/4); for dα/dL = −α/4 RK4 errs
    # by (h/4)⁵/120 per step, h = ln 27/40: ~1.2e-9 over the path (the anharmonic term is 1e-13).
    np.testing.assert_allclose(ode[:, 0], 1e-6 * (A_PATH / A_PATH[0]) ** -0.25, rtol=2e-9)


def test_spatial_paths_match_the_action_solve_including_separatrix_crossings():
    """Random separation states of the article (σ = 0.2°/s at 380 km): many start near 180° and
    cross the separatrix into libration, where α_max jumps and the RK4 step alone is off by up to
    ~0.05 rad; with the Newton correction on J the path follows J = J0."""
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    states = monte_carlo.sample_block(smp, jax.random.PRNGKey(0), 0, 512)
    osc = monte_carlo.oscillation_at_separation(SAT, states, 380e3, ATM)
    ode, solve, ode_ok, solve_ok = _article_paths(osc.alpha_max, osc.R, osc.G)
    assert np.all(np.asarray(ode_ok)) and np.all(np.asarray(solve_ok))
    err = np.abs(np.asarray(ode - solve))
    # The crossings spend m > 0.99 within one interval of the grid; they are why max ≠ p99.
    m_start = np.asarray(Oscillation.from_alpha_max(solve, osc.R, osc.G, A_PATH[:, None]).m)
    assert np.sum(np.any(m_start > 0.99, axis=0)) > 10
    # Transient error within the interval of a crossing (this grid's Δ ln|a| = 0.08 is ~2× the
    # 2 km grid's); once past it a sample still near a separatrix (m > ½, Newton-corrected) is
    # back on J = J0 to rounding, and one away from it is on the RK4 path, within its error.
    assert np.percentile(err.max(axis=0), 90) < 1e-8
    assert err.max() < 2e-3
    near_end = np.asarray(Oscillation.from_alpha_max(ode[-1], osc.R, osc.G, A_PATH[-1]).m) > 0.5
    assert near_end.sum() > 10 and (~near_end).sum() > 10
    assert np.max(err[-1][near_end]) < 1e-12
    assert np.max(err[-1][~near_end]) < 1e-8
    # Independently of the closed form's action and of its solve: mpmath's quadrature of the
    # action (eq. 7) at the path's end equals that at its start, for librating samples that cross.
    crossing = np.flatnonzero(np.any(m_start > 0.99, axis=0) & np.asarray(osc.stabilized))[:4]
    assert crossing.size >= 2
    for i in crossing:
        R, G = float(osc.R[i]), float(osc.G[i])
        J0 = _mp_action(float(ode[0, i]), R, G, float(A_PATH[0]))
        J1 = _mp_action(float(ode[-1, i]), R, G, float(A_PATH[-1]))
        assert abs(J1 / J0 - 1) < 1e-8, (i, J0, J1)


def test_unconverged_solves_are_flagged():
    """With too few trips the constant-action solve reports non-convergence; where it reports
    convergence its α_max is the 40-trip solution's."""
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    osc = monte_carlo.oscillation_at_separation(SAT, monte_carlo.sample_block(smp, jax.random.PRNGKey(3), 0, 256),
                                                380e3, ATM)
    ref = jax.jit(lambda o: at_altitude(o, A_PATH[-1], n_iter=40).alpha_max)(osc)
    few, ok = jax.jit(lambda o: at_altitude(o, A_PATH[-1], n_iter=2, return_converged=True))(osc)
    ok, err = np.asarray(ok), np.abs(np.asarray(few.alpha_max - ref))
    assert 0 < ok.sum() < ok.size
    assert err[ok].max() < 1e-9 and np.median(err[~ok]) > 1e-9


def _mp_action(alpha_max, R, G, a):
    """J = ∫_{x1}^{x2} √f(u)/(1 − u²) du (rad/s) by mpmath: f from eq. (4) with E set by α_max."""
    import mpmath as mp

    with mp.workdps(30):
        x1 = mp.cos(mp.mpf(alpha_max))
        R, G, a = mp.mpf(R), mp.mpf(G), mp.mpf(a)
        E = a * x1 + (R * R + G * G - 2 * R * G * x1) / (2 * (1 - x1 * x1))
        f = lambda u: 2 * (E - a * u) * (1 - u * u) - (R * R + G * G - 2 * R * G * u)  # noqa: E731
        # f(u) = 2a u³ − 2E u² + 2(RG − a) u + 2E − R² − G²; x2 is its next root above x1
        roots = polyroots([2 * a, -2 * E, 2 * (R * G - a), 2 * E - R * R - G * G], maxsteps=200, extraprec=60)
        x2 = min((mp.re(r) for r in roots if abs(mp.im(r)) < 1e-20 and mp.re(r) > x1 + mp.mpf(10) ** -25), key=lambda r: r)
        return float(mp.quad(lambda u: mp.sqrt(max(f(u), 0)) / (1 - u * u), [x1, (x1 + x2) / 2, x2]))


def test_swings_starting_at_the_separatrix_follow_the_action():
    """Planar swings starting within 1e-2…1e-8 rad of 180°: dα_max/dL is unbounded there and an
    RK4 stage can overshoot to α_max = 0; those samples are solved on J instead (J = J0 here)."""
    al0 = jnp.pi - jnp.asarray([1e-2, 1e-3, 1e-4, 1e-5, 1e-7, 1e-8])
    ode, solve, *_ = _article_paths(al0, jnp.zeros(6), jnp.zeros(6))
    np.testing.assert_allclose(ode, solve, rtol=1e-8, atol=0)
    assert np.all(np.diff(np.asarray(ode), axis=0) < 0)
    drag = _drag_path(al0, jnp.zeros(6), jnp.zeros(6), 1)
    assert np.all(np.isfinite(np.asarray(drag))) and np.all(np.diff(np.asarray(drag), axis=0) < 0)
    # More such swings than the solve's gathered subset (16 + n/64) holds: the whole batch is solved.
    al0 = jnp.pi - jnp.geomspace(1e-3, 1e-8, 40)
    ode, solve, *_ = _article_paths(al0, jnp.zeros(40), jnp.zeros(40))
    np.testing.assert_allclose(ode, solve, rtol=1e-8, atol=0)


@functools.partial(jax.jit, static_argnums=3)
def _drag_path(al0, R, G, substeps):
    osc0 = Oscillation.from_alpha_max(al0, R, G, A_PATH[0])
    return descent.alpha_max_path(al0, R, G, A_PATH, "drag", ballistic=CosSeries(SAT.ballistic_coeffs), substeps=substeps,
                                  action0=osc0.action())


def test_drag_coupled_path_converges_and_differs_from_constant_J():
    al0 = jnp.asarray([0.05, 0.4, 1.2, 2.0])
    R, G = jnp.asarray([0.0, 1e-3, -2e-3, 5e-4]), jnp.asarray([0.0, 1.2e-3, 1e-3, -5e-4])
    coarse, fine = _drag_path(al0, R, G, 1), _drag_path(al0, R, G, 4)
    np.testing.assert_allclose(coarse, fine, rtol=1e-6)
    article, *_ = _article_paths(al0, R, G)
    # Where β(α) grows over the whole swing (α ≤ 1.2 rad here), the period's da is gathered
    # mostly at large α (small cos α): dE = (⟨β cos α⟩/⟨β⟩) da loses less energy than the
    # article's ⟨cos α⟩ da (da < 0), so α_max stays larger than with J fixed.
    assert np.all(np.diff(np.asarray(SAT.ballistic_coefficient(jnp.linspace(0.0, 1.2, 200)))) > 0)
    assert np.all(np.asarray(coarse[-1, :3] - article[-1, :3]) > 1e-3 * np.asarray(article[-1, :3]))


def test_gradients_match_finite_differences():
    """d α_max(end)/d(α_max0, R, G), forward and reverse mode, against central differences:
    through the RK4 path, and for swings starting at m ≈ 0.87–0.96, whose first intervals are
    corrected on J (the implicit derivative; as constants the corrections gave errors of 3e-4 to
    7 %). Reverse mode recomputes the stages (`jax.checkpoint`) rather than storing them."""
    f = jax.jit(lambda x: _drag_path.__wrapped__(x[0], x[1], x[2], 1)[-1])
    jac, rev = jax.jit(jax.jacfwd(f)), jax.jit(jax.grad(f))
    cases = ([0.6, 1e-3, 1.3e-3], [1.4, -1e-3, 2e-3], [3.0, 1e-4, 1.2e-4], [3.1, -1e-4, 2e-4], [2.8, 1e-4, 1e-4])
    for x in map(jnp.asarray, cases):
        g = np.asarray(jac(x))
        h = np.asarray([1e-6, 1e-9, 1e-9])
        fd = [(float(f(x + h[i] * np.eye(3)[i])) - float(f(x - h[i] * np.eye(3)[i]))) / (2 * h[i]) for i in range(3)]
        np.testing.assert_allclose(g, fd, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(rev(x)), fd, rtol=1e-6)
    # Planar (R = G = 0) from m = 0.9999: only α_max0 matters.
    x = jnp.asarray([3.12, 0.0, 0.0])
    fd = (float(f(x.at[0].add(1e-6))) - float(f(x.at[0].add(-1e-6)))) / 2e-6
    np.testing.assert_allclose(float(jac(x)[0]), fd, rtol=1e-6)


def test_rotation_over_the_top_is_captured_as_the_action_says():
    """Planar rotation over the top (R = G = 0, E > |a|): no α_max to follow; captured once the
    separatrix action at the larger |a| exceeds the rotation's."""
    a0 = A_PATH[0]
    states = Oscillation.from_initial_state(jnp.asarray([0.1, 0.3]), jnp.asarray([2.3, 0.001]) * jnp.sqrt(-a0), 0.0, 0.0, a0)
    assert not bool(states.stabilized[0]) and bool(states.stabilized[1])
    path = jax.jit(lambda o: descent.track(o, A_PATH, "article"))(states)
    J0 = states.action()
    solve = jax.vmap(lambda ak: at_altitude(states, ak, n_iter=40, action=J0).alpha_max)(A_PATH)
    np.testing.assert_allclose(path.alpha_max, solve, rtol=1e-8)
    assert not bool(path.stabilized[0, 0]) and bool(path.stabilized[-1, 0])


def test_bad_arguments_raise():
    osc = Oscillation.from_alpha_max(0.5, 0.0, 0.0, -1e-5)
    with pytest.raises(ValueError, match="coupling"):
        descent.mean_swing(osc, "constant")
    with pytest.raises(ValueError, match="coupling='drag' needs the β model"):
        descent.mean_swing(osc, "drag")
    with pytest.raises(ValueError, match="ballistic must be a BallisticModel"):
        descent.mean_swing(osc, "drag", SAT.ballistic_coeffs)
    with pytest.raises(ValueError, match="substeps"):
        descent.alpha_max_path(0.5, 0.0, 0.0, A_PATH, "article", substeps=0)


def _mp_eq8_exact(al0, ratio):
    """α_max (rad) with E(k) − (1 − k²) K(k) = (that at sin(al0/2)) √ratio (mpmath; π over the top)."""
    import mpmath as mp

    with mp.workdps(30):
        inv = lambda m: mp.ellipe(m) - (1 - m) * mp.ellipk(m)  # noqa: E731
        D = inv(mp.sin(mp.mpf(al0) / 2) ** 2) * mp.sqrt(mp.mpf(ratio))
        if D >= 1:
            return float(mp.pi)
        lo, hi = mp.mpf(0), mp.mpf(1)  # inv rises from 0 to 1 on [0, 1]
        for _ in range(80):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if inv(mid) < D else (lo, mid)
        return float(2 * mp.asin(mp.sqrt((lo + hi) / 2)))


def test_eq8_exact_inversion_against_mpmath_and_its_flag():
    """Eq. (8) inverted exactly agrees with mpmath (planar invariant, from 1° to 178° and |a|
    changing 30× either way); cut to one trip, every inversion left off is flagged."""
    rng = np.random.default_rng(4)
    al0 = rng.uniform(np.deg2rad(1.0), np.deg2rad(178.0), 60)
    ratio = 10.0 ** rng.uniform(-1.5, 1.5, 60)  # a0/a_new
    ref = np.array([_mp_eq8_exact(a, r) for a, r in zip(al0, ratio)])
    solve = jax.jit(lambda n: alpha_max_eq8(al0, -ratio, -1.0, "exact", n_iter=n, return_converged=True), static_argnums=0)
    alpha, ok = map(np.asarray, solve(descent.EQ8_TRIPS))
    assert ok.all()
    np.testing.assert_allclose(alpha, ref, rtol=0, atol=1e-11)
    alpha1, ok1 = map(np.asarray, solve(1))
    off = np.abs(alpha1 - ref) > 1e-11
    assert off.sum() >= 5 and not np.any(off & ok1)  # one trip leaves some off; each is flagged
