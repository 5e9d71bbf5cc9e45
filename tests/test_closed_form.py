"""Tests of nanosat_jax.closed_form against docs/physics.md values, quadrature and a rigid-body reference."""

import subprocess
import sys
import textwrap

import nanosat_jax  # noqa: F401  (enables float64 first)

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from nanosat_jax import closed_form as av, descent, elliptic
from nanosat_jax.closed_form import Oscillation, action as cf_action
from nanosat_jax.elliptic import ellippi_article
from mp_reference import action as mp_action, polyroots, polyval


# ----------------------------------------------------------------------------- reference
def rigid_body_rhs(a_of_t, Jx):
    """Non-singular reduced model: body rates ω, flow direction e_V in body axes (Jn = 1).

    J ω̇ = (J ω) × ω − a (x̂ × e), ė = e × ω, written out in scalars (the adiabatic test needs
    ~1e5 evaluations; np.cross made that ~20 s).
    """

    def rhs(t, y):
        w1, w2, w3, e1, e2, e3 = y
        a = a_of_t(t)
        return [
            0.0,  # (J ω) × ω has no x component for Jy = Jz, nor has x̂ × e
            (1.0 - Jx) * w3 * w1 + a * e3,
            (Jx - 1.0) * w1 * w2 - a * e2,
            e2 * w3 - e3 * w2,
            e3 * w1 - e1 * w3,
            e1 * w2 - e2 * w1,
        ]

    return rhs


def initial_vector(alpha0, phi0, alpha_dot0, omega_perp0, R, Jx):
    wy = alpha_dot0 * np.cos(phi0) - omega_perp0 * np.sin(phi0)
    wz = alpha_dot0 * np.sin(phi0) + omega_perp0 * np.cos(phi0)
    e = [np.cos(alpha0), -np.sin(alpha0) * np.sin(phi0), np.sin(alpha0) * np.cos(phi0)]
    return np.array([R / Jx, wy, wz, *e])


def integrate(state, a, t_end, Jx=0.4, t_eval=None, rtol=1e-12, atol=1e-14):
    a_of_t = a if callable(a) else (lambda t: a)
    return solve_ivp(
        rigid_body_rhs(a_of_t, Jx), (0.0, t_end), state, method="DOP853", rtol=rtol, atol=atol,
        t_eval=t_eval, dense_output=t_eval is None,
    )


def alpha_of(y):
    return np.arctan2(np.hypot(y[4], y[5]), y[3])


CASES = [  # alpha0, phi0, alpha_dot0, omega_perp0, R, a
    (0.4, 0.3, 0.5, 0.2, 0.3, -1.0),
    (1.2, -1.0, 0.0, 0.6, 0.8, -2.0),
    (0.05, 0.7, 0.03, 0.01, 0.02, -1.0),
    (2.5, 0.1, 0.4, -0.3, 0.1, -1.0),
]


def test_reference_conserves_energy_and_G():
    al, ph, ad, wp, R, a = CASES[0]
    Jx = 0.4
    sol = integrate(initial_vector(al, ph, ad, wp, R, Jx), a, 20.0, Jx)
    y = sol.sol(np.linspace(0, 20, 200))
    w, e = y[:3], y[3:]
    G = w[0] * Jx * e[0] + w[1] * e[1] + w[2] * e[2]  # (J ω)·e_V / Jn
    E = 0.5 * (w[1] ** 2 + w[2] ** 2 + (Jx * w[0]) ** 2) + a * e[0]
    E0 = 0.5 * (ad**2 + wp**2 + R**2) + a * np.cos(al)
    assert np.allclose(G, R * np.cos(al) + wp * np.sin(al), atol=1e-11)
    assert np.allclose(E, E0, atol=1e-11)


# ----------------------------------------------------------------------------- worked example
def test_worked_example():
    a, R, G = -1.0, 0.3, 0.5
    o = Oscillation.from_alpha_max(np.deg2rad(45.0), R, G, a)
    E = a * o.x1 + (R * R + G * G - 2 * R * G * o.x1) / (2 * (1 - o.x1**2))
    ee = o.rf - (o.m / 3.0) * o.rd  # E in Carlson form (K = R_F)
    ref = dict(E=-0.579238815543, x1=0.707106781187, x2=0.967410406098, eta=1.03134438892,
               m=0.126196267565, gamma=1.01555127341, T=3.19868202874, K=1.62421280376,
               Ek=1.52000027294, n1=7.98732336742, n2=-0.132307740217, Pi1=0.532770875941,
               J=0.216756779251, cos=0.835064436817)
    got = dict(E=E, x1=o.x1, x2=o.x2, eta=o.eta, m=o.m, gamma=o.gamma, T=o.period, K=o.K, Ek=ee,
               n1=o.amp / o.v2, n2=-o.amp / (1 + o.x2), Pi1=ellippi_article(o.amp / o.v2, o.m), J=o.action(),
               cos=o.mean_cos_powers(1)[1])
    for k, v in ref.items():
        assert abs(float(got[k]) - v) < 1e-10 * max(1.0, abs(v)) + 1e-11, k
    # Π2 (article "+n" convention), printed 1.7457398854
    assert abs(float(ellippi_article(-o.amp / (1 + o.x2), o.m)) - 1.7457398854) < 1e-9
    assert abs(np.rad2deg(float(o.alpha_min)) - 14.66775585) < 1e-7
    # the constants path reproduces it from the 12-digit E
    assert abs(float(av.action_integral(R, G, a, ref["E"])) - ref["J"]) < 1e-10


# ----------------------------------------------------------------------------- action vs quadrature
@pytest.mark.parametrize(
    "alpha_max, R, G, a",
    [(0.3, 0.0, 0.0, -1.0), (1.0, 0.3, 0.5, -1.0), (2.0, 0.5, 0.5, -2.0), (3.0, 0.0, 1e-3, -1.0),
     (0.1, 0.02, 0.021, -1.0), (1.5, 2.0, 1.0, -0.5), (0.05, 1e-3, 1e-3 + 1e-6, -1.0)],
)
def test_action_against_quadrature(alpha_max, R, G, a):
    o = Oscillation.from_alpha_max(alpha_max, R, G, a)
    x1, x2, x0 = (float(v) for v in (o.x1, o.x2, o.x0))
    A, v2, w1, d10 = (float(v) for v in (o.amp, o.v2, o.w1, o.d10))
    # ∫√f/(1 − u²) du with u = x1 + A sin²φ and f, 1 ∓ u from root differences.
    def integrand(phi):
        s, c = np.sin(phi) ** 2, np.cos(phi) ** 2
        f = 2 * abs(a) * (A * s) * (A * c) * (d10 + A * s)
        return np.sqrt(f) * 2 * A * np.sin(phi) * np.cos(phi) / ((v2 + A * c) * (w1 + A * s))
    pts = [np.sqrt(v2 / A) * k for k in (0.1, 1.0, 10.0) if 0 < np.sqrt(v2 / A) * k < 1.5]
    ref, _ = quad(integrand, 0, np.pi / 2, points=pts or None, epsabs=0, epsrel=1e-13, limit=400)
    assert abs(float(o.action()) - ref) <= 1e-10 * ref
    # half the closed-loop action: the time integral of α̇² over one period
    assert x0 <= -1 <= x1 <= x2 <= 1


