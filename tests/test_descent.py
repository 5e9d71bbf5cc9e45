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
A_PATH = -1e-5 * np.geomspace(1.0, 27.0, 41)  # |a| grows 27× (as from 380 to ~230 km)
ROWS = 512  # the spatial test's batch: every other test pads its few samples to it (one compilation)


@jax.jit
def _article_paths(osc0):
    """(α_max along A_PATH by `descent.track` and by the constant-action solve at each a, their
    converged flags, track's stabilized flags) from the oscillations osc0 at A_PATH[0]."""
    ode, ode_ok = descent.track(osc0, A_PATH, "article", return_converged=True)
    J0 = osc0.action()
    solve, solve_ok = jax.vmap(lambda ak: at_altitude(osc0, ak, n_iter=40, action=J0, return_converged=True))(A_PATH)
    return ode.alpha_max, solve.alpha_max, ode_ok, solve_ok, ode.stabilized


@jax.jit
def _start(al0, R, G):
    """The oscillations with α_max0 (rad), R, G (rad/s) at A_PATH[0]."""
    return Oscillation.from_alpha_max(al0, R, G, A_PATH[0])


@jax.jit
def _m(alpha_max, R, G, a):
    """The parameter m of the oscillations with α_max (rad), R, G (rad/s) at a (s⁻²)."""
    return Oscillation.from_alpha_max(alpha_max, R, G, a).m


def _padded(x, fill, rows=ROWS):
    """x (1-d) followed by ``fill`` up to ``rows`` elements (float64 numpy)."""
    x = np.asarray(x, float)
    return np.concatenate([x, np.full(rows - x.size, fill)])


def _few_article_paths(al0, R, G):
    """`_article_paths` (numpy) of a few samples from α_max0 (rad), R, G (rad/s), padded with a
    small planar swing (each sample's path is its own, whatever the rest of the batch)."""
    out = _article_paths(_start(_padded(al0, 0.3), _padded(R, 0.0), _padded(G, 0.0)))
    return tuple(np.asarray(v)[:, :len(al0)] for v in out)


EQ8_SIZE = 41 * 6  # the planar test's α_max: the other inversions of eq. (8) pad to it


@jax.jit
def _eq8_flat(al0, a0, a_new, n_iter):
    """(α_max (rad), converged) of eq. (8) inverted exactly in ``n_iter`` trips (traced: one
    compilation for every count)."""
    return alpha_max_eq8(al0, a0, a_new, "exact", n_iter=n_iter, return_converged=True)


def _eq8_exact(al0, a0, a_new, n_iter=descent.EQ8_TRIPS):
    """`_eq8_flat` (numpy) of the broadcast arguments, flattened and padded to EQ8_SIZE."""
    al0, a0, a_new = np.broadcast_arrays(al0, a0, a_new)
    pad = lambda x, fill: _padded(x.ravel(), fill, EQ8_SIZE)  # noqa: E731
    out = _eq8_flat(pad(al0, 0.3), pad(a0, -1.0), pad(a_new, -1.0), n_iter)
    return tuple(np.asarray(v)[:al0.size].reshape(al0.shape) for v in out)


@jax.jit
def _separation(key):
    """The oscillations at 380 km of ROWS separation states of the article (σ = 0.2°/s)."""
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    return monte_carlo.oscillation_at_separation(SAT, monte_carlo.sample_block(smp, key, 0, ROWS), 380e3, ATM)


def test_planar_path_matches_exact_eq8_and_quarter_power_law():
    """R = G = 0: the exact planar invariant (eq. 8 solved exactly) at every amplitude."""
    al0 = np.array([1e-6, 1e-3, 0.3, 1.5, 2.5, 3.0])
    ode, solve, *_ = _few_article_paths(al0, np.zeros(6), np.zeros(6))
    exact, _ = _eq8_exact(al0[None, :], A_PATH[0], A_PATH[:, None])
    np.testing.assert_allclose(ode, exact, rtol=1e-8, atol=0)
    np.testing.assert_allclose(ode, solve, rtol=1e-8, atol=0)
    # Small amplitude: the harmonic oscillator's α_max ∝ |a|^(−1/4); for dα/dL = −α/4 RK4 errs
    # by (h/4)⁵/120 per step, h = ln 27/40: ~1.2e-9 over the path (the anharmonic term is 1e-13).
    np.testing.assert_allclose(ode[:, 0], 1e-6 * (A_PATH / A_PATH[0]) ** -0.25, rtol=2e-9)


