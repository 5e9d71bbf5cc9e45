"""Tests of nanosat_jax.elliptic against scipy and mpmath, identities and derivatives.

References: scipy.special (ellipk, ellipkm1, ellipe, elliprf, elliprd, elliprj, ellipj) where it is
accurate; mpmath at 40 digits where scipy is not (complete Π for |n| > 1, where the Carlson sum
cancels; Jacobi functions for m near 1, where scipy.special.ellipj loses digits).
"""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
import scipy.special as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from nanosat_jax import elliptic as el

mpmath.mp.dps = 40
RTOL = 1e-13


def assert_rel(actual, expected, rtol=RTOL):
    actual, expected = np.asarray(actual), np.asarray(expected)
    err = np.abs(actual - expected) / np.abs(expected)
    assert np.all(err <= rtol), f"max relative error {np.nanmax(err):.3g}"


def m_grid():
    """Dense m in [0, 1 − 1e-12]: linear, log-spaced towards 0 and towards 1, and negative m."""
    return np.concatenate(
        [
            np.linspace(0.0, 1 - 1e-12, 2001),
            np.logspace(-300, -1, 200),
            1 - np.logspace(-12, -1, 200),
            -np.logspace(-3, 6, 50),
        ]
    )


# --- values ----------------------------------------------------------------------------------


def test_complete_k_e_match_scipy():
    m = m_grid()
    assert_rel(el.ellipk(m), sp.ellipk(m))
    assert_rel(el.ellipe(m), sp.ellipe(m))


def test_ellipk_from_m1_keeps_digits_near_one():
    m1 = np.logspace(-300, 0, 301)
    assert_rel(el.ellipk(1 - m1, m1), sp.ellipkm1(m1))
    # With only m the information in m1 < 1e-16 is gone; with m1 it is kept.
    assert float(el.ellipk(1.0, 1e-30)) == pytest.approx(float(sp.ellipkm1(1e-30)), rel=RTOL)


def test_e_minus_m1k_matches_two_term_form_and_small_m_series():
    m = np.linspace(0.01, 1 - 1e-12, 500)
    assert_rel(el.ellip_e_minus_m1k(m), sp.ellipe(m) - (1 - m) * sp.ellipk(m), rtol=1e-12)
    # Small m: E − m1 K = (π m/4)(1 + m/8 + 3m²/64 + …) (from the hypergeometric series of K, E);
    # the two-term form has lost every digit here.
    m = np.logspace(-300, -6, 50)
    assert_rel(el.ellip_e_minus_m1k(m), np.pi * m / 4 * (1 + m / 8 + 3 * m**2 / 64))


def log_uniform(rng, size, lo=-20, hi=20):
    return 10.0 ** rng.uniform(lo, hi, size)


def test_carlson_match_scipy_random():
    rng = np.random.default_rng(0)
    x, y, z = (log_uniform(rng, 5000) for _ in range(3))
    x[::4] = 0.0  # at most one zero argument
    assert_rel(el.elliprf(x, y, z), sp.elliprf(x, y, z))
    assert_rel(el.elliprd(x, y, z), sp.elliprd(x, y, z))
    # R_J: p up to 1e4 max(x, y, z) (the documented range) and down to 1e-250 of it.
    scale = np.maximum(np.maximum(x, y), z)
    p = scale * 10.0 ** rng.uniform(-250, 4, x.size)
    assert_rel(el.elliprj(x, y, z, p), elliprj_reference(el.elliprj(x, y, z, p), x, y, z, p))


def elliprj_reference(ours, x, y, z, p):
    """scipy's elliprj, arbitrated by mpmath where the two disagree by more than RTOL.

    scipy's R_J is off by up to ~1e-11 when p and one argument are both far below the others.
    """
    ref = sp.elliprj(x, y, z, p)
    for i in np.flatnonzero(np.abs(np.asarray(ours) - ref) > RTOL * np.abs(ref)):
        ref[i] = float(mpmath.elliprj(*(mpmath.mpf(float(v[i])) for v in (x, y, z, p))))
    return ref