@jax.jit
def _batch_action(al):
    """J (rad/s) of the oscillations α_max = al (rad), R, G, a = 0.3, 0.31, −1, computed as one batch."""
    return Oscillation.from_alpha_max(al, 0.3, 0.31, -1.0).action()


def test_action_of_a_batch_is_that_of_its_samples():
    """The small-amplitude quadrature runs only when some sample of the batch needs it: a batch
    mixing both regimes, and each regime alone, give every sample the scipy quadrature of eq. 7."""
    al = jnp.asarray([0.05, 0.08, 2.0, 3.0])  # quadrature for the first two, eq. 7 for the last two
    R, G, a = 0.3, 0.31, -1.0
    mixed = np.asarray(_batch_action(al))
    # Each regime alone as a batch of the same size (its two samples twice): one compilation.
    parts = np.concatenate([np.asarray(_batch_action(np.tile(np.asarray(al)[i:i + 2], 2)))[:2] for i in (0, 2)])
    for k, alpha_max in enumerate(np.asarray(al)):
        o = Oscillation.from_alpha_max(float(alpha_max), R, G, a)
        A, v2, w1, d10 = (float(v) for v in (o.amp, o.v2, o.w1, o.d10))

        def integrand(phi):
            s, c = np.sin(phi) ** 2, np.cos(phi) ** 2
            f = 2 * abs(a) * (A * s) * (A * c) * (d10 + A * s)
            return np.sqrt(f) * 2 * A * np.sin(phi) * np.cos(phi) / ((v2 + A * c) * (w1 + A * s))

        ref, _ = quad(integrand, 0, np.pi / 2, epsabs=0, epsrel=1e-13, limit=400)
        assert abs(mixed[k] - ref) <= 1e-10 * ref and abs(parts[k] - ref) <= 1e-10 * ref, k
    o = Oscillation.from_alpha_max(al, R, G, a)
    quadrature = np.asarray((o.amp < cf_action.A_QUAD) & (o.m < 0.5))
    assert quadrature.tolist() == [True, True, False, False]


def test_action_planar_limit_and_kink():
    a, al = -1.7, 1.1
    o = Oscillation.from_alpha_max(al, 0.0, 0.0, a)
    from scipy.special import ellipe, ellipk
    k2 = np.sin(al / 2) ** 2
    assert abs(float(o.action()) - 4 * np.sqrt(-a) * (ellipe(k2) - (1 - k2) * ellipk(k2))) < 1e-12
    # J = J_smooth − (π/2)|G − R|: slope in G jumps by π across G = R
    f = lambda G: float(Oscillation.from_alpha_max(al, 0.4, G, a).action())
    h = 1e-5
    left, right = (f(0.4) - f(0.4 - h)) / h, (f(0.4 + h) - f(0.4)) / h
    assert abs((left - right) - np.pi) < 1e-3


# ----------------------------------------------------------------------------- action derivatives
def _mp_central(fn, x, k, rel=1e-10):
    """Central difference of the mpmath function ``fn`` in its k-th argument, step rel·max(|x_k|, 1e-3)."""
    import mpmath as mp

    h = mp.mpf(rel) * max(abs(x[k]), mp.mpf("1e-3"))
    up, dn = list(x), list(x)
    up[k] += h
    dn[k] -= h
    return (fn(*up) - fn(*dn)) / (2 * h)


@pytest.mark.parametrize(
    "state",
    [(1.0, 0.3, 0.5, -1.0), (2.0, 0.5, 0.5 + 1e-7, -2.0), (2.9, 0.2, -0.19, -1.0), (0.05, 1e-3, 1e-3 + 1e-6, -1.0),
     (3.1, 1e-3, 1.2e-3, -1.0), (1.5, 2.0, 1.0, -0.5), (0.3, 0.0, 0.0, -1.0)],
    ids=["libration", "near G=R", "near G=-R", "small amplitude", "near separatrix", "large R", "planar"],
)
def test_action_partials_against_mpmath(state):
    """∂J/∂(α_max, R, G, a) at fixed α_max in closed form (`Oscillation.action_partials`: the
    period averages of ∂f/∂λ, third-kind integrals) against central differences of an mpmath
    quadrature of eq. 7 at 30 digits. (Differentiating the action's code instead missed by up
    to 7e-8 relative near G = R.)"""
    import mpmath as mp

    got = [float(v) for v in Oscillation.from_alpha_max(*state).action_partials()]

    def J(al, R, G, a):
        x1 = mp.cos(al)
        E = a * x1 + (R**2 + G**2 - 2 * R * G * x1) / (2 * (1 - x1**2))
        return mp_action(R, G, a, E, x1 + mp.mpf("1e-15"))

    with mp.workdps(30):
        x = [mp.mpf(v) for v in state]
        for k in range(4):
            fd = float(_mp_central(J, x, k))
            assert abs(got[k] - fd) <= 1e-12 * abs(fd) + 1e-15, (k, got[k], fd)


def _on_g_minus_r(al, ad, R, a, dG=0.0):
    """(α0, α̇0, ω⊥0, R, a) with G = R cos α0 + ω⊥0 sin α0 = −R + dG."""
    return (al, ad, (dG - R * (1 + np.cos(al))) / np.sin(al), R, a)


INITIAL_STATES = {
    "libration": (0.4, 0.3, 0.2, 0.1, -1.0),
    "small amplitude": (0.01, 1e-3, 1e-3, 1e-3, -1.0),
    "large swing": (2.5, 0.4, -0.3, 0.2, -1.0),
    "planar rotation over the top": (0.1, 2.3, 0.0, 0.0, -1.0),
    "over the top with G=-R": _on_g_minus_r(0.5, 2.5, 0.3, -1.0),
    # Librations reaching within 1 + cos α_max ≈ (G + R)²/4 of π: J's slope near its G = −R kink.
    "G+R=1e-4": _on_g_minus_r(0.5, 2.5, 0.3, -1.0, 1e-4),
    "G+R=1e-6": _on_g_minus_r(0.5, 2.5, 0.3, -1.0, 1e-6),
    "G+R=1e-8": _on_g_minus_r(0.5, 2.5, 0.3, -1.0, 1e-8),
    "G+R=1e-12": _on_g_minus_r(0.5, 2.5, 0.3, -1.0, 1e-12),
}