def test_spatial_paths_match_the_action_solve_including_separatrix_crossings():
    """Random separation states of the article (σ = 0.2°/s at 380 km): many start near 180° and
    cross the separatrix into libration, where α_max jumps and the RK4 step alone is off by up to
    ~0.05 rad; with the Newton correction on J the path follows J = J0."""
    osc = _separation(jax.random.PRNGKey(0))
    ode, solve, ode_ok, solve_ok, _ = map(np.asarray, _article_paths(_start(osc.alpha_max, osc.R, osc.G)))
    R, G = np.asarray(osc.R), np.asarray(osc.G)
    assert np.all(ode_ok) and np.all(solve_ok)
    err = np.abs(ode - solve)
    # The crossings spend m > 0.99 within one interval of the grid; they are why max ≠ p99.
    m_start = np.asarray(_m(solve, R, G, A_PATH[:, None]))
    assert np.sum(np.any(m_start > 0.99, axis=0)) > 10
    # Transient error within the interval of a crossing (this grid's Δ ln|a| = 0.08 is ~2× the
    # 2 km grid's); once past it a sample still near a separatrix (m > ½, Newton-corrected) is
    # back on J = J0 to rounding, and one away from it is on the RK4 path, within its error.
    assert np.percentile(err.max(axis=0), 90) < 1e-8
    assert err.max() < 2e-3
    near_end = np.asarray(_m(ode, R, G, A_PATH[:, None]))[-1] > 0.5
    assert near_end.sum() > 10 and (~near_end).sum() > 10
    assert np.max(err[-1][near_end]) < 1e-12
    assert np.max(err[-1][~near_end]) < 1e-8
    # Independently of the closed form's action and of its solve: mpmath's quadrature of the
    # action (eq. 7) at the path's end equals that at its start, for librating samples that cross.
    crossing = np.flatnonzero(np.any(m_start > 0.99, axis=0) & np.asarray(osc.stabilized))[:4]
    assert crossing.size >= 2
    for i in crossing:
        J0 = _mp_action(float(ode[0, i]), float(R[i]), float(G[i]), float(A_PATH[0]))
        J1 = _mp_action(float(ode[-1, i]), float(R[i]), float(G[i]), float(A_PATH[-1]))
        assert abs(J1 / J0 - 1) < 1e-8, (i, J0, J1)


@jax.jit
def _solve_at_end(osc, n_iter):
    """(α_max, converged) of the constant-action solve at A_PATH[-1] in ``n_iter`` trips (traced:
    one compilation for every count)."""
    new, ok = at_altitude(osc, A_PATH[-1], n_iter=n_iter, return_converged=True)
    return new.alpha_max, ok