@pytest.mark.parametrize(
    "args",
    [
        (0.0, 1e-300, 1.0),
        (1e-300, 1e-300, 1.0),
        (0.0, 1.0, 1e-300),
        (1e-300, 1.0, 1.0),
        (0.0, 1e-150, 1.0),
        (1e-200, 1e-100, 1.0),
        (0.0, 1e-12, 1.0),
        (1.0, 1.0, 1.0),
    ],
)
def test_carlson_duplication_count_suffices_at_extreme_ratios(args):
    """The fixed step count is the whole error budget: check the extremes of the supported range."""
    assert_rel(el.elliprf(*args), sp.elliprf(*args))
    assert_rel(el.elliprd(*args), sp.elliprd(*args))
    if sorted(args)[1] >= 1e-100:  # R_J: at most one tiny argument (its documented range)
        for p in (1e-12, 0.5, 1.0):
            assert_rel(el.elliprj(*args, p), sp.elliprj(*args, p))


def pi_scipy(n, m):
    """Π(n | m) = R_F(0, m1, 1) + (n/3) R_J(0, m1, 1, 1 − n) from scipy (accurate for |n| ≤ 1)."""
    return sp.elliprf(0, 1 - m, 1) + n / 3 * sp.elliprj(0, 1 - m, 1, 1 - n)


def test_ellippi_small_n_matches_scipy_carlson():
    rng = np.random.default_rng(1)
    n = np.concatenate([np.linspace(-1, 1 - 1e-9, 400), 1 - np.logspace(-12, -1, 100)])
    m = np.concatenate([rng.uniform(0, 1, 400), 1 - np.logspace(-12, -1, 100)])
    assert_rel(el.ellippi(n, m), pi_scipy(n, m))


def test_ellippi_large_negative_n_matches_mpmath():
    """n < −1, where the Carlson sum cancels (Π ~ π/(2√−n)): mpmath.ellippi at 40 digits."""
    n, m = (a.ravel() for a in np.meshgrid([-1e6, -3e4, -1e3, -30.0, -1.5], [0.0, 1e-8, 0.3, 0.9, 1 - 1e-12]))
    expected = [float(mpmath.ellippi(mpmath.mpf(float(a)), mpmath.mpf(float(b)))) for a, b in zip(n, m)]
    assert_rel(el.ellippi(n, m), np.array(expected))


def test_ellippi_principal_value_above_one():
    """n > 1: Cauchy principal value. scipy's elliprj takes p = 1 − n < 0 as a principal value, and
    the Carlson sum is accurate where it does not cancel (m not small); mpmath's complex ellippi
    (real part) is slow there, so it checks a single point. At small m, Π = −π m/(4n) + O(m²)."""
    n, m = (a.ravel() for a in np.meshgrid([1.01, 1.5, 3.0, 10.0], [0.3, 0.9, 1 - 1e-12]))
    assert_rel(el.ellippi(n, m), pi_scipy(n, m))
    assert float(el.ellippi(10.0, 0.3)) == pytest.approx(
        float(mpmath.re(mpmath.ellippi(10, mpmath.mpf(0.3)))), rel=RTOL
    )
    n = np.array([1.01, 3.0, 1e3, 1e6])
    assert_rel(el.ellippi(n, 1e-14), -np.pi * 1e-14 / (4 * n), rtol=1e-13)
    assert np.all(np.asarray(el.ellippi(n, 0.0)) == 0.0)