def _on_g_equal_r(al, ad, R, a, dG):
    """(α0, α̇0, ω⊥0, R, a) with G = R cos α0 + ω⊥0 sin α0 = R − dG."""
    return (al, ad, (R - dG - R * np.cos(al)) / np.sin(al), R, a)


# Librations whose α_min nears 0 (1 − cos α_min ≈ (R − G)²/…): the roots' derivatives there.
NEAR_G_EQUAL_R = {f"G=R-{d:g}": _on_g_equal_r(0.8, 0.3, 0.4, -1.0, d) for d in (1e-5, 1e-8, 1e-11)}


_BETA_SERIES = jnp.array([1.0, 0.3, -0.2, 0.1, 0.05])  # β(α) = Σ c_i cosⁱα, m²/kg


def _outputs(s):
    o = Oscillation.from_initial_state(*s)
    return jnp.stack([o.action(), o.alpha_max, o.period, o.mean_ballistic_coefficient(_BETA_SERIES)])


@pytest.fixture(scope="module")
def jacobians():
    """d(J, α_max, T, β̄)/d(α0, α̇0, ω⊥0, R, a) of every `INITIAL_STATES` and `NEAR_G_EQUAL_R`
    entry: name → (eager, jitted), each (4, 5)."""
    named = {**INITIAL_STATES, **NEAR_G_EQUAL_R}
    jac = jax.vmap(jax.jacfwd(_outputs))
    states = np.array(list(named.values()))
    return dict(zip(named, zip(np.asarray(jac(states)), np.asarray(jax.jit(jac)(states)))))


@pytest.mark.parametrize("name", list(INITIAL_STATES))
def test_action_derivative_from_the_initial_state_against_mpmath(name, jacobians):
    """The forward derivative of J (closed form, through the roots of `Oscillation.from_initial_state`),
    eager and jitted, against central differences of the mpmath quadrature of eq. 7 from
    (α0, α̇0, ω⊥0, R, a). Over the top (1 + x1 = 0, G = −R) J has a kink in R and ω⊥0; the central
    difference gives the mean of its one-sided slopes, as the closed form does. Near the kink
    (a libration with α_max within ~|G + R|²/8 of π) the derivative is the one-sided slope there:
    at fixed α_max its terms would each grow as 1/(1 + cos α_max) and cancel."""
    import mpmath as mp

    state = INITIAL_STATES[name]
    eager, jitted = (jac[0] for jac in jacobians[name])
    over = name == "over the top with G=-R"

    def J(al, ad, wp, R, a):
        u0, s0 = mp.cos(al), mp.sin(al)
        G = R * u0 + wp * s0
        E = (ad**2 + wp**2 + R**2) / 2 + a * u0
        return mp_action(R, G, a, E, u0)

    near_kink = name.startswith("G+R")
    # Near the kink the step stays far inside the distance to it (|G + R| ≥ 1e-12 here: the
    # difference's error is (step/|G + R|)² relative), at 40 digits.
    with mp.workdps(40 if near_kink else 30):
        x = [mp.mpf(float(v)) for v in state]
        if over:  # on the kink exactly (in float64 G + R is ~1e-17, a central difference would see that)
            x[2] = -x[3] * (1 + mp.cos(x[0])) / mp.sin(x[0])
        assert bool(Oscillation.from_initial_state(*state).stabilized) == (not name.startswith(("over", "planar")))
        rel = 1e-18 if near_kink else 1e-10
        for k in range(5):
            fd = float(_mp_central(J, x, k, rel))
            for how, got in (("eager", eager[k]), ("jit", jitted[k])):
                assert abs(got - fd) <= 1e-9 * abs(fd) + 1e-12, (how, k, got, fd)


_NEAR_A_POLE = [*NEAR_G_EQUAL_R, "G+R=1e-4", "G+R=1e-6", "G+R=1e-8", "G+R=1e-12"]


@pytest.mark.parametrize("name", _NEAR_A_POLE)
def test_root_derivatives_near_a_pole_against_mpmath(name, jacobians):
    """dα_max, dT and dβ̄ from the state, eager and jitted, against central differences of the
    cubic's roots and of the quadrature of ⟨β⟩ at 60 digits (mpmath), where a turning point nears
    a pole: 1 − cos α_min vanishes as (R − G)² (G ≈ R), 1 + cos α_max as (R + G)² (G ≈ −R). The
    amplitude's derivative is taken with 1 ∓ x in the expansion about that pole which resolves it
    (about u0 it would lose ~ε/|R ∓ G|: 6e-9 relative at R − G = 1e-8; and where 1 + x1 < ε the
    root about u0 is clipped at −1, which dropped d(1 + x1): dβ̄ off by 3e-7 at R + G = 1e-8), and
    the third root's product form has its (R + G)² cancelled against w1 (its derivative lost
    ~ε/|R + G|: dT 4e-10 at 1e-6)."""
    import mpmath as mp

    def roots(al, ad, wp, R, a):
        u0, s0 = mp.cos(al), mp.sin(al)
        G = R * u0 + wp * s0
        E = (ad**2 + wp**2 + R**2) / 2 + a * u0
        x0, x1, x2 = sorted(mp.re(r) for r in polyroots([2 * a, -2 * E, 2 * R * G - 2 * a, 2 * E - R**2 - G**2],
                                                           maxsteps=800, extraprec=800))
        return a, x0, x1, x2

    def alpha_max_and_period(*s):
        a, x0, x1, x2 = roots(*s)
        return mp.acos(x1), 2 * mp.ellipk((x2 - x1) / (x2 - x0)) / mp.sqrt(-a * (x2 - x0) / 2)

    def beta_bar(*s):
        # ⟨β⟩ over u = x1 + (x2 − x1) sin²θ: dt ∝ du/√f = 2 dθ/√(−2a (u − x0)), no end singularity
        a, x0, x1, x2 = roots(*s)
        u = lambda th: x1 + (x2 - x1) * mp.sin(th) ** 2  # noqa: E731
        w = lambda th: 1 / mp.sqrt(-2 * a * (u(th) - x0))  # noqa: E731
        beta = lambda th: sum(float(c) * u(th) ** i for i, c in enumerate(_BETA_SERIES))  # noqa: E731
        nodes = [0, mp.pi / 4, mp.pi / 2]
        return mp.quad(lambda th: w(th) * beta(th), nodes) / mp.quad(w, nodes)

    state = {**NEAR_G_EQUAL_R, **INITIAL_STATES}[name]
    # The functions bend on the scale |R ∓ G| (down to 1e-12): a step of 1e-24 keeps the
    # difference's truncation error (step/|R ∓ G|)² below 1e-20; the cubic's constant term
    # −(R + G)² cancels to 1e-24 in coefficients of size 1, so 60 digits (45 gave 1e-10 errors).
    with mp.workdps(60):
        x = [mp.mpf(float(v)) for v in state]
        refs = [lambda *s: alpha_max_and_period(*s)[0], lambda *s: alpha_max_and_period(*s)[1], beta_bar]
        for row, what, ref in zip((1, 2, 3), ("alpha_max", "period", "beta_bar"), refs):
            fd = np.array([float(_mp_central(ref, x, k, 1e-24)) for k in range(5)])
            for how, jac in zip(("eager", "jit"), jacobians[name]):
                err = np.max(np.abs(jac[row] - fd)) / np.max(np.abs(fd))
                assert err <= 1e-13, (what, how, err)


