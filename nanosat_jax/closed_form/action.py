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

from .._numerics import safe_div, safe_sqrt
from ..elliptic import elliprj

if TYPE_CHECKING:
    from .oscillation import Oscillation

__all__ = ["A_QUAD", "N_GAUSS", "action"]

_SG = jax.lax.stop_gradient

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
    """(Π_article(n1, k), λ Π_article(n2, k)), each from one R_J.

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
    return pi1, jnp.where(ok, lam * rf - (n2 / 3.0) * lam_rj, 0.0)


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


def action(osc: "Oscillation") -> Array:
    """J = ∫_{x1}^{x2} √f/(1 − u²) du (eq. 7), s⁻¹; 0 where a ≥ 0."""
    A, v2, w1, w0, eta, m = osc.amp, osc.v2, osc.w1, osc.w0, osc.eta, osc.m
    v1, w2 = A + v2, A + w1
    rf = osc.rf
    ee = rf - (m / 3.0) * osc.rd  # E(m) in Carlson form
    pi1, lam_pi2 = _pi_terms(osc, rf)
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
    quad = jax.lax.cond(jnp.any(small), lambda: _small_amplitude(osc, pi1, lam_pi2), lambda: jnp.zeros_like(closed))
    J = jnp.where(small, quad, closed)
    return jnp.where(osc.restoring, J, 0.0)