def test_worked_example_of_physics_md():
    m = 0.126196267565
    assert float(el.ellipk(m)) == pytest.approx(1.62421280376, rel=1e-11)
    assert float(el.ellipe(m)) == pytest.approx(1.52000027294, rel=1e-11)
    assert float(el.ellippi_article(7.98732336742, m)) == pytest.approx(0.532770875941, rel=1e-11)
    assert float(el.ellippi_article(-0.132307740217, m)) == pytest.approx(1.7457398854, rel=1e-10)
    # The article's "+n" form is the Carlson sum R_F − (n/3) R_J(0, m1, 1, 1 + n).
    n = -0.132307740217
    assert_rel(el.ellippi_article(n, m), pi_scipy(-n, m))


def test_ellipj_matches_scipy_away_from_one():
    rng = np.random.default_rng(2)
    u = rng.uniform(-10, 10, 20000)
    m = np.concatenate([rng.uniform(0, 1 - 1e-6, 15000), 1 - np.logspace(-6, 0, 5000)])
    ours = el.ellipj(u, m)
    ref = sp.ellipj(u, m)
    # Relative accuracy, except near the zeros of sn, cn, dn where only the absolute error
    # ~ ε (1 + |u|) is meaningful (the argument u itself carries that much). scipy's dn is off by
    # up to ~1e-13 for 1 − m ~ 1e-6; where scipy and we disagree, mpmath decides.
    for name, a, b in zip(("sn", "cn", "dn", "am"), ours, ref):
        a = np.asarray(a)
        bound = RTOL * np.abs(b) + 4e-16 * (1 + np.abs(u))
        disputed = np.flatnonzero(np.abs(a - b) > bound) if name != "am" else []
        for i in disputed:
            b[i] = float(mpmath.ellipfun(name, u[i], m=mpmath.mpf(float(m[i]))))
        err = np.abs(a - b)
        assert np.all(err <= bound), f"{name}: worst excess {np.max(err / bound):.3g}"


@pytest.mark.parametrize("m1", [1e-6, 1e-9, 1e-13, 1e-16, 1e-30, 1e-300])
def test_ellipj_near_one_matches_mpmath(m1):
    m = mpmath.mpf(1) - mpmath.mpf(m1)
    u = np.array([-5.0, 0.1, 1.0, 3.0, 7.0, 12.0, 20.0, 40.0])
    ours = el.ellipj(u, float(m), m1)
    for name, values in zip(("sn", "cn", "dn"), ours):
        ref = np.array([float(mpmath.ellipfun(name, ui, m=m)) for ui in u])
        err = np.abs(np.asarray(values) - ref)
        assert np.all(err <= RTOL * np.abs(ref) + 4e-16 * (1 + np.abs(u))), (name, err)


def test_ellipj_near_one_matches_series_about_m_equal_one():
    """sn = tanh u + (m1/4)(sinh u cosh u − u) sech²u + O(m1²)  (DLMF 22.10.ii)."""
    u, m1 = np.linspace(-3, 3, 61), 1e-10
    sn = el.ellipj(u, 1 - m1, m1)[0]
    expected = np.tanh(u) + m1 / 4 * (np.sinh(u) * np.cosh(u) - u) / np.cosh(u) ** 2
    np.testing.assert_allclose(np.asarray(sn), expected, rtol=0, atol=1e-15)


# --- identities ------------------------------------------------------------------------------


def test_legendre_relation():
    m = np.concatenate([np.linspace(1e-6, 1 - 1e-6, 999), np.logspace(-12, -1, 50)])
    m1 = 1 - m
    k, e, kp, ep = map(np.asarray, (el.ellipk(m, m1), el.ellipe(m, m1), el.ellipk(m1, m), el.ellipe(m1, m)))
    assert_rel(e * kp + ep * k - k * kp, np.pi / 2)


def test_jacobi_identities():
    rng = np.random.default_rng(3)
    u = rng.uniform(-20, 20, 5000)
    m1 = 10.0 ** rng.uniform(-300, 0, 5000)
    m = 1 - m1
    sn, cn, dn, _ = map(np.asarray, el.ellipj(u, m, m1))
    np.testing.assert_allclose(sn**2 + cn**2, 1.0, rtol=0, atol=4e-16)
    np.testing.assert_allclose(dn**2 + m * sn**2, 1.0, rtol=0, atol=4e-16)