# ----------------------------------------------------------------------------- eq. 5, T, N_i
@pytest.mark.parametrize("case", CASES)
def test_closed_form_against_integration(case):
    al, ph, ad, wp, R, a = case
    o = Oscillation.from_initial_state(al, ad, wp, R, a)
    T = float(o.period)
    # start the integration at α_max: propagate to the first turning point with the reference
    sol = integrate(initial_vector(al, ph, ad, wp, R, 0.4), a, 4 * T)
    udot = lambda t: (lambda y: y[4] * y[2] - y[5] * y[1])(sol.sol(t))  # d(e_Vx)/dt
    ts = np.linspace(0, 4 * T, 4000)
    ud = udot(ts)
    i = np.nonzero((ud[:-1] > 0) != (ud[1:] > 0))[0]
    roots = [brentq(udot, ts[j], ts[j + 1], xtol=1e-14) for j in i]
    cos_at = sol.sol(np.array(roots))[3]
    maxima = [r for r, c in zip(roots, cos_at) if c < 0.5 * (float(o.x1) + float(o.x2))]
    t0 = maxima[0]
    assert abs((maxima[2] - maxima[0]) / 2 - T) < 1e-8 * T
    tt = np.linspace(0, 3 * T, 301)
    yref = sol.sol(t0 + tt)
    assert np.max(np.abs(np.asarray(o.cos_alpha(tt)) - yref[3])) < 1e-8
    assert np.max(np.abs(np.asarray(o.alpha(tt)) - alpha_of(yref))) < 1e-8
    # N_i against periodic-trapezoid time averages over one period
    n = 400
    tau = t0 + T * np.arange(n) / n
    u = sol.sol(tau)[3]
    N = np.asarray(o.mean_cos_powers(6))
    assert np.allclose(N, [np.mean(u**i) for i in range(7)], atol=1e-9, rtol=0)


def test_constants_path_matches_state_path():
    for al, ph, ad, wp, R, a in CASES:
        o = Oscillation.from_initial_state(al, ad, wp, R, a)
        G = R * np.cos(al) + wp * np.sin(al)
        E = 0.5 * (ad**2 + wp**2 + R**2) + a * np.cos(al)
        x1, x2, x0 = av.turning_points(R, G, a, E)
        assert np.allclose([x1, x2, x0], [o.x1, o.x2, o.x0], atol=1e-10)
        assert abs(float(av.period(R, G, a, E)) - float(o.period)) < 1e-9


def test_tiny_amplitude_precise_paths():
    # α0 = 1e-7 rad: the state path keeps full relative precision of the amplitude
    al, ad, wp, R, a = 1e-7, 0.0, 0.0, 0.0, -1.0
    o = Oscillation.from_initial_state(al, ad, wp, R, a)
    assert abs(float(o.alpha_max) / al - 1) < 1e-12
    assert abs(float(o.period) - np.pi) < 1e-12  # period of α ≥ 0: half the planar swing
    o = Oscillation.from_alpha_max(3e-6, 1e-6, 1.2e-6, -2.0)
    assert abs(float(o.alpha_max) / 3e-6 - 1) < 1e-12


def test_mean_branches_agree():
    # recurrence (m ≥ ½) vs Gauss–Legendre (m < ½) evaluated on the same oscillation
    for al in (1.6, 2.0, 2.4):
        o = Oscillation.from_alpha_max(al, 0.1, 0.15, -1.0)
        gl = _powers_fine(o)
        assert np.allclose(o.mean_cos_powers(6), gl, atol=1e-11)
        beta = lambda x: 1.0 + 0.5 * jnp.cos(x) + 0.2 * jnp.cos(x) ** 2 + jnp.abs(jnp.sin(x))
        # sinh-mapped Gauss–Legendre (α_min ≈ 0.03 rad here: |sin α| is near-singular) vs adaptive
        ref = _theta_average_fine(o, beta)
        assert abs(float(o.mean_value(beta)) - ref) < 1e-10


def _powers_fine(o):
    """⟨cos^i⟩ by the Gauss–Legendre branch regardless of m (fine grid for m near 1)."""
    return np.array([_theta_average_fine(o, lambda x, i=i: jnp.cos(x) ** i) for i in range(7)])


def _theta_average_fine(o, fn):
    m, m1 = float(o.m), float(o.m1)
    w = lambda th: 1.0 / np.sqrt(m1 + m * np.cos(th) ** 2)
    def g(th):
        om = float(o.v2) + float(o.amp) * np.sin(th) ** 2
        op = float(o.w1) + float(o.amp) * np.cos(th) ** 2
        return float(fn(2 * np.arctan2(np.sqrt(om), np.sqrt(op)))) * w(th)
    return quad(g, 0, np.pi / 2, epsabs=0, epsrel=1e-13, limit=200)[0] / quad(w, 0, np.pi / 2, epsrel=1e-14)[0]


def test_fit_error_of_box_drag():
    o = Oscillation.from_alpha_max(0.8, 0.05, 0.08, -1.0)
    beta = lambda x: jnp.abs(jnp.cos(x)) + (4 / np.pi) * 3 * jnp.sin(x)
    xs = np.linspace(0, np.pi, 400)
    coeffs = np.polynomial.polynomial.polyfit(np.cos(xs), np.asarray(beta(xs)), 4)
    err = float(o.fit_error(beta, coeffs))
    assert abs(err) < 0.5 and abs(float(o.mean_value(beta)) - _theta_average_fine(o, beta)) < 1e-10


