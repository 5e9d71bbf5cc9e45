"""The shared numerics: the bracketed root search (value, converged flag, implicit derivative)
against scipy's brentq and finite differences, and the frozen moment tables against mpmath."""

import nanosat_jax  # noqa: F401  (float64)

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
from scipy.optimize import brentq

from nanosat_jax._numerics import bracketed_root, bracketed_secant, implicit_step, quotient
from nanosat_jax.closed_form import _moment_tables, moments


def _kepler(M, e):
    """E − e sin E − M (Kepler's equation: increasing in E for e < 1) and its derivatives."""
    return lambda E: (E - e * jnp.sin(E) - M, 1.0 - e * jnp.cos(E), e * jnp.sin(E))


def _solve(M, e, n_iter, halley):
    Ms, es = jax.lax.stop_gradient((M, e))

    def resid(E):
        p, dp, d2p = _kepler(Ms, es)(E)
        return (p, dp, d2p) if halley else (p, dp)

    root = bracketed_root(resid, M, jnp.zeros_like(M), jnp.full_like(M, 2 * np.pi), n_iter=n_iter, xtol=1e-14)
    p, dp, _ = _kepler(M, e)(root.value)  # with gradients in (M, e)
    return implicit_step(p, dp, root.value), root.converged


# e traced: one program per (n_iter, halley) serves every eccentricity.
_solve_jit = jax.jit(_solve, static_argnums=(2, 3))


def _secant(M, e, n_iter):
    """The secant root of Kepler's equation from E = M/2, the lower bracket 0 only (hi = ∞)."""
    Ms = jax.lax.stop_gradient(M)
    return bracketed_secant(lambda E: E - e * jnp.sin(E) - Ms, 0.5 * M, 0.5 * M + 0.01, jnp.zeros_like(M),
                            jnp.full_like(M, jnp.inf), n_iter=n_iter, xtol=1e-13, expand=lambda x: 2.0 * x + 0.1)


_secant_jit = jax.jit(_secant, static_argnums=2)


def test_bracketed_root_against_brentq_both_steps():
    M = jnp.linspace(0.01, 2 * np.pi - 0.01, 41)
    for e in (0.1, 0.7, 0.99):
        ref = np.array([brentq(lambda E: E - e * np.sin(E) - m, 0.0, 2 * np.pi, xtol=1e-15) for m in np.asarray(M)])
        for halley in (False, True):
            x, ok = _solve_jit(M, e, 40, halley)
            assert np.all(np.asarray(ok))
            # rounding of p (a few ulps of 2π) over the slope 1 − e cos E
            bound = 8 * np.finfo(float).eps * 2 * np.pi / (1 - e * np.cos(ref))
            assert np.all(np.abs(np.asarray(x) - ref) <= bound)


def test_bracketed_root_flags_a_search_cut_short():
    # Padded (with repeats) to the 41 rows of the brentq test: its 40-trip program serves here.
    M = np.resize(np.linspace(0.5, 5.5, 11), 41)
    _, ok = _solve_jit(M, 0.99, 2, False)  # two Newton trips from E = M cannot converge at e = 0.99
    assert not np.any(np.asarray(ok)[:11])
    _, ok = _solve_jit(M, 0.99, 40, False)
    assert np.all(np.asarray(ok)[:11])


def test_bracketed_root_probe_and_early_exit():
    """probe_hi: where the bracket holds no root the value is hi exactly; where it does, the root
    (vs brentq). early_exit stops the loop without changing any element's value."""
    M = jnp.linspace(0.1, 6.0, 23)
    e = 0.6
    hi = jnp.where(jnp.arange(M.size) % 3 == 0, 0.5 * M, 2 * np.pi)  # a third with the root above hi
    resid = lambda E: _kepler(M, e)(E)[:2]  # noqa: E731
    runs = [bracketed_root(resid, 0.25 * hi, jnp.zeros_like(M), hi, n_iter=40, xtol=1e-13, probe_hi=True,
                           early_exit=early) for early in (False, True)]
    np.testing.assert_array_equal(np.asarray(runs[0].value), np.asarray(runs[1].value))
    np.testing.assert_array_equal(np.asarray(runs[0].converged), np.asarray(runs[1].converged))
    x, none = np.asarray(runs[0].value), np.asarray(M) > np.asarray(hi) - e * np.sin(np.asarray(hi))
    assert none.sum() >= 7 and np.all(np.asarray(runs[0].converged))
    np.testing.assert_array_equal(x[none], np.asarray(hi)[none])
    ref = np.array([brentq(lambda E: E - e * np.sin(E) - m, 0.0, h, xtol=1e-15) for m, h in
                    zip(np.asarray(M)[~none], np.asarray(hi)[~none])])
    np.testing.assert_allclose(x[~none], ref, rtol=0, atol=1e-14)
    counted = []  # early exit: fewer trips than n_iter (the residual is evaluated once per trip)
    count = lambda E: (jax.debug.callback(lambda: counted.append(1)), resid(E))[1]  # noqa: E731
    bracketed_root(count, 0.25 * hi, jnp.zeros_like(M), hi, n_iter=40, xtol=1e-13, probe_hi=True, early_exit=True)
    jax.effects_barrier()
    assert 3 <= len(counted) < 20


def test_bracketed_root_unrolled_equals_loop():
    M = jnp.linspace(0.1, 6.0, 17)
    resid = lambda E: _kepler(M, 0.5)(E)[:2]  # noqa: E731
    a = bracketed_root(resid, M, jnp.zeros_like(M), jnp.full_like(M, 2 * np.pi), n_iter=8)
    b = bracketed_root(resid, M, jnp.zeros_like(M), jnp.full_like(M, 2 * np.pi), n_iter=8, unroll=True)
    np.testing.assert_allclose(np.asarray(a.value), np.asarray(b.value), rtol=0, atol=1e-15)