# --- derivatives -----------------------------------------------------------------------------


def central_difference(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


M_SMOOTH = np.array([0.0, 1e-10, 1e-3, 0.2, 0.5, 0.9, 0.999, -3.0])


@jax.jit
def _dk_de_d_e_m1k(m):
    """dK/dm, dE/dm and d(E − m1 K)/dm at each m (one compilation)."""
    return tuple(jax.vmap(jax.grad(f))(m) for f in (el.ellipk, el.ellipe, el.ellip_e_minus_m1k))


def test_dk_de_match_closed_forms():
    """dK/dm = (E − m1 K)/(2 m m1), dE/dm = (E − K)/(2m) (DLMF 19.4.1–2), finite at m = 0."""
    m = np.concatenate([M_SMOOTH, 1 - np.logspace(-12, -4, 9)])
    m1 = 1 - m
    dk, de, d_e_m1k = _dk_de_d_e_m1k(m)
    # (E − K)/(2m) = −R_D(0, m1, 1)/6 and (E − m1 K)/m = R_F − R_D/3: the forms without 0/0.
    rf, rd = sp.elliprf(0, m1, 1), sp.elliprd(0, m1, 1)
    assert_rel(dk, (rf - rd / 3) / (2 * m1), rtol=2e-13)
    assert_rel(de, -rd / 6, rtol=2e-13)
    assert_rel(d_e_m1k, sp.ellipk(m) / 2)
    assert float(jax.grad(el.ellipk)(0.0)) == pytest.approx(np.pi / 8, rel=RTOL)


def test_derivatives_near_one_through_m1():
    """Near m = 1 a difference in m is useless (m ± h rounds); differentiate in m1 instead.

    K' and E'' vary on the scale m1 and are ~1/m1, so a difference with h = 1e-5 m1 resolves them;
    E' is only O(log m1) and is checked against its closed form −dE/dm = R_D(0, m1, 1)/6.
    """
    m1 = np.array([1e-12, 1e-8, 1e-4])
    h = 1e-5 * m1
    k = lambda q: el.ellipk(1 - q, q)
    e = lambda q: el.ellipe(1 - q, q)
    dk, de = jax.jit(jax.vmap(jax.grad(k))), jax.jit(jax.vmap(jax.grad(e)))
    assert_rel(dk(m1), central_difference(k, m1, h), rtol=1e-8)
    assert_rel(de(m1), sp.elliprd(0, m1, 1) / 6)
    for f, df in ((k, dk), (e, de)):
        assert_rel(jax.jit(jax.vmap(jax.grad(jax.grad(f))))(m1), central_difference(df, m1, h), rtol=1e-8)


def test_first_and_second_derivatives_in_m_by_finite_differences():
    m = M_SMOOTH
    h = 1e-5 * np.minimum(1.0, 1 - m)  # m − h < 0 is inside the domain, so m = 0 is central too
    for f in (el.ellipk, el.ellipe, lambda q: el.ellippi(0.4, q)):
        grad = jax.jit(jax.vmap(jax.grad(f)))
        assert_rel(grad(m), central_difference(f, m, h), rtol=1e-8)
        hess = jax.jit(jax.vmap(jax.hessian(f)))
        assert_rel(hess(m), central_difference(grad, m, h), rtol=1e-7)


def test_ellippi_derivatives_match_dlmf_19_4():
    """∂Π/∂n and ∂Π/∂m (DLMF 19.4, written in the parameter m), valid for n ≠ 0, n ≠ m.

    The ∂Π/∂n formula cancels to O(m) for n > 1 (Π = O(m) there), hence m ≥ 0.05.

    ∂Π/∂m = (E/m1 − Π)/(2(m − n)); the sign was checked by finite differences and by the m → 0
    limit ∫ sin²θ dθ / (2(1 − n sin²θ)).
    """
    n, m = (a.ravel() for a in np.meshgrid([-1e4, -5.0, -0.7, 0.2, 0.95, 3.0], [0.05, 0.3, 0.9]))
    k, e, pi = sp.ellipk(m), sp.ellipe(m), np.asarray(el.ellippi(n, m))
    # (n, m) = (0, 0.3) for the last check rides in the same batch.
    dn, dm = map(np.asarray, jax.jit(jax.vmap(jax.grad(el.ellippi, argnums=(0, 1))))(np.r_[n, 0.0], np.r_[m, 0.3]))
    dn0, dn, dm = dn[-1], dn[:-1], dm[:-1]
    assert_rel(dn, (e + (m - n) * k / n + (n**2 - m) * pi / n) / (2 * (m - n) * (n - 1)), rtol=1e-12)
    assert_rel(dm, (e / (1 - m) - pi) / (2 * (m - n)), rtol=1e-11)
    # n = 0, where the formula is 0/0: ∂Π/∂n = ∫ sin²θ dθ/√(1 − m sin²θ) = (K − E)/m.
    expected = (sp.ellipk(0.3) - sp.ellipe(0.3)) / 0.3
    assert float(dn0) == pytest.approx(expected, rel=1e-13)


def test_carlson_gradients_match_dlmf_19_18():
    """∂R_F/∂z = −R_D(x, y, z)/6 (DLMF 19.18.1), and the Euler relation of R_J (degree −3/2)."""
    x, y, z, p = 0.3, 1.7, 2.9, 0.6
    gf = jax.grad(el.elliprf, argnums=(0, 1, 2))(x, y, z)
    for g, args in zip(gf, [(y, z, x), (z, x, y), (x, y, z)]):
        assert float(g) == pytest.approx(-sp.elliprd(*args) / 6, rel=1e-13)
    gj = jax.grad(el.elliprj, argnums=(0, 1, 2, 3))(x, y, z, p)
    euler = sum(float(g) * v for g, v in zip(gj, (x, y, z, p)))
    assert euler == pytest.approx(-1.5 * sp.elliprj(x, y, z, p), rel=1e-13)
    # With a zero argument held constant, the other partials stay finite (K = R_F(0, m1, 1)).
    g = jax.grad(lambda y, z: el.elliprf(0.0, y, z), argnums=(0, 1))(y, z)
    assert float(g[1]) == pytest.approx(-sp.elliprd(0.0, y, z) / 6, rel=1e-13)


def test_complete_rj_matches_mpmath_and_duplication_over_its_domain():
    """R_J(0, y, 1, p) by Bulirsch's cel against mpmath (30 digits) from y = 1e-300 and p = 1e-30 to 1e3,
    and against the duplication `elliprj` where both apply."""
    ys = np.geomspace(1e-300, 1.0, 13)
    ps = np.concatenate([np.geomspace(1e-30, 1e3, 12), [0.999, 1.0, 1.001]])
    Y, P = np.meshgrid(ys, ps)
    got = np.asarray(el.elliprj_complete(Y, P))
    with mpmath.workdps(30):
        ref = np.array([[float(mpmath.elliprj(0, mpmath.mpf(y), 1, mpmath.mpf(p))) for y in ys] for p in ps])
    assert np.max(np.abs(got / ref - 1)) < 2e-15
    common = (Y >= 1e-100) & (P <= 2.0)
    assert_rel(got[common], np.asarray(el.elliprj(0.0, Y, 1.0, P))[common], rtol=5e-15)


def test_complete_rj_gradient_matches_finite_differences_of_scipy():
    """∂R_J(0, y, 1, p)/∂(y, p) through the cel steps against central differences of scipy.special.elliprj."""
    y = np.array([1e-12, 1e-4, 0.05, 0.4, 0.9, 1.0])
    p = np.array([1e-6, 0.02, 0.5, 1.0, 1.7, 40.0])
    gy, gp = jax.vmap(jax.grad(el.elliprj_complete, argnums=(0, 1)))(jnp.asarray(y), jnp.asarray(p))
    for grad, i in ((gy, 0), (gp, 1)):
        h = 1e-5 * (y if i == 0 else p)
        up = [y + h, p] if i == 0 else [y, p + h]
        down = [y - h, p] if i == 0 else [y, p - h]
        fd = (sp.elliprj(0.0, up[0], 1.0, up[1]) - sp.elliprj(0.0, down[0], 1.0, down[1])) / (2 * h)
        assert_rel(np.asarray(grad), fd, rtol=1e-8)


def test_ellipj_derivatives():
    """d/du (sn, cn, dn, am) = (cn dn, −sn dn, −m sn cn, dn); d/dm by central differences."""
    u, m = (a.ravel() for a in np.meshgrid(np.linspace(-6, 6, 25), [0.0, 0.3, 0.99, 1 - 1e-9]))
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda u, m: jnp.stack(el.ellipj(u, m, 1 - m)), argnums=(0, 1))))
    du, dm = jac(u, m)
    sn, cn, dn, am = map(np.asarray, el.ellipj(u, m))
    expected = np.stack([cn * dn, -sn * dn, -m * sn * cn, dn], axis=-1)
    np.testing.assert_allclose(np.asarray(du), np.asarray(expected), rtol=0, atol=2e-14)
    smooth = m < 0.995  # a difference in m near 1 rounds; m = 0 is central too (m < 0 is valid)
    h = 1e-6
    f = lambda q: np.stack(el.ellipj(u, q, 1 - q), axis=-1)
    fd = (f(m + h) - f(m - h)) / (2 * h)  # O(h²/m1²) truncation: ~1e-9 relative at m = 0.99
    np.testing.assert_allclose(np.asarray(dm)[smooth], fd[smooth], rtol=1e-8, atol=1e-9)