# ----------------------------------------------------------------------------- gradients
_COEFFS4 = jnp.array([1.0, 0.3, -0.2, 0.1])
_FD_NAMES = ("alpha_max", "action_integral", "mean_ballistic_coefficient", "period", "alpha_max_at_altitude")


def _fd_outputs(v):
    R, G, a, E = v[0], v[1], v[2], v[3]
    return jnp.stack([
        av.alpha_max(R, G, a, E), av.action_integral(R, G, a, E),
        av.mean_ballistic_coefficient(R, G, a, E, _COEFFS4), av.period(R, G, a, E),
        descent.alpha_max_at_altitude(R, G, a, E, -5.0),
    ])


# Compiled once for all points: the Jacobian (forward mode: 4 inputs, and its graph compiles ~10×
# faster than reverse mode through the root loops) and, as its primal, the values, of a batch of
# inputs: the point and its perturbations.
_fd_jacobians_and_values = jax.jit(jax.vmap(jax.jacfwd(lambda v: (_fd_outputs(v),) * 2, has_aux=True)))


def _fd_check(x, rel=1e-6, outputs=_FD_NAMES):
    """The Jacobian at x, its rows of ``outputs`` checked against central differences, step
    1e-5 max(|x_i|, 0.1).

    The floor 0.1 (the scale of the inputs) keeps the rounding noise ~1e-16 |f|/h of the
    differences below 1e-6 of the derivatives also at x_i = 0 (R = 0: 1e-8 steps gave 4e-6).
    """
    x = np.asarray(x, float)
    h = 1e-5 * np.maximum(np.abs(x), 0.1)
    jac, F = map(np.asarray, _fd_jacobians_and_values(jnp.asarray(np.stack([x, *(x + np.diag(h)), *(x - np.diag(h))]))))
    g, F = jac[0], F[1:]
    fd = ((F[:4] - F[4:]) / (2 * h)[:, None]).T
    for k, name in enumerate(_FD_NAMES):
        if name not in outputs:
            continue
        for i in range(len(x)):
            assert abs(g[k, i] - fd[k, i]) <= rel * max(abs(fd[k, i]), 1e-3 * np.max(np.abs(g[k]))), (name, i, g[k, i], fd[k, i])
    return g


@pytest.mark.parametrize("x", [(0.3, 0.5, -1.0, -0.579238815543), (0.05, 0.2, -2.0, 0.3), (0.0, 0.1, -1.0, -0.5)])
def test_gradients_against_finite_differences(x):
    # The worked example used to miss at 3e-6: the adiabatic solve bisected away from a converged
    # root (strict bracket test), leaving ~1e-12 noise in α_max at a few inputs.
    _fd_check(x)


def test_gradients_without_motion():
    # (R, G, a, E) = (0, 0.1, −1, −0.9): E lies below the minimum −0.8984 of the effective potential,
    # so there is no motion; the placeholder (zero amplitude at the maximum of f) has consistent
    # gradients. Its adiabatic continuation (J0 = 0: the steady-coning angle) is only finite.
    x = (0.0, 0.1, -1.0, -0.9)
    assert float(av.action_integral(*x)) == 0.0
    assert np.all(np.isfinite(_fd_check(x, outputs=_FD_NAMES[:4])))


# ----------------------------------------------------------------------------- adiabatic invariance
def test_adiabatic_invariance():
    a0, ratio, tau = -1.0, 27.0, 800.0
    a_of_t = lambda t: a0 * ratio ** (0.5 * (1 - np.cos(np.pi * min(t, tau) / tau)))
    al, ph, ad, wp, R = 0.35, 0.2, 0.0, 0.25, 0.12
    Jx = 0.4
    o0 = Oscillation.from_initial_state(al, ad, wp, R, a0)
    T1 = 2 * np.pi / np.sqrt(-a0 * ratio)
    t_end = tau + 4 * T1
    sol = integrate(initial_vector(al, ph, ad, wp, R, Jx), a_of_t, t_end, Jx, rtol=1e-10, atol=1e-12)
    n_periods = np.sum(np.sqrt(-np.array([a_of_t(t) for t in np.linspace(0, tau, 2000)]))) * tau / 2000 / (2 * np.pi)
    assert n_periods >= 300
    tt = np.linspace(tau, t_end, 20000)
    amax_int = np.max(alpha_of(sol.sol(tt)))
    o1 = descent.at_altitude(o0, a0 * ratio)
    assert abs(np.rad2deg(float(o1.alpha_max) - amax_int)) < 0.05
    # The invariant, from the integrated motion alone: the action of the oscillation through the
    # integrator's final state (eq. 7 at a_end) equals the initial action.
    y = sol.sol(t_end)
    al1 = alpha_of(y)
    sphi, cphi = -y[4] / np.sin(al1), y[5] / np.sin(al1)
    ad1, wp1 = y[1] * cphi + y[2] * sphi, -y[1] * sphi + y[2] * cphi
    o_end = Oscillation.from_initial_state(al1, ad1, wp1, Jx * y[0], a0 * ratio)
    assert abs(float(o_end.action()) / float(o0.action()) - 1) < 1e-3


# ----------------------------------------------------------------------------- eq. 8
@jax.jit
def _eq8_variants(al):
    exact = descent.at_altitude(Oscillation.from_alpha_max(al, 0.0, 0.0, -1.0), -27.0).alpha_max
    return exact, *(descent.alpha_max_eq8(al, -1.0, -27.0, v) for v in ("exact", "article", "series"))


def test_eq8_table():
    """α_max after a 27× increase of |a|, planar: printed eq. 8, exact series, exact inversion."""
    degs = np.array([5.0, 15.0, 30.0, 60.0, 90.0, 120.0])
    exact, inv, art, ser = (np.asarray(v) for v in _eq8_variants(jnp.asarray(np.deg2rad(degs))))
    assert np.all(np.abs(inv - exact) < 1e-9)  # eq. 8 inverted exactly = the planar invariant
    rows = np.stack([degs, np.rad2deg(exact), np.rad2deg(art - exact), np.rad2deg(ser - exact)], axis=1)
    print("\nalpha0  exact(deg)  article-exact  series-exact")
    for r in rows:
        print("%6.1f %10.5f %13.2e %13.2e" % tuple(r))
    assert np.all(np.abs(rows[:3, 3]) <= np.abs(rows[:3, 2]) + 1e-12)  # series better at small α
    assert np.all(np.abs(rows[:, 2:]) < 2.0)


