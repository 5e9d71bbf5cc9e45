"""The action J = ∫_{α_min}^{α_max} α̇ dα of a libration (eq. 7), s⁻¹.

Eq. 7 with the article's "+n" Π: J = γ(a11 K + a12 E + a13 Π1 + a14 Π2), with Carlson's R_F,
R_D, R_J. Its terms cancel to O(A²) at small amplitude, so for A < A_QUAD and m < ½ the integral
is done by Gauss–Legendre in θ of (1/γ)∫ f/(1 − u²) dθ/√(1 − m sin²θ), with f formed from root
differences; a pole of 1/(1 ∓ u) closer than A is subtracted analytically (Π), which carries the
kink −(π/2)|G ∓ R| of J where G = ±R is crossed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._numerics import EPS, safe_div, safe_sqrt
from ..elliptic import elliprj

if TYPE_CHECKING:
    from .oscillation import Oscillation

__all__ = ["A_QUAD", "N_GAUSS", "action", "action_and_partials", "action_partials"]

_SG = jax.lax.stop_gradient
_KINK_ULPS = 8.0
"""|G + R| within this many ulps of |G| + |R| is on the G = −R kink of J (the mean slope is taken)."""

N_GAUSS = 32
"""Gauss–Legendre nodes on θ ∈ [0, π/2] of the small-amplitude action."""
A_QUAD = 0.1
"""Below this amplitude A = x2 − x1 (and m < ½) the action uses quadrature (eq. 7 cancels)."""

_GL_X, _GL_W = np.polynomial.legendre.leggauss(N_GAUSS)
_THETA = (np.pi / 4) * (_GL_X + 1.0)
_THETA_W = (np.pi / 4) * _GL_W
_SIN2 = np.sin(_THETA) ** 2
_COS2 = np.cos(_THETA) ** 2


def _pi_terms(osc: "Oscillation", rf):
    """(Π_article(n1, k), λ Π_article(n2, k), R_J₁, λ R_J₂): the Π's each from one R_J.

    n1 = A/(1 − x2) (possibly ∞): "+n" convention, n → m/n for n1 > 1, so R_J's fourth argument
    is 1 + n1 or 1 + m/n1. n2 = −A/(1 + x2), λ = 1 + n2 = (1 + x1)/(1 + x2) (λΠ2 → 0 as √λ).
    Two `elliprj` calls: one call on both argument sets stacked on a trailing axis of 2 runs
    ~8 % slower (XLA:CPU vectorizes the (…, 2) arrays worse; benchmarks/bench_averaging.py's
    descent scan) and compiles about as fast. `elliprj_complete` is ~4×
    cheaper but not used here: with it the constant-action solve on one state of
    tests/test_xla_cpu.py differs between the XLA:CPU builds by more than the test allows (J's
    own rounding near G = −R, which that state's slope amplifies).
    """
    A, v2, m, m1 = osc.amp, osc.v2, osc.m, osc.m1
    big = A > v2
    n1 = safe_div(A, jnp.where(big, 1.0, v2))
    r = safe_div(v2, jnp.where(big, A, 1.0))  # 1/n1
    w2 = osc.amp + osc.w1
    lam = safe_div(osc.w1, w2)
    ok = lam > 0
    lam = jnp.where(ok, lam, 1.0)
    # elliprj's gradient is NaN for p ≲ 1e-21 (its value is fine). There R_J is evaluated on
    # stopped arguments, and λ R_J gets the gradient of its p → 0 form (3π/2) √(λ/m1), exact in
    # the value and to relative O(√(λ/m1)) in the derivative.
    tiny = lam < 1e-18
    lam_s, m1_s = _SG(lam), _SG(m1)
    rj1 = elliprj(0.0, m1, 1.0, jnp.where(big, 1.0 + m * r, 1.0 + n1))
    rj2 = elliprj(0.0, jnp.where(tiny, m1_s, m1), 1.0, jnp.where(tiny, lam_s, lam))
    small = rf - (n1 / 3.0) * rj1
    large = 0.5 * jnp.pi * safe_sqrt(safe_div(r, (1.0 + r) * (1.0 + m * r))) + (m * r / 3.0) * rj1
    pi1 = jnp.where(big, large, small)
    lam_rj = jnp.where(tiny, lam_s * rj2 * jnp.sqrt(lam / lam_s) * jnp.sqrt(m1_s / m1), lam * rj2)
    n2 = -safe_div(osc.amp, w2)
    return pi1, jnp.where(ok, lam * rf - (n2 / 3.0) * lam_rj, 0.0), rj1, jnp.where(ok, lam_rj, 0.0)


def _small_amplitude(osc: "Oscillation", pi1, lam_pi2) -> Array:
    """J by Gauss–Legendre in θ where eq. 7 cancels (A < A_QUAD, m < ½), s⁻¹ (module docstring)."""
    A, v2, w1, d10, w0, m, m1 = osc.amp, osc.v2, osc.w1, osc.d10, osc.w0, osc.m, osc.m1
    v1, w2 = A + v2, A + w1
    # Quadrature, s = sin²θ, c = cos²θ: f/(1 − u²) = r P Q.
    ex = lambda v: jnp.asarray(v)[..., None]  # noqa: E731
    s, c = _SIN2, _COS2
    absa = -osc.a
    r = 2.0 * ex(absa) * (ex(d10) + ex(A) * c)
    den1, den2 = ex(v2) + ex(A) * s, ex(w1) + ex(A) * c
    P = safe_div(ex(A) * s, den1)
    Q = safe_div(ex(A) * c, den2)
    near1, near2 = A > v2, w1 < A
    Fp = ex(absa * v1 * (v1 + d10))  # (Q r) at the pole s = −(1 − x2)/A
    Fq = ex(absa * (-w0) * w2)  # (r P) at the pole s = 1 + (1 + x1)/A
    g = jnp.where(
        ex(near1),
        Q * r - (Q * r - Fp) * safe_div(ex(v2), den1),
        jnp.where(ex(near2), P * r - (P * r - Fq) * safe_div(ex(w1), den2), r * P * Q),
    )
    wt = _THETA_W / jnp.sqrt(ex(m1) + ex(m) * c)
    extra = jnp.where(near1, -Fp[..., 0] * pi1, jnp.where(near2, -Fq[..., 0] * lam_pi2, 0.0))
    return safe_div(jnp.sum(wt * g, axis=-1) + extra, osc.gamma)


@jax.custom_jvp
def action(osc: "Oscillation") -> Array:
    """J = ∫_{x1}^{x2} √f/(1 − u²) du (eq. 7), s⁻¹; 0 where a ≥ 0.

    Derivative in closed form, from the tangents of the oscillation's constants and roots: for a
    libration of amplitude A > 1 + x1, dJ = ∂J/∂α_max dα_max + ∂J/∂(R, G, a)·d(R, G, a)
    (`action_partials`); nearer α = π (G → −R, where those terms cancel) and for a motion over
    the top (1 + x1 = 0, which needs G = −R) dJ = (T/2)(dE + ⟨g_R⟩ dR + ⟨g_G⟩ dG − ⟨u⟩ da), the
    G = −R kink's term at its mean over the top. No derivative of the elliptic integrals is formed.
    """
    return _action(osc, _pi_terms(osc, osc.rf))


@action.defjvp
def _action_jvp(primals, tangents):
    (osc,), (d,) = primals, tangents
    pi = _pi_terms(osc, osc.rf)
    j_al, j_R, j_G, j_a = _partials(osc, pi)
    A, v2, w1 = osc.amp, osc.v2, osc.w1
    v1 = A + v2
    # Anchored at α_max: x1 = cos α_max, dα_max = −dx1/sin α_max, dx1 = d(1 + x1).
    at_alpha_max = j_al * -safe_div(d.w1, safe_sqrt(v1 * w1)) + j_R * d.R + j_G * d.G + j_a * d.a
    dJ = jnp.where(_anchor_at_energy(osc), _at_energy(osc, pi, d), at_alpha_max)
    return _action(osc, pi), jnp.where(osc.restoring, dJ, 0.0)


def _anchor_at_energy(osc: "Oscillation") -> Array:
    """Where dJ is taken at fixed E (`_at_energy`) rather than at fixed α_max.

    At fixed α_max the terms ∂J/∂α_max dα_max and ∂J/∂(R, G) d(R, G) each grow as 1/(1 + x1) and
    cancel, so near α_max = π (G → −R) that form loses ε/(1 + x1) relative (10⁻⁴ at |G + R| = 10⁻⁶
    s⁻¹). At fixed E nothing cancels there, but at small amplitude dE and ⟨g_λ⟩ dλ cancel to O(A)
    (a loss of ε/A), where the fixed-α_max terms are each O(A): each form is taken where its own
    loss is the smaller. Over the top (1 + x1 = 0) only the fixed-E form exists."""
    return ~osc.stabilized | (osc.w1 < osc.amp)


def _at_energy(osc: "Oscillation", pi, d) -> Array:
    """dJ = (T/2)(dE + ⟨g_R⟩ dR + ⟨g_G⟩ dG − ⟨u⟩ da), s⁻¹ per unit tangent (`action_partials`'s g_λ).

    dE is the tangent of the oscillation's own E (from the state, not from its roots). In partial fractions
    K⟨g_G⟩ = (P₋ − P₊)/2 and K⟨g_R⟩ = −(P₋ + P₊)/2 with P₋ = (R − G) K⟨1/(1 − u)⟩ = (t₁ + (R − G)K)/(1 − x1)
    (t₁ of `_partials`) and P₊ = (R + G) K⟨1/(1 + u)⟩ = (R + G) Π(n2)/(1 + x2), in which Π(n2)
    diverges as λ^(-1/2) where R + G vanishes as λ^(1/2) (λ = (1 + x1)/(1 + x2) → 0): taken as
    P₊ = sgn(R + G) √(2|a| |1 + x0|) √λ Π(n2), from (R + G)² = 2|a| (1 + x1)(1 + x2)|1 + x0|
    (f(−1) = −(R + G)²), finite at λ = 0. Used only where 1 + x1 < A (λ < ½). Over the top (G = −R) and
    where G + R is within rounding of 0, P₊ is dropped: the kink's slope at its mean, as in
    `action_partials` at G = R. ⟨u⟩ = x1 + A⟨y⟩.
    """
    A, v2, w1, w0, rf, absa = osc.amp, osc.v2, osc.w1, osc.w0, osc.rf, -osc.a
    v1, w2 = A + v2, A + w1
    lam_rj = pi[3]
    rmg, rpg = osc.R - osc.G, osc.R + osc.G
    p_minus = safe_div(_t1(osc, pi) + rmg * rf, v1)
    lam = safe_div(w1, w2)
    sq = safe_sqrt(lam)
    n2 = -safe_div(A, w2)
    # √λ Π(n2) = √λ K − (n2/3) √λ R_J(0, m1, 1, λ); √λ R_J → (3π/2)/√m1 as λ → 0.
    sq_rj = jnp.where(lam > 0, safe_div(lam_rj, sq), safe_div(1.5 * jnp.pi, safe_sqrt(osc.m1)))
    p_plus = jnp.sign(rpg) * safe_sqrt(2.0 * absa * -w0) * (sq * rf - (n2 / 3.0) * sq_rj)
    # On the kink to rounding (G carries an error of a few ulp of R, G: its sign is noise there,
    # and eager and jitted G + R differ) and over the top: the mean of the one-sided slopes.
    on_kink = jnp.abs(rpg) <= _KINK_ULPS * EPS * (jnp.abs(osc.R) + jnp.abs(osc.G))
    p_plus = jnp.where(osc.stabilized & ~on_kink, p_plus, 0.0)
    dJ = (rf * d.E + 0.5 * p_minus * (d.G - d.R) - 0.5 * p_plus * (d.G + d.R)
          - (rf * osc.x1 + A * (rf - osc.rd / 3.0)) * d.a)
    return safe_div(dJ, osc.gamma)


def action_partials(osc: "Oscillation") -> tuple[Array, Array, Array, Array]:
    """(∂J/∂α_max, ∂J/∂R, ∂J/∂G, ∂J/∂a) at fixed α_max, R, G, a, in s⁻¹ per unit of each
    (rad, s⁻¹, s⁻¹, s⁻²); zeros where a ≥ 0. Closed forms, no derivative of `action` taken.

    At fixed E, ∂J/∂λ = ∫ (∂f/∂λ)/(2√f (1 − u²)) du = (T/2)⟨g_λ⟩ with g_λ = (∂f/∂λ)/(2(1 − u²));
    holding f(x1) = 0 moves E by −g_λ(x1), so at fixed α_max ∂J/∂λ = (T/2)(⟨g_λ⟩ − g_λ(x1)), with
    g_a = −u, g_R = (G u − R)/(1 − u²), g_G = (R u − G)/(1 − u²). In partial fractions these need
    K⟨(u − x1)/(1 ∓ u)⟩, the third-kind integrals of `action` (the R_J of `_pi_terms`), written
    without the cancellation of Π against K at small n. At G = R (the kink −(π/2)|G − R| of J)
    ∂J/∂G and ∂J/∂R are the mean of their one-sided values. ∂J/∂α_max = K|a| A (x1 − x0)/(γ sin α_max)
    (∂J/∂E = T/2 and dE/dx1 from f(x1) = 0).
    """
    return _partials(osc, _pi_terms(osc, osc.rf))


def action_and_partials(osc: "Oscillation") -> tuple[Array, tuple[Array, Array, Array, Array]]:
    """(`action`, `action_partials`) from one evaluation of their third-kind integrals."""
    pi = _pi_terms(osc, osc.rf)
    return _action(osc, pi), _partials(osc, pi)


def _action(osc, pi):
    A, v2, w1, w0, eta, m = osc.amp, osc.v2, osc.w1, osc.w0, osc.eta, osc.m
    v1, w2 = A + v2, A + w1
    rf = osc.rf
    ee = rf - (m / 3.0) * osc.rd  # E(m) in Carlson form
    pi1, lam_pi2, _, _ = pi
    # a14 Π2 = (w1 w0/η) Π2 = w2 w0/η · λΠ2.
    inner = (
        -2.0 * safe_div(osc.x1 + osc.x2, eta) * rf
        + 4.0 * ee
        - v1 * (2.0 + safe_div(v2, eta)) * pi1
        + safe_div(w2 * w0, eta) * lam_pi2
    )
    closed = osc.gamma * inner
    small = (A < A_QUAD) & (m < 0.5)
    # The quadrature only when some sample needs it: the descent's corrections evaluate the
    # action on samples near a separatrix (m > ½) only, where it would be 32 nodes of waste.
    quad = jax.lax.cond(jnp.any(small), _small_amplitude, _no_quadrature, osc, pi1, lam_pi2)
    J = jnp.where(small, quad, closed)
    return jnp.where(osc.restoring, J, 0.0)


def _no_quadrature(osc: "Oscillation", pi1, lam_pi2) -> Array:
    """`_small_amplitude`'s other branch: zeros (no sample needs the quadrature). Both branches are
    module functions taking the operands, so an unjitted call finds the cond in JAX's caches."""
    return jnp.zeros(jnp.shape(pi1), jnp.result_type(pi1))


def _t1(osc, pi):
    """(R − G) K⟨(u − x1)/(1 − u)⟩, n1 = A/v2 = 1/r. For n1 ≤ 1: n1 (K − (1 + n1) R_J/3). For n1 > 1
    the term (π/2)√((1 + r)/(r(1 + m r))) diverges as G → R; (R − G)² = 2|a| v1 v2 (1 − x0)
    (f(1) = −(R − G)²) gives its product with R − G in finite form."""
    A, v2, d10, m, rf, absa = osc.amp, osc.v2, osc.d10, osc.m, osc.rf, -osc.a
    v1, rj1, rmg = A + v2, pi[2], osc.R - osc.G
    big = A > v2
    n1 = safe_div(A, jnp.where(big, 1.0, v2))
    r = safe_div(v2, jnp.where(big, A, 1.0))
    t1_small = rmg * n1 * (rf - (1.0 + n1) * rj1 / 3.0)
    t1_big = (jnp.sign(rmg) * (0.5 * jnp.pi) * safe_sqrt(2.0 * absa * A * v1 * (v1 + d10) * safe_div(1.0 + r, 1.0 + m * r))
              + rmg * (m * (1.0 + r) * rj1 / 3.0 - rf))
    return jnp.where(big, t1_big, t1_small)


def _partials(osc, pi):
    A, v2, w1, d10 = osc.amp, osc.v2, osc.w1, osc.d10
    v1, w2 = A + v2, A + w1
    rf, absa = osc.rf, -osc.a
    lam_rj = pi[3]
    t1 = _t1(osc, pi)
    # (R + G) K⟨(u − x1)/(1 + u)⟩ = (R + G)(A/(1 + x2))(K − λ R_J₂/3).
    t2 = (osc.R + osc.G) * safe_div(A, w2) * (rf - lam_rj / 3.0)
    dG = 0.5 * (safe_div(t1, v1) + safe_div(t2, w1))
    dR = 0.5 * (safe_div(t2, w1) - safe_div(t1, v1))
    da = -A * (rf - osc.rd / 3.0)  # K⟨u − x1⟩ = A (E − m1 K)/m = A (R_F − R_D/3)
    dal = safe_div(rf * absa * A * d10, safe_sqrt(v1 * w1))
    return tuple(jnp.where(osc.restoring, safe_div(x, osc.gamma), 0.0) for x in (dal, dR, dG, da))