def test_hessian_of_ellipj_in_u_and_m():
    def cn(p):
        return el.ellipj(p[0], p[1])[1]

    p = np.array([1.3, 0.7])
    h = 1e-5
    points = np.concatenate([p[None], p + h * np.eye(2), p - h * np.eye(2)])
    # The Hessian (forward over reverse, as jax.hessian) with the gradient as its primal: one compilation.
    hess, grads = map(np.asarray, jax.jit(jax.vmap(jax.jacfwd(lambda q: (jax.grad(cn)(q),) * 2, has_aux=True)))(points))
    fd = (grads[1:3] - grads[3:]) / (2 * h)
    np.testing.assert_allclose(hess[0], fd, rtol=1e-7, atol=1e-9)


# --- transformations -------------------------------------------------------------------------


def test_no_nan_on_domain_including_m_zero_and_derivatives():
    """Values, gradients and Hessians are finite on [0, 1): exactly m = 0, and 1 − m down to 1e-100
    (the Hessian ~ 1/m1² overflows, correctly, only below ~1e-154)."""
    m1 = np.concatenate([[1.0], np.linspace(1, 1e-12, 41), np.logspace(-100, -1, 12)])
    m = 1 - m1
    k = lambda q, q1: el.ellipk(q, q1)
    e = lambda q, q1: el.ellipe(q, q1)
    cn = lambda q, q1: el.ellipj(0.7, q, q1)[1]
    first_order = (
        lambda q, q1: el.ellip_e_minus_m1k(q, q1),
        lambda q, q1: el.ellippi(0.5, q, q1),
        lambda q, q1: el.ellippi(-20.0, q, q1),
    )
    both = lambda f: (f, jax.grad(f, argnums=(0, 1)))

    @jax.jit
    def everything(m, m1):
        fs = [g for f in (k, e, cn) + first_order for g in both(f)]
        fs += [jax.hessian(f, argnums=(0, 1)) for f in (k, e, cn)]
        return [jax.vmap(f)(m, m1) for f in fs]

    for leaf in jax.tree_util.tree_leaves(everything(m, m1)):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_jit_vmap_jacfwd_agree_with_eager():
    m = jnp.linspace(0.0, 0.99, 7)
    n = jnp.linspace(-3.0, 0.9, 7)
    eager = el.ellippi(n, m)
    np.testing.assert_allclose(np.asarray(jax.jit(el.ellippi)(n, m)), np.asarray(eager), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(jax.vmap(el.ellippi)(n, m)), np.asarray(eager), rtol=1e-15)
    jac = jax.jacfwd(el.ellipe)(m)
    np.testing.assert_allclose(np.diag(np.asarray(jac)), np.asarray(jax.vmap(jax.grad(el.ellipe))(m)), rtol=1e-14)
    jac_rev = jax.jacrev(el.ellipe)(m)
    np.testing.assert_allclose(np.asarray(jac_rev), np.asarray(jac), rtol=1e-14, atol=0)