def test_eq8_series_coefficient():
    # D = E − k1²K = (π/4) m (1 + m/8 + …) reverts to m = 4D/π − 2D²/π² − D³/π³ − 1.25 D⁴/π⁴ + …
    from scipy.special import ellipe, ellipk
    m = 1e-2
    x = (ellipe(m) - (1 - m) * ellipk(m)) / np.pi
    c4 = (4 * x - 2 * x**2 - x**3 - m) / x**4
    assert abs(c4 - 1.25) < 0.02


# ----------------------------------------------------------------------------- whole domain
def _all_outputs(o):
    return jnp.stack([
        o.alpha_max, o.alpha_min, jnp.where(jnp.isinf(o.period), 0.0, o.period), o.action(),
        o.mean_ballistic_coefficient(jnp.array([1.0, 0.4, 0.3, 0.2, 0.1])),
        o.mean_value(lambda x: jnp.abs(jnp.sin(x))), o.cos_alpha(0.37),
    ])


# (Jacobian, values) of `_all_outputs` from the state (α0, α̇0, ω⊥0, R, a) and from the constants
# (R, G, a, E): the values are the forward pass's primal, so each path compiles once.
_state_grads_and_outputs = jax.jit(jax.jacfwd(lambda s: (_all_outputs(Oscillation.from_initial_state(*s)),) * 2, has_aux=True))
_const_grads_and_outputs = jax.jit(jax.jacfwd(lambda c: (_all_outputs(Oscillation.from_constants(*c)),) * 2, has_aux=True))

_mag = st.sampled_from([0.0, 1e-9, 1e-5, 1e-3, 0.1, 1.0, 30.0])
_sign = st.sampled_from([-1.0, 1.0])


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.0, np.pi), _mag, _sign, _mag, _sign, _mag, _sign,
    st.sampled_from([-1e-10, -1e-4, -1.0, -50.0, 0.0, 1.0]),
)
# at rest with 1e-152 < α0 < 1e-76 powers of α0 underflowed into NaN gradients
@example(al=3.176976602955912e-108, ad=0.0, sad=-1.0, wp=0.0, swp=-1.0, R=0.0, sR=-1.0, a=-1e-10)
def test_domain_state_path_finite(al, ad, sad, wp, swp, R, sR, a):
    s = jnp.array([al, ad * sad, wp * swp, R * sR, a])
    jac, out = _state_grads_and_outputs(s)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(jac))
    if a >= 0:
        assert float(out[0]) == pytest.approx(np.pi)


@settings(max_examples=60, deadline=None)
@given(_mag, _sign, _mag, _sign, st.sampled_from([-1e-8, -1.0, -20.0, 0.5]), st.floats(-3.0, 3.0), _mag)
# |E| ≲ 1e-154 where f′ has no real root (a·(RG − a) > 0): the candidate qc/q of the maximum of f,
# not taken, had an infinite tangent, which jnp.maximum's JVP turned into 0·inf = NaN. The first:
# R·G = a, where qc = 2(R·G − a) is 0 eagerly but the FMA residual −1.6e-24 under jit (jit only).
@example(R=1e-5, sR=-1.0, G=1e-3, sG=1.0, a=-1e-8, e=1.6e-251, de=0.0)
@example(R=0.1, sR=-1.0, G=30.0, sG=1.0, a=0.5, e=1.1317712080503784e-196, de=0.0)  # a ≥ 0 placeholder
@example(R=30.0, sR=1.0, G=1.0, sG=-1.0, a=-20.0, e=2.752021290759566e-228, de=0.0)
@example(R=0.1, sR=1.0, G=30.0, sG=-1.0, a=-1.0, e=-4.3417400141139023e-256, de=0.0)
@example(R=1.0, sR=-1.0, G=0.1, sG=1.0, a=-1e-8, e=-5.168396491489139e-167, de=0.0)
def test_domain_constants_path_finite(R, sR, G, sG, a, e, de):
    c = jnp.array([R * sR, G * sG, a, e * abs(a) + de])
    jac, out = _const_grads_and_outputs(c)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(jac))