def test_unconverged_solves_are_flagged():
    """With too few trips the constant-action solve reports non-convergence; where it reports
    convergence its α_max is the 40-trip solution's."""
    osc = _separation(jax.random.PRNGKey(3))
    ref, _ = _solve_at_end(osc, 40)
    few, ok = map(np.asarray, _solve_at_end(osc, 2))
    err = np.abs(few - np.asarray(ref))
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
    al0 = np.pi - np.array([1e-2, 1e-3, 1e-4, 1e-5, 1e-7, 1e-8])
    ode, solve, *_ = _few_article_paths(al0, np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(ode, solve, rtol=1e-8, atol=0)
    assert np.all(np.diff(ode, axis=0) < 0)
    drag = _few_drag_paths(al0, np.zeros(6), np.zeros(6), 1)
    assert np.all(np.isfinite(drag)) and np.all(np.diff(drag, axis=0) < 0)
    # 150 such swings in one batch: every one is solved on J, in gathered subsets of max(64, n/8)
    # rows, as many trips as needed (here three of 64 on the 512 rows): a sample's path is the
    # constant-action solve's, whichever subset and trip it fell in.
    al0 = np.pi - np.geomspace(1e-3, 1e-8, 150)
    ode, solve, *_ = _few_article_paths(al0, np.zeros(150), np.zeros(150))
    np.testing.assert_allclose(ode, solve, rtol=1e-8, atol=0)


DRAG_ROWS = 32  # the gradient test's finite-difference points: the other drag paths pad to them


@functools.partial(jax.jit, static_argnums=3)
def _drag_path(al0, R, G, substeps):
    osc0 = Oscillation.from_alpha_max(al0, R, G, A_PATH[0])
    return descent.alpha_max_path(al0, R, G, A_PATH, "drag", ballistic=CosSeries(SAT.ballistic_coeffs), substeps=substeps,
                                  action0=osc0.action())


def _few_drag_paths(al0, R, G, substeps):
    """`_drag_path` (numpy) of a few samples from α_max0 (rad), R, G (rad/s), padded to DRAG_ROWS
    with a small planar swing (each sample's path is its own, whatever the rest of the batch)."""
    path = _drag_path(_padded(al0, 0.3, DRAG_ROWS), _padded(R, 0.0, DRAG_ROWS), _padded(G, 0.0, DRAG_ROWS), substeps)
    return np.asarray(path)[:, :len(al0)]


def test_drag_coupled_path_converges_and_differs_from_constant_J():
    al0 = np.array([0.05, 0.4, 1.2, 2.0])
    R, G = np.array([0.0, 1e-3, -2e-3, 5e-4]), np.array([0.0, 1.2e-3, 1e-3, -5e-4])
    coarse, fine = _few_drag_paths(al0, R, G, 1), _few_drag_paths(al0, R, G, 4)
    np.testing.assert_allclose(coarse, fine, rtol=1e-6)
    article, *_ = _few_article_paths(al0, R, G)
    # Where β(α) grows over the whole swing (α ≤ 1.2 rad here), the period's da is gathered
    # mostly at large α (small cos α): dE = (⟨β cos α⟩/⟨β⟩) da loses less energy than the
    # article's ⟨cos α⟩ da (da < 0), so α_max stays larger than with J fixed.
    assert np.all(np.diff(np.asarray(SAT.ballistic_coefficient(jnp.linspace(0.0, 1.2, 200)))) > 0)
    assert np.all(coarse[-1, :3] - article[-1, :3] > 1e-3 * article[-1, :3])


def test_gradients_match_finite_differences():
    """d α_max(end)/d(α_max0, R, G), forward and reverse mode, against central differences:
    through the RK4 path, and for swings starting at m ≈ 0.87–0.96, whose first intervals are
    corrected on J (the implicit derivative; as constants the corrections gave errors of 3e-4 to
    7 %). Reverse mode recomputes the stages (`jax.checkpoint`) rather than storing them."""
    f = lambda x: _drag_path.__wrapped__(x[0], x[1], x[2], 1)[-1]  # noqa: E731
    jac, rev = jax.jit(jax.jacfwd(f)), jax.jit(jax.grad(f))
    cases = np.array([[0.6, 1e-3, 1.3e-3], [1.4, -1e-3, 2e-3], [3.0, 1e-4, 1.2e-4], [3.1, -1e-4, 2e-4], [2.8, 1e-4, 1e-4]])
    h = np.array([1e-6, 1e-9, 1e-9])
    steps = np.concatenate([np.diag(h), -np.diag(h)])  # x + h_i e_i, then x − h_i e_i
    # Planar (R = G = 0) from m = 0.9999: only α_max0 matters.
    planar = np.array([3.12, 0.0, 0.0])
    # Every point of the differences in one batch of paths (a sample's path is its own).
    points = np.concatenate([(cases[:, None, :] + steps).reshape(-1, 3), planar + steps[[0, 3]]])
    end = _few_drag_paths(points[:, 0], points[:, 1], points[:, 2], 1)[-1]
    up, down = end[:-2].reshape(len(cases), 2, 3).transpose(1, 0, 2)
    for x, fd in zip(cases, (up - down) / (2 * h)):
        np.testing.assert_allclose(np.asarray(jac(x)), fd, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(rev(x)), fd, rtol=1e-6)
    fd = (end[-2] - end[-1]) / 2e-6
    np.testing.assert_allclose(float(jac(planar)[0]), fd, rtol=1e-6)


def test_rotation_over_the_top_is_captured_as_the_action_says():
    """Planar rotation over the top (R = G = 0, E > |a|): no α_max to follow; captured once the
    separatrix action at the larger |a| exceeds the rotation's."""
    a0 = A_PATH[0]
    # Padded with a small planar swing at rest (each sample's path is its own).
    alpha, rate = _padded([0.1, 0.3], 0.3), _padded([2.3, 0.001], 0.0) * np.sqrt(-a0)
    states = jax.jit(Oscillation.from_initial_state)(alpha, rate, 0.0, 0.0, a0)
    stabilized = np.asarray(states.stabilized)
    assert not stabilized[0] and stabilized[1]
    path, solve, _, _, path_stabilized = map(np.asarray, _article_paths(states))
    np.testing.assert_allclose(path[:, :2], solve[:, :2], rtol=1e-8)
    assert not path_stabilized[0, 0] and path_stabilized[-1, 0]


def test_bad_arguments_raise():
    osc = _start(np.full(ROWS, 0.5), np.zeros(ROWS), np.zeros(ROWS))  # at a = −1e-5 s⁻²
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
    alpha, ok = _eq8_exact(al0, -ratio, -1.0)
    assert ok.all()
    np.testing.assert_allclose(alpha, ref, rtol=0, atol=1e-11)
    alpha1, ok1 = _eq8_exact(al0, -ratio, -1.0, n_iter=1)
    off = np.abs(alpha1 - ref) > 1e-11
    assert off.sum() >= 5 and not np.any(off & ok1)  # one trip leaves some off; each is flagged