@jax.jit
def _ellipj_and_pi(u, m):
    """(sn, cn, dn, am)(u | m) and Π(u/10 | m), broadcast (one compilation per shape, not one per operation)."""
    return el.ellipj(u, m), el.ellippi(u / 10, m)


@settings(max_examples=6, deadline=None)
@given(
    shapes=hnp.mutually_broadcastable_shapes(num_shapes=2, max_dims=3, max_side=3),
    data=st.data(),
)
def test_broadcasting_matches_elementwise(shapes, data):
    u = data.draw(hnp.arrays(np.float64, shapes.input_shapes[0], elements=st.floats(-8, 8)))
    m = data.draw(hnp.arrays(np.float64, shapes.input_shapes[1], elements=st.floats(0, 0.999)))
    (sn, cn, dn, am), pi = _ellipj_and_pi(u, m)
    assert sn.shape == pi.shape == shapes.result_shape
    ub, mb = np.broadcast_arrays(u, m)
    ref = sp.ellipj(ub, mb)
    np.testing.assert_allclose(np.asarray(sn), ref[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.asarray(pi), pi_scipy(ub / 10, mb), rtol=1e-13)


def _ke_series_coefficients(n_points=64, rel_cut=2e-18):
    """The four polynomials of ``el.k_e_series`` regenerated by mpmath (see elliptic.py)."""
    with mpmath.workdps(40):
        def funcs(y):
            K, E = mpmath.ellipk(y), mpmath.ellipe(y)
            D, L = 3 * (K - E) / y, mpmath.log(y)
            return [K, D, mpmath.ellipk(1 - y) + L * K / mpmath.pi, mpmath.ellipe(1 - y) + y * L * D / (3 * mpmath.pi)]

        th = [mpmath.pi * (j + mpmath.mpf(1) / 2) / n_points for j in range(n_points)]
        vals = [funcs((mpmath.cos(t) + 1) / 4) for t in th]
        out = []
        for f in range(4):
            c = [2 * mpmath.fsum(vals[j][f] * mpmath.cos(k * th[j]) for j in range(n_points)) / n_points
                 for k in range(n_points)]
            c[0] /= 2
            keep = max(k for k in range(n_points) if abs(c[k]) > rel_cut * abs(c[0])) + 1
            polys = [[mpmath.mpf(1)], [mpmath.mpf(0), mpmath.mpf(1)]]
            for k in range(2, keep):
                nxt = [mpmath.mpf(0)] * (k + 1)
                for i, v in enumerate(polys[-1]):
                    nxt[i + 1] += 2 * v
                for i, v in enumerate(polys[-2]):
                    nxt[i] -= v
                polys.append(nxt)
            mono = [mpmath.mpf(0)] * keep
            for k in range(keep):
                for i, v in enumerate(polys[k]):
                    mono[i] += c[k] * v
            out.append([float(v) for v in mono[::-1]])
        return out


def test_series_k_e_coefficients_regenerate():
    for stored, fresh in zip((el._KE_K, el._KE_RD, el._KE_PK, el._KE_PE), _ke_series_coefficients()):
        assert len(stored) == len(fresh)
        np.testing.assert_allclose(stored, fresh, rtol=1e-14, atol=0)


@jax.jit
def _series_and_duplication_grads(q):
    """d/dm1 of (R_F, R_D)(0, m1, 1) at each m1 = q: by `el.k_e_series` and by the duplication."""
    series = tuple(jax.vmap(jax.grad(lambda x, i=i: el.k_e_series(x)[i]))(q) for i in (0, 1))
    duplication = tuple(jax.vmap(jax.grad(lambda x, f=f: f(0.0, x, 1.0)))(q) for f in (el.elliprf, el.elliprd))
    return series, duplication


def test_series_k_e_match_scipy_mpmath():
    """The polynomial R_F(0, m1, 1), R_D(0, m1, 1) used by the averaging module on its range
    0 ≤ m1 ≤ 1 (both sides of the switch at m1 = ½, m1 down to 1e-300), and their first and
    second derivatives."""
    rng = np.random.default_rng(7)
    m1 = np.concatenate([np.logspace(-300, 0, 301), np.linspace(1e-6, 1, 500), rng.uniform(0, 1, 2000),
                         1 - np.logspace(-17, np.log10(0.5), 200), [0.5, np.nextafter(0.5, 0), np.nextafter(0.5, 1)]])
    rf, rd = jax.jit(el.k_e_series)(m1)
    assert_rel(rf, sp.elliprf(0, m1, 1), rtol=RTOL)
    assert_rel(rd, sp.elliprd(0, m1, 1), rtol=RTOL)
    rf0, rd0 = el.elliprf(0.0, m1, 1.0), el.elliprd(0.0, m1, 1.0)  # the duplication
    assert_rel(rf, rf0, rtol=2e-15)
    assert_rel(rd, rd0, rtol=3e-15)
    sub = m1[::23]
    assert_rel(rf[::23], [float(mpmath.elliprf(0, v, 1)) for v in sub], rtol=1e-15)
    assert_rel(rd[::23], [float(mpmath.elliprd(0, v, 1)) for v in sub], rtol=2e-15)
    rf_end, rd_end = el.k_e_series(jnp.array([0.0, 1.0]))
    assert np.all(np.isinf(np.asarray(rf_end[:1]))) and np.all(np.isinf(np.asarray(rd_end[:1])))
    assert_rel(rf_end[1:], [np.pi / 2])
    assert_rel(rd_end[1:], [3 * np.pi / 4])
    # dK/dm1 = −(R_F − R_D/3)/(2 m1) (DLMF 19.4.1 in the complementary parameter); dR_D/dm1
    # against the duplication's (exact-identity) derivative.
    # (The closed form cancels below m1 ~ 1e-12: the duplication's derivative is the reference there.)
    q = np.concatenate([np.logspace(-12, 0, 40), np.linspace(0.01, 0.99, 99), [0.5, np.nextafter(0.5, 0)]])
    q = np.concatenate([np.logspace(-250, 0, 60), q])
    series, duplication = _series_and_duplication_grads(q)
    assert_rel(series[0][60:], -(sp.elliprf(0, q[60:], 1) - sp.elliprd(0, q[60:], 1) / 3) / (2 * q[60:]), rtol=1e-13)
    for d, d0 in zip(series, duplication):
        assert_rel(d, d0, rtol=1e-13)
    d2 = jax.jit(jax.vmap(jax.hessian(lambda x: jnp.stack(el.k_e_series(x)))))(m1[m1 > 1e-150])
    assert np.all(np.isfinite(np.asarray(d2)))