def test_bracketed_secant_against_brentq_from_a_lower_bound_only():
    """Kepler's equation from E = M/2 with only the lower bracket 0 known (hi = ∞: the search
    must expand, then bracket): the secant's root equals brentq's within the rounding of p."""
    M = np.linspace(0.05, 6.2, 31)
    for e in (0.1, 0.7, 0.95):
        ref = np.array([brentq(lambda E: E - e * np.sin(E) - m, 0.0, 2 * np.pi, xtol=1e-15) for m in M])
        root = _secant_jit(M, e, 30)
        assert np.all(np.asarray(root.converged))
        bound = 8 * np.finfo(float).eps * 2 * np.pi / (1 - e * np.cos(ref))
        assert np.all(np.abs(np.asarray(root.value) - ref) <= bound)
    # cut short it says so
    assert not np.any(np.asarray(_secant_jit(M, 0.95, 3).converged))


def test_report_tolerance_flags_without_changing_the_value():
    """``report_xtol`` only reports: the value is bitwise that of the search without it (xtol = 0:
    nothing freezes), the flag says whether the last step was within it, and a flagged root
    is brentq's to rounding; cut short, the search says so."""
    M = jnp.linspace(0.05, 6.2, 31)
    e = 0.9
    ref = np.array([brentq(lambda E: E - e * np.sin(E) - m, 0.0, 2 * np.pi, xtol=1e-15) for m in np.asarray(M)])
    resid = lambda E: (E - e * jnp.sin(E) - M, 1 - e * jnp.cos(E))  # noqa: E731
    search = lambda n, tol: bracketed_root(resid, M, jnp.zeros_like(M), jnp.full_like(M, 2 * np.pi),  # noqa: E731
                                           n_iter=n, report_xtol=tol)
    # An eager search compiles its loop on every call: one call per configuration.
    runs = {(n, tol): search(n, tol) for n in (3, 12) for tol in (None, 1e-10)}
    for n in (3, 12):
        np.testing.assert_array_equal(np.asarray(runs[n, None].value), np.asarray(runs[n, 1e-10].value))
    ok = np.asarray(runs[12, 1e-10].converged)
    assert ok.all() and np.all(np.abs(np.asarray(runs[12, 1e-10].value) - ref) < 1e-14)
    few = runs[3, 1e-10]
    assert 0 < np.sum(~np.asarray(few.converged))
    assert np.all(np.abs(np.asarray(few.value) - ref)[np.asarray(few.converged)] < 1e-14)


def test_implicit_derivative_against_finite_differences():
    M, e, h = 1.3, 0.6, 1e-6
    f = lambda M, e: _solve(jnp.asarray(M), jnp.asarray(e), 40, True)[0]  # noqa: E731
    gM, ge = jax.jit(jax.grad(f, argnums=(0, 1)))(M, e)
    # The four shifted values in one program: f(M ± h, e), f(M, e ± h).
    fp = np.asarray(jax.jit(jax.vmap(f))(np.array([M + h, M - h, M, M]), np.array([e, e, e + h, e - h])))
    np.testing.assert_allclose(float(gM), (fp[0] - fp[1]) / (2 * h), rtol=1e-8)
    np.testing.assert_allclose(float(ge), (fp[2] - fp[3]) / (2 * h), rtol=1e-8)
    # forward mode gives the same
    np.testing.assert_allclose(float(jax.jit(jax.jacfwd(f))(M, e)), float(gM), rtol=1e-12)


def test_frozen_moment_tables_regenerate():
    # The regeneration (mpmath) on a few rows, and the frozen polynomials against direct mpmath
    # quadrature of the period average, off the interpolation points.
    for centred, table in ((True, _moment_tables.CENTRED), (False, _moment_tables.SWING)):
        regen = moments.generate_tables(4, centred, dps=30)
        for row, frozen in zip(regen, table):
            assert len(row) == len(frozen)
            np.testing.assert_allclose(row, frozen, rtol=1e-13, atol=1e-18)
    for j in (1, 7, 16):
        for m in (0.0, 0.137, 0.31, 0.5):
            for centred, table in ((True, _moment_tables.CENTRED), (False, _moment_tables.SWING)):
                g = (lambda th: mp.cos(2 * th) ** j) if centred else (lambda th: mp.cos(th) ** (2 * j))
                ref = mp.quad(lambda th: g(th) / mp.sqrt(1 - m * mp.sin(th) ** 2), [0, mp.pi / 2]) / mp.ellipk(m)
                got = np.polyval(np.array(table[j - 1]), 4 * m - 1)
                assert abs(got - float(ref)) < 3e-16, (j, m, centred)


def test_quotient_derivative_where_the_square_of_the_denominator_underflows():
    """d(x/y) = dx/y − x dy/y², exact in mpmath, at |y| from 1 down to 1e-300 (y² < 1e-308)."""
    grad = jax.jit(jax.grad(quotient, argnums=(0, 1)))  # one program for every y
    for y in (1.0, 1e-100, 1e-160, 1e-200, 1e-300):
        x = 2.5 * y
        dx, dy = grad(np.float64(x), np.float64(y))
        mx, my = mp.mpf(x), mp.mpf(y)
        assert float(quotient(x, y)) == float(mx / my)
        np.testing.assert_allclose([float(dx), float(dy)], [float(1 / my), float(-mx / my**2)], rtol=1e-15)
    assert float(grad(np.float64(1.0), np.float64(0.0))[1]) == 0.0  # 0 where the value is 0 by convention