def test_constants_path_jacobian_where_f_prime_has_no_real_root():
    """R·G − a = −2⁻⁶⁷ exactly (every product and difference exact: the same with or without FMA,
    eager or jitted) and E = 1.6e-259: f′(u) = 6a u² − 4E u + 2(RG − a) has no real root, the
    constants admit no motion, and the placeholder sits at c = q/qa = E/(3a) (the other candidate
    qc/q ~ −4e238 is not taken, and its tangent overflows). The Jacobian was NaN there (eager and
    jit). At E ~ 1e-259 a finite difference cannot see c ~ 1e-251 next to α ≈ π/2, so the E column
    is checked against central differences at E = 5e-15 (still no real root below E ≈ 1.2e-14: the
    same branch, c linear in E, so the same derivative up to O(c) ~ 1e-7). Compared: α_max, α_min,
    J, β̄ and cos α(t), functions of c alone; not the period (the third root of a placeholder is
    two Newton steps from the sum formula, not a converged root, so its implicit derivative is not
    that of the iterate) nor ⟨|sin α|⟩ = √(1 − c²) (quadratic in c: below the differences' rounding).
    """
    R, G = -(2.0**-17), 2.0**-10
    a = -(2.0**-27) * (1.0 - 2.0**-40)
    assert R * G - a == -(2.0**-67)
    fn = lambda c: _all_outputs(Oscillation.from_constants(*c))  # noqa: E731
    c = jnp.array([R, G, a, 1.6e-259])
    jac, out = map(np.asarray, _const_grads_and_outputs(c))
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(jac))
    assert np.all(np.isfinite(np.asarray(jax.jacfwd(fn)(c))))
    cols = [0, 1, 3, 4, 6]
    E1, h = 5e-15, 2e-15
    c1 = c.at[3].set(E1)
    fd = (np.asarray(_const_grads_and_outputs(c1.at[3].add(h))[1]) - np.asarray(_const_grads_and_outputs(c1.at[3].add(-h))[1])) / (2 * h)
    assert abs(fd[0]) > 1e7  # α_max ≈ π/2 − E/(3a): a derivative 1/(3|a|) ≈ 4.5e7 that the differences resolve
    jac1 = np.asarray(_const_grads_and_outputs(c1)[0])
    assert np.all(np.isfinite(jac1))
    np.testing.assert_allclose(jac1[cols, 3], fd[cols], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(jac[cols, 3], fd[cols], rtol=1e-6, atol=1e-6)


def test_special_points():
    # planar over the top, separatrix neighbourhood, G = R through 0, a ≥ 0
    o = Oscillation.from_constants(0.0, 0.0, -1.0, 2.0)
    assert not bool(o.stabilized) and float(o.alpha_max) == pytest.approx(np.pi)
    assert np.isfinite(float(o.period)) and np.isfinite(float(o.action()))
    o = Oscillation.from_constants(0.0, 0.0, -1.0, 1.0 - 1e-13)
    assert bool(o.stabilized) and float(o.m1) < 1e-6 and np.isfinite(float(o.period))
    o = Oscillation.from_constants(0.3, 0.3, -1.0, 0.2)
    assert float(o.alpha_min) == 0.0 and float(o.v2) == 0.0
    o = Oscillation.from_constants(0.3, 0.5, 1.0, 0.2)
    assert not bool(o.stabilized) and float(o.period) == np.inf
    assert np.allclose(o.mean_cos_powers(2), [1, 0, 1 / 3])
    # tumbling after the descent: a → a/27 from near the separatrix
    o = descent.at_altitude(Oscillation.from_alpha_max(3.0, 0.0, 0.0, -1.0), -1.0 / 27)
    assert not bool(o.stabilized) and float(o.alpha_max) == pytest.approx(np.pi)


def test_small_m_moments_match_quadrature():
    """m < ½: the Chebyshev-series moments against Gauss–Legendre in θ (converged there)."""
    th, w = np.polynomial.legendre.leggauss(80)
    th, w = np.pi / 4 * (th + 1), np.pi / 4 * w
    for al, R, G in [(0.3, 0.0, 0.0), (1.2, 0.3, 0.5), (1.5, 0.1, 0.15), (1e-3, 0.0, 0.0), (1.5, 0.9, -0.6)]:
        o = Oscillation.from_alpha_max(al, R, G, -1.0)
        m = float(o.m)
        assert m < 0.5
        wt = w / np.sqrt(1 - m * np.sin(th) ** 2)
        wt /= wt.sum()
        y = np.cos(th) ** 2
        u = float(o.x1) + float(o.amp) * y
        N = np.array([np.sum(wt * u**i) for i in range(7)])
        Y = np.array([np.sum(wt * y**i) for i in range(7)])
        np.testing.assert_allclose(np.asarray(o.mean_cos_powers(6)), N, rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(o.mean_swing_powers(6)), Y, rtol=1e-14)


def test_roots_near_separatrix_planar():
    """R = G = 0 just inside the separatrix: x1, x0 crowd u = −1 (found in the w = 1 + u expansion).

    f = 2(E − a u)(1 − u²): x0 = −1, x2 = 1, x1 = E/a exactly, so 1 + x1 = (1 + cos α0) + α̇0²/(2a).
    """
    a, al = -0.4, 0.9
    for delta in (1e-4, 1e-8, 1e-12):
        ad = np.sqrt(-2 * a * (1 + np.cos(al))) * (1 - delta)
        import mpmath

        mpmath.mp.dps = 40
        w1 = float(1 + mpmath.cos(mpmath.mpf(al)) + mpmath.mpf(ad) ** 2 / (2 * mpmath.mpf(a)))
        o = Oscillation.from_initial_state(al, ad, 0.0, 0.0, a)
        assert abs(float(o.w1) / w1 - 1) < 1e-15 / delta
        assert abs(float(o.amp) - (2 - w1)) < 1e-15
        assert float(o.w0) == 0.0 and float(o.v2) == 0.0 and bool(o.stabilized)


# ----------------------------------------------------------------------------- root convergence
def _root_sweep(n=400, seed=7):
    """States across the domain: random magnitudes, tiny α0, near the planar separatrix, fast spin."""
    rng = np.random.default_rng(seed)
    mag = lambda: 10.0 ** rng.uniform(-9, 1.5, n) * rng.choice([-1.0, 1.0], n)  # noqa: E731
    al = np.where(rng.random(n) < 0.2, 10.0 ** rng.uniform(-8, 0, n), rng.uniform(0, np.pi, n))
    ad, wp, R = mag(), mag(), mag()
    a = -(10.0 ** rng.uniform(-9, 1.5, n))
    sep = rng.random(n) < 0.25
    ad = np.where(sep, np.sqrt(-2 * a * (1 + np.cos(al))) * (1 + 10.0 ** rng.uniform(-12, -2, n) * rng.choice([-1, 1], n)), ad)
    wp, R = np.where(sep, wp * 1e-6, wp), np.where(sep, R * 1e-6, R)
    return al, ad, wp, R, a


def _exact_cubic(state):
    """The cubic about u0 = cos α0 from the state, exactly (mpmath): the arguments of
    `roots.libration_roots` rounded once each, and the exact roots with the condition of each."""
    import mpmath

    A, D, W, r, a = (mpmath.mpf(float(v)) for v in state)
    u0, s0 = mpmath.cos(A), mpmath.sin(A)
    G = r * u0 + W * s0
    E = (D * D + W * W + r * r) / 2 + a * u0
    f = [2 * a, -2 * E, -2 * a + 2 * r * G, 2 * E - r * r - G * G]  # f(u), highest power first
    df = [6 * a, -4 * E, -2 * a + 2 * r * G]  # f′(u)
    expand = lambda c: [polyval(f, c), polyval(df, c), 6 * a * c - 2 * E, 2 * a]  # noqa: E731  f(c + d) in d
    F = expand(u0)
    x0, x1, x2 = sorted(mpmath.re(z) for z in polyroots(f, maxsteps=400, extraprec=400))
    args = [F, E - a, E + a, 1 - u0, 1 + u0, r - G, r + G, 4 * (E - a) - 2 * r * G, 4 * (E + a) + 2 * r * G]

    def cond(x):
        """ε Σ|c_i||d|^i / |f′(x)| over the expansions about u0 and about ±1: the error a few-ulp
        perturbation of the coefficients makes in the root x (absolute, in u)."""
        dfdx = abs(polyval(df, x))
        s = sum(sum(abs(ci) * abs(x - c) ** i for i, ci in enumerate(expand(c))) for c in (u0, 1, -1))
        return float(np.finfo(float).eps * s / dfdx) if dfdx else np.inf

    ref = (float(x2 - x1), float(1 - x2), float(1 + x1))
    return args, ref, (cond(x1) + cond(x2), cond(x2), cond(x1))


@pytest.fixture(scope="module")
def root_sweep():
    states = np.stack(_root_sweep())
    import mpmath

    with mpmath.workdps(60):
        cubics = [_exact_cubic(s) for s in states.T]
    cdn = [np.array([float(a[0][k]) for a, _, _ in cubics]) for k in range(4)]
    rest = [np.array([float(a[j]) for a, _, _ in cubics]) for j in range(1, 9)]
    refs = np.array([r for _, r, _ in cubics])
    conds = np.array([c for _, _, c in cubics])
    return states, cdn, rest, refs, conds


@pytest.mark.parametrize("n_iter", [1, av.roots.N_ROOT_ITER])
def test_root_convergence_flag_against_mpmath(root_sweep, n_iter):
    """A root that is off by more than a few ulps of the coefficients' worth (mpmath) is flagged;
    at the default trip count nothing is flagged and every root is within that bound."""
    states, cdn, (Ep, Em, onemc, onepc, rmg, rpg, cv1, cw1), refs, conds = root_sweep
    R, a = states[3], states[4]
    G = R - rmg
    solve = jax.jit(lambda *v: av.roots.libration_roots(*v[:5], list(v[5:9]), *v[9:], n_iter=n_iter))
    amp, v2, w1, _, converged = map(np.asarray, solve(
        R, G, a, Ep, Em, *cdn, onemc, onepc, np.ones_like(R, bool), rmg, rpg, cv1, cw1))
    err = np.abs(np.stack([amp, v2, w1], 1) - refs)
    off = np.any(err > 64 * conds + 4 * np.finfo(float).eps * np.abs(refs), axis=1)
    assert not np.any(off & converged), np.flatnonzero(off & converged)
    if n_iter == av.roots.N_ROOT_ITER:
        assert np.all(converged) and not np.any(off)
        o = Oscillation.from_initial_state(*states)  # the public path: flags the same
        assert np.all(np.asarray(o.converged))
    elif n_iter == 1:
        assert np.sum(off) >= 10  # the cut search leaves roots off, and the flag sees every one


def test_converged_flag_of_the_constructors():
    """from_alpha_max is closed-form (always converged); NaN input is never reported converged."""
    o = Oscillation.from_alpha_max(jnp.array([0.3, 1.2, 3.0]), 0.1, 0.05, -1.0)
    assert np.all(np.asarray(o.converged))
    o = Oscillation.from_initial_state(jnp.array([0.3, np.nan]), 0.1, 0.0, 0.1, -1.0)
    np.testing.assert_array_equal(np.asarray(o.converged), [True, False])
    o = Oscillation.from_constants(0.1, 0.05, jnp.array([-1.0, np.nan]), 0.3)
    np.testing.assert_array_equal(np.asarray(o.converged), [True, False])


def _values_and_gradient(fn, x):
    """fn(*x) and the gradient of the sum of its outputs w.r.t. x, from one compiled reverse pass."""

    def run(v):
        out, pull = jax.vjp(lambda v: jnp.stack(fn(*v)), v)
        return out, pull(jnp.ones_like(out))[0]

    return jax.jit(run)(tuple(jnp.asarray(u) for u in x))


def test_separation_outputs_blockwise():
    """The blockwise entry point gives the composition's values, with padding and any shape."""
    rng = np.random.default_rng(7)
    n = 3 * 16 + 5
    s = np.deg2rad(0.2)
    x = (rng.uniform(0.0, 3.0, n), rng.normal(0, s, n), rng.normal(0, s, n), rng.normal(0, s, n),
         -rng.uniform(0.5e-5, 2e-5, n))
    coeffs = jnp.asarray([2.0, 0.3, -0.5, 0.1, 0.05])
    composed = lambda *v: (lambda o: (o.alpha_max, o.mean_ballistic_coefficient(coeffs)))(Oscillation.from_initial_state(*v))  # noqa: E731
    blocked = lambda *v: av.separation_outputs(*v, coeffs, block=16)  # noqa: E731
    ref, direct = _values_and_gradient(composed, x)
    got, grads = _values_and_gradient(blocked, x)
    for g, r in zip(got, ref):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-14, atol=1e-15)
    got = jax.jit(lambda *v: av.separation_outputs(*v, coeffs, block=1000))(*x)
    for g, r in zip(got, ref):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-14, atol=1e-15)
    got = av.separation_outputs(*(np.asarray(v)[:48].reshape(6, 8) for v in x), coeffs, block=16)
    assert got[0].shape == (6, 8)
    with pytest.raises(ValueError, match="block"):
        av.separation_outputs(*x, coeffs, block=0)
    np.testing.assert_allclose(np.asarray(got[1]).ravel(), np.asarray(ref[1])[:48], rtol=1e-14)
    # Reverse mode through the in-place blocks, the last of which overlaps its predecessor: each
    # state's gradient is its own (none lost to the overwritten copy, none counted twice).
    for g, r in zip(grads, direct):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-12, atol=1e-300)


def test_separation_outputs_on_a_mesh_of_two_cpu_devices():
    """Shared by two CPU devices (one per core), with a batch that the device count does not
    divide, the values are the single-device ones exactly (the arithmetic is per element)."""
    script = textwrap.dedent(
        """
        import sys, jax
        jax.config.update("jax_num_cpu_devices", 2)
        import nanosat_jax, jax.numpy as jnp, numpy as np
        from nanosat_jax import closed_form as av
        rng = np.random.default_rng(3)
        n, s = 2 * 40 + 1, np.deg2rad(0.2)
        x = (rng.uniform(0.0, 3.0, n), rng.normal(0, s, n), rng.normal(0, s, n), rng.normal(0, s, n),
             -rng.uniform(0.5e-5, 2e-5, n))
        coeffs = jnp.asarray([2.0, 0.3, -0.5, 0.1, 0.05])
        mesh = jax.sharding.Mesh(np.array(jax.devices()), ("samples",))
        on_mesh = jax.jit(lambda *v: av.separation_outputs(*v, coeffs, block=16, mesh=mesh))(*x)
        single = av.separation_outputs(*x, coeffs, block=16)
        assert len(jax.devices()) == 2 and on_mesh[0].shape == (n,)
        for u, v in zip(on_mesh, single):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
        print("ok")
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines()[-1] == "ok"


def test_an_unjitted_second_call_compiles_nothing(compilations):
    """The closed form and the elliptic integrals called without jit, as at a prompt: the second
    call finds every loop and branch in JAX's caches (a loop body made afresh by each call is a new
    loop to trace and compile, ~0.05 s each, seven for one oscillation)."""

    def calls():
        osc = Oscillation.from_initial_state(jnp.array([0.1, 0.3]), 0.01, 0.002, 0.001, -2e-5)
        return (osc.alpha_max, osc.period, osc.action(), osc.mean_ballistic_coefficient(jnp.array([1.0, 0.2, -0.1])),
                elliptic.elliprf(0.1, 0.2, 0.3), elliptic.elliprj(0.1, 0.2, 0.3, 0.4), elliptic.ellipj(0.3, 0.5)[0],
                elliptic.ellippi(0.3, 0.5))

    jax.block_until_ready(calls())
    with compilations() as compiled:
        jax.block_until_ready(calls())
    assert compiled == []
