"""Differentiable estimators of P(α_max ≤ α*), E[β̄] and percentiles of α_max, at separation and below.

**Conditional Monte Carlo.** Write the transverse rate as ω_t (cos θ, sin θ). With ψ = θ − φ0,
α̇0 = ω_t cos ψ and ω⊥0 = ω_t sin ψ (`motion.initial_rates`). α_max ≤ α* (α* > α0) holds exactly
when u* = cos α* lies at or below the turning point x1 = cos α_max, i.e. when the energy cubic is
non-positive there, f(u*) ≤ 0 (f ≤ 0 on [−1, x1], ≥ 0 on [x1, cos α0]). For fixed (ψ, ωx, α0),
f(u*) is a *quadratic* in ω_t:

    Q(ω_t) = (s*² − g²) ω_t² − 2 R g d ω_t − d (2|a| s*² + R² d),
    s* = sin α*, g = sin ψ sin α0, d = cos α0 − cos α* > 0, R = Jx ωx / Jn.

Q(0) < 0 for a < 0. Where s*² > g² (every α* < π − α0: the practical regime) Q has one positive
root ω_t* and α_max ≤ α* ⟺ ω_t ≤ ω_t*: α_max is increasing in ω_t. In the corner s*² ≤ g² (α*
within α0 of 180°) the event is {ω_t ≤ r1} ∪ {ω_t ≥ r2} (or everything), handled exactly. So

    P(α_max ≤ α* | ψ, ωx, α0) = F_t(ω_t*) (or 1 − F_t(r2) + F_t(r1)),

with F_t the conditional law of ω_t given the direction θ: Rayleigh(σ_θ) for normal rates,
σ_θ⁻² = cos²θ/σy² + sin²θ/σz² (so any anisotropic normal law works, not only the isotropic
Rayleigh one), and (ω_t/r_max(θ))² for uniform rates on a rectangle. The average of these
closed forms over draws of (θ, ωx, α0, φ0) is unbiased, smooth in the design and in the rate
parameters, and has exact gradients (no root iterations; the draws are reparametrized).

**Planar fast path** (ωx = 0, ω⊥0 = 0 or α0 → 0): P = 1 − exp(−2|a|(sin²(α*/2) − sin²(α0/2))/σ²).

**E[β̄]** is a plain pathwise (reparametrized) Monte Carlo mean — β̄ is continuous in the rates.
**Percentiles** q_p solve F̂(q_p) = p for the smooth conditional-MC CDF F̂; the gradient is the
implicit one, dq_p = −∂F̂/∂θ / ∂F̂/∂q (no differentiation through the bisection). Below the
separation altitude both work on the descended draws (the last section).

**Gradient cost.** `jax.value_and_grad` of `stabilization_probability` costs ~2.5× the forward estimate (10⁴
and 10⁵ draws, CPU). On XLA:CPU the derivative pass is split into many fused loops, and each
loop recomputes the per-draw transcendentals it reads; so the estimator keeps them out of it:
θ enters only through cos θ = ωy/ω_t, sin θ = ωz/ω_t (no arctan2, cos, sin of θ), the draw-only
sin α0, sin(α0/2), cos φ0, sin φ0 are stored in `RateNoise`, the roots of Q carry implicit
derivatives (`_quadratic_roots`: no backward pass through √ and the guarded divisions), and the
second CDF of the α* ≈ 180° corner is evaluated only when some draw is there.

**Below the separation altitude** (``stabilization_probability(..., H_star=H*)``,
`descent_probability_samples`): the estimators above are evaluated at the altitude H where the
rates are given (the separation altitude); α_max only decreases during the adiabatic descent (a
grows), so that is the conservative reading of a requirement "α_max ≤ α* at H*". At H* < H the
event is still ω_t ≤ ω_t* for fixed (ψ, ωx, α0), now with α_max(H*; ω_t*) = α* on the
`descent.alpha_max_path` from H (ω_t enters α̇0, ω⊥0 and G = R cos α0 + ω⊥0 sin α0). ω_t* comes
from a few safeguarded secant steps (fixed trip count, one evaluation of the path over ~16
heights each), bracketed below by the separation threshold, and one implicit-function step
(slope by jvp through the path), so the gradients stay exact. Checked numerically (normal rates, α0 ≤ 40°, α* = 40°, 300 → 250 km):
α_max(H*) crosses α* exactly once in ω_t ∈ [0, 3ω_t*] for every draw; it is *not* monotone
everywhere — at small ω_t and large α0 it dips by up to 0.003 rad (a small swing about a
coning angle descends differently from a pure coning) — but only well below α*, so the
bracket [ω_t*(H), ∞) holds one crossing. Draws in the α* ≈ 180° corner (A2 ≤ 0), where α_max
is not monotone in ω_t at separation already, keep their separation-altitude value: a lower
bound. The 16-height path agrees with a 2 km grid to ~3e-10 rad at the threshold there.

**E[β̄] and percentiles at H* < H** (``expected_beta(..., H_star=H*)``, ``quantile(...,
H_star=H*)``) use the draws themselves carried down to H* (`descent_oscillations`): α_max(H*)
per draw as `descent.track` at its last height (the drift path of `descent.alpha_max_path` on
``n_heights`` heights, corrected on the action J near separatrix crossings, with the implicit
derivative of that correction), then β̄(H*) of eq. (6) at that amplitude. Draws over the top at
H take the constant-J capture (`descent.at_altitude`); still over the top at H* means
α_max = π, ``stabilized`` False, and an unstable design (a ≥ 0) gives π and the
isotropic-tumbling β̄: no NaN. (The plain RK4 path alone is off by up to 0.07 rad for single
draws crossing a separatrix, and by −1.2e-6 m²/kg in E[β̄] and 3e-4 rad in the kernel 90th
percentile for normal rates σ = (2, 6, 6) mrad/s, α0 ≤ 40°, 300 → 250 km.)

- E[β̄](H*): pathwise mean of β̄(H*) over the draws — unbiased for the discretized descent,
  standard error std/√n, gradient exact in both modes.
- Percentiles at H*: the conditional CDF F̂(q; H*) of `descent_probability_samples` would need a
  Newton solve through the descent per draw for every bisection step, so instead `kernel_quantile`
  of the per-draw α_max(H*): the root of the Gaussian-kernel-smoothed empirical CDF, bandwidth
  h = s n^(−1/3) (s the spread of the α_max), bisection and one implicit step. Consistent (h → 0,
  nh → ∞) with bias O(h²) = O(n^(−2/3)) from the smoothing, below the O(n^(−1/2)) sampling error
  (for normal α_max at n = 2000 and p = 0.9, z_p h²/(2s) ≈ 0.004 s against 0.038 s). The raw order statistic
  would be as consistent in value, but its pathwise derivative is that of the one draw at rank
  ⌈np⌉: asymptotically unbiased for dq_p/dθ = E[∂α_max/∂θ | α_max = q_p] yet not consistent
  (its variance does not fall with n; Hong 2009, "Estimating quantile sensitivities", Oper. Res.
  57(1), who batches for that reason), and it has kinks at rank swaps. The smoothed quantile's
  implicit derivative is the kernel-weighted mean of the pathwise derivatives of the ~n h f(q)
  draws near q (Liu & Hong 2009, "Kernel estimation of quantile sensitivities", Naval Res.
  Logist. 56(6)), consistent, smooth in the parameters, and exact for the estimator. At H* = H it
  is a different estimator of the same percentile than the separation-altitude conditional-CDF
  root (which has lower variance): the two agree within the sampling error, not to rounding.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, PRNGKeyArray

from . import _checks, descent
from ._sharding import split_batch
from .ballistic import ballistic_model
from ._numerics import bisect, bracketed_secant, safe_div as _safe_div, safe_sqrt as _safe_sqrt
from .closed_form import Oscillation
from .atmosphere import Atmosphere
from .rate_noise import RateNoise
from .sampling import AbstractRates, ConditionalCDF, SeparationSampler
from .satellite import Satellite

__all__ = [
    "conditional_probability",
    "DESCENT_HEIGHTS",
    "descent_oscillations",
    "descent_probability_samples",
    "DESCENT_ROOT_TRIPS",
    "descent_threshold",
    "DescentThreshold",
    "expected_beta",
    "kernel_quantile",
    "oscillations",
    "plain_monte_carlo",
    "planar_probability",
    "planar_required_a",
    "probability_samples",
    "quantile",
    "RateLaw",
    "RateNoise",
    "stabilization_probability",
    "THRESHOLD_XTOL",
]

Scalar = Float[ArrayLike, ""]
"""A scalar: an angle (rad), a probability, an altitude (m)."""
RateLaw = AbstractRates
"""The rate laws whose conditional law the estimators integrate out (`sampling.AbstractRates`)."""

_SG = jax.lax.stop_gradient
_TINY = 1e-300


@jax.custom_jvp
def _quadratic_roots(A2, A1, A0):
    """The roots t/A2 and A0/t of A2 r² + A1 r + A0, t = −(A1 + sign(A1)√D)/2 (cancellation-free;
    0 in place of a division by zero, and the real part where D < 0)."""
    sq = _safe_sqrt(A1 * A1 - 4.0 * A2 * A0)
    t = -0.5 * (A1 + jnp.where(A1 >= 0, sq, -sq))
    return _safe_div(t, A2), _safe_div(A0, t)


@_quadratic_roots.defjvp
def _quadratic_roots_jvp(primals, tangents):
    """Implicit derivatives dr = −(r² dA2 + r dA1 + dA0)/Q′(r), Q′(r) = 2 A2 r + A1 (0 at a double
    root): a few multiplications per draw instead of the backward pass of the square root, the
    divisions and their zero guards."""
    A2, A1, A0 = primals
    dA2, dA1, dA0 = tangents
    roots = _quadratic_roots(A2, A1, A0)
    return roots, tuple(-_safe_div((r * r) * dA2 + r * dA1 + dA0, 2.0 * A2 * r + A1) for r in roots)


def conditional_probability(
    alpha_star: Float[ArrayLike, "..."],
    alpha0: Float[ArrayLike, "..."],
    psi: Float[ArrayLike, "..."],
    R: Float[ArrayLike, "..."],
    a: Float[ArrayLike, "..."],
    cdf: ConditionalCDF,
) -> Float[Array, "..."]:
    """P(α_max ≤ α* | ψ, R, α0) for a transverse-rate magnitude with conditional CDF ``cdf``.

    α*, α0, ψ = θ − φ0 in rad, R = Jx ωx/Jn (rad/s), a (s⁻², < 0 restoring). Closed form from the
    quadratic Q(ω_t) of the module docstring; 0 where α* ≤ α0 or a ≥ 0.
    """
    al0 = jnp.asarray(alpha0, jnp.float64)
    return _conditional_probability(alpha_star, jnp.sin(al0), jnp.sin(0.5 * al0), jnp.sin(jnp.asarray(psi, jnp.float64)), R, a, cdf)


def _threshold_quadratic(alpha_star, sin_al0, sin_half_al0, sin_psi, R, a):
    """Coefficients (A2, A1, A0) of Q(ω_t) (module docstring) and d = cos α0 − cos α*."""
    al, sin_al0, sin_half_al0, sin_psi, R, a = (
        jnp.asarray(v, jnp.float64) for v in (alpha_star, sin_al0, sin_half_al0, sin_psi, R, a)
    )
    s2 = jnp.sin(al) ** 2
    g = sin_psi * sin_al0
    # cos α0 − cos α* = 2(sin²(α*/2) − sin²(α0/2)): absolute error ~1e-16, so P ~ 1e-16 accurate
    # even where α* ≈ α0 (P → 0 there).
    sh = jnp.sin(0.5 * al)
    d = 2.0 * (sh - sin_half_al0) * (sh + sin_half_al0)
    absa = jnp.maximum(-a, 0.0)
    return s2 - g * g, -2.0 * R * g * d, -d * (2.0 * absa * s2 + R * R * d), d  # A0 ≤ 0


def _conditional_probability(alpha_star, sin_al0, sin_half_al0, sin_psi, R, a, cdf):
    """`conditional_probability` from sin α0, sin(α0/2) and sin ψ (no per-draw trigonometry)."""
    A2, A1, A0, d = _threshold_quadratic(alpha_star, sin_al0, sin_half_al0, sin_psi, R, a)
    ra, rb = _quadratic_roots(A2, A1, A0)
    up = A2 > 0
    # A2 > 0: exactly one non-negative root w*, below it Q ≤ 0: P = F(w*).
    # A2 ≤ 0 (α* near 180°): Q ≤ 0 except between two positive roots r1 < r2, if they exist:
    # P = 1 − F(r2) + F(r1). One CDF evaluation serves F(w*) and F(r1).
    r1, r2 = jnp.minimum(ra, rb), jnp.maximum(ra, rb)
    gap = (A1 > 0) & (A1 * A1 > 4.0 * A2 * A0) & (A2 < 0)
    F1 = cdf(jnp.maximum(jnp.where(up, r2, r1), 0.0))
    # The second CDF evaluation only if some draw is in the corner (always, under vmap).
    corner = lambda: jnp.where(gap, 1.0 - cdf(jnp.maximum(r2, 0.0)) + F1, 1.0)  # noqa: E731
    p_down = jax.lax.cond(jnp.any(~up), corner, lambda: jnp.ones_like(F1))
    p = jnp.where(up, F1, p_down)
    return jnp.where((d > 0) & (a < 0), p, 0.0)


def planar_probability(alpha_star: Scalar, a: Float[ArrayLike, "..."], sigma: Scalar, alpha0: Float[ArrayLike, "..."] = 0.0) -> Float[Array, "..."]:
    """Planar Rayleigh law P(α_max ≤ α*) = 1 − exp(−2|a|(sin²(α*/2) − sin²(α0/2))/σ²) (docs/physics.md).

    α*, α0 rad; a s⁻² (< 0); σ rad/s (per transverse component). 0 for a ≥ 0 or α* ≤ α0.
    """
    a = jnp.asarray(a, jnp.float64)
    x = jnp.sin(0.5 * jnp.asarray(alpha_star)) ** 2 - jnp.sin(0.5 * jnp.asarray(alpha0)) ** 2
    p = -jnp.expm1(-2.0 * jnp.maximum(-a, 0.0) * jnp.maximum(x, 0.0) / jnp.asarray(sigma) ** 2)
    return jnp.where(a < 0, p, 0.0)


def planar_required_a(alpha_star: Scalar, p_star: Scalar, sigma: Scalar) -> Float[Array, "..."]:
    """The article family's design rule: |a| ≥ σ² ln(1/(1 − p*)) / (2 sin²(α*/2)), s⁻²."""
    return jnp.asarray(sigma) ** 2 * -jnp.log1p(-jnp.asarray(p_star)) / (2.0 * jnp.sin(0.5 * jnp.asarray(alpha_star)) ** 2)


def _mean_se(v):
    """Mean over the leading axis and its standard error std/√n (zero, not NaN, gradient at std = 0)."""
    m = jnp.mean(v, axis=0)
    return m, _safe_sqrt(jnp.mean((v - m) ** 2, axis=0) / v.shape[0])


def _psi_terms(draws: RateNoise, rates):
    """(ωx, sin ψ, conditional CDF) of the draws, ψ = θ − φ0 (sin(θ − φ0) from cos θ, sin θ)."""
    wx, c, s, cdf = draws.transverse(rates)
    return wx, s * draws.cos_phi0 - c * draws.sin_phi0, cdf


def _constants(satellite, draws: RateNoise, rates, H, atmosphere):
    wx, sin_psi, cdf = _psi_terms(draws, rates)
    R = satellite.Jx * wx / satellite.Jn
    a = satellite.restoring_coefficient(H, atmosphere)
    return R, sin_psi, a, cdf


def probability_samples(satellite: Satellite, draws: RateNoise, rates: RateLaw, alpha_star: Scalar, H: Scalar, atmosphere: Atmosphere) -> Float[Array, " n"]:
    """Per-draw conditional probabilities P(α_max ≤ α* | θ, ωx, α0, φ0) at altitude H (m)."""
    R, sin_psi, a, cdf = _constants(satellite, draws, rates, H, atmosphere)
    return _conditional_probability(alpha_star, draws.sin_alpha0, draws.sin_half_alpha0, sin_psi, R, a, cdf)


DESCENT_HEIGHTS = 16
"""Default number of heights (H … H*, uniform in H, so nearly uniform in ln|a|) of the descent path."""
DESCENT_ROOT_TRIPS = 8
"""Default number of safeguarded secant trips (path evaluations) on the threshold ω_t* at H*."""


def _separation_root(alpha_star, sin_al0, sin_half_al0, sin_psi, R, a):
    """(ω_t*, up): the non-negative root of Q at the separation altitude and whether the draw is
    in the regular regime A2 = s*² − g² > 0 (α_max ≤ α* ⟺ ω_t ≤ ω_t*); ω_t* = 0 where α* ≤ α0."""
    A2, A1, A0, d = _threshold_quadratic(alpha_star, sin_al0, sin_half_al0, sin_psi, R, a)
    ra, rb = _quadratic_roots(A2, A1, A0)
    return jnp.where(d > 0, jnp.maximum(jnp.maximum(ra, rb), 0.0), 0.0), A2 > 0


def _alpha_max_end(wt, cos_psi, sin_psi, alpha0, R, a_path, coupling, ballistic, separatrix=True):
    """α_max (rad) at a_path[-1] after the descent from a_path[0], per draw, for transverse-rate
    magnitude ``wt`` (α̇0 = ω_t cos ψ, ω⊥0 = ω_t sin ψ, so G = R cos α0 + ω⊥0 sin α0 moves with it).

    ``separatrix=True``: as `descent.track` at its last height (`_descend`, Newton-corrected on J
    near separatrix crossings, draws over the top captured). ``separatrix=False``: the plain RK4
    path only (no action integrals; draws over the top start at α_max = `descent.ALPHA_MAX_CEILING`), the cheap form
    used inside the root iterations.

    Returns (α_max, converged): whether every constant-action solve of the draw's path converged
    (`descent.alpha_max_path`'s flags; all True on the plain path, which has none)."""
    osc0 = Oscillation.from_initial_state(alpha0, wt * cos_psi, wt * sin_psi, R, a_path[0])
    if not separatrix:
        end = descent.alpha_max_path(jnp.minimum(osc0.alpha_max, descent.ALPHA_MAX_CEILING), R, osc0.G, a_path, coupling,
                                     ballistic=ballistic)[-1]
        return end, jnp.ones(end.shape, bool)
    return _descend(osc0, a_path, coupling, ballistic)


def _descend(osc0: Oscillation, a_path, coupling, ballistic):
    """(α_max (rad) at a_path[-1] (s⁻²) after the descent from ``osc0`` at a_path[0], whether
    every constant-action solve on the way and the roots of ``osc0`` converged), per draw, as `descent.track` at its last
    height: librating draws on `descent.alpha_max_path`, corrected on J near separatrix
    crossings, and draws over the top at separation captured at constant J (``over_top``; π
    where still over the top); implicit derivatives for both."""
    lib = osc0.stabilized
    al0 = jnp.where(lib, osc0.alpha_max, 0.5 * jnp.pi)
    path, ok = descent.alpha_max_path(al0, osc0.R, osc0.G, a_path, coupling, ballistic=ballistic, action0=osc0.action(),
                                      over_top=osc0.restoring & ~lib, return_converged=True)
    return path[-1], jnp.all(ok, axis=0) & osc0.converged


def _restoring_path(satellite, H, H_star, atmosphere, n_heights):
    """a (s⁻²) on ``n_heights`` heights uniform in H from H to H_star (m)."""
    heights = jnp.linspace(jnp.asarray(H, jnp.float64), jnp.asarray(H_star, jnp.float64), n_heights)
    return satellite.restoring_coefficient(heights, atmosphere)


THRESHOLD_XTOL = 1e-9
"""The threshold search reports convergence where its final Newton step is within this relative
to ω_t* (or to the rate scale 1e-3 √|a0| near ω_t* = 0)."""


class DescentThreshold(NamedTuple):
    """Per draw, the threshold ω_t* of `descent_threshold` and the draw's data.

    Attributes:
        w_star: ω_t* (rad/s) with α_max(H*; ω_t*) = α*.
        residual: α_max(H*; ω_t*) − α* (rad) at the last search iterate, on the corrected path
            (no gradient).
        regular: the draws the threshold handles (A2 > 0 at separation and a < 0).
        p_sep: the separation-altitude conditional probability (used for the others).
        cdf: the conditional law of ω_t.
        converged: the search's final Newton step within `THRESHOLD_XTOL` (relative) or no
            root above ω_t* = 0, and every constant-action solve of the corrected path at the
            root converged; True for the draws that are not ``regular`` (no search).
    """

    w_star: Float[Array, " n"]
    residual: Float[Array, " n"]
    regular: Bool[Array, " n"]
    p_sep: Float[Array, " n"]
    cdf: ConditionalCDF
    converged: Bool[Array, " n"]


def descent_threshold(satellite: Satellite, draws: RateNoise, rates: RateLaw, alpha_star: Scalar, H: Scalar, H_star: Scalar, atmosphere: Atmosphere, *,
                      coupling: str = "drag", n_heights: int = DESCENT_HEIGHTS,
                      n_iter: int = DESCENT_ROOT_TRIPS) -> DescentThreshold:
    """Per draw the threshold ω_t* (rad/s) with α_max(H*; ω_t*) = α*, and the draw's data
    (`DescentThreshold`). See `descent_probability_samples`.
    """
    _check_entry("descent_threshold", alpha_star=alpha_star, H=H, H_star=H_star)
    ballistic = ballistic_model(satellite)
    wx, c, s, cdf = draws.transverse(rates)
    sin_psi = s * draws.cos_phi0 - c * draws.sin_phi0
    cos_psi = c * draws.cos_phi0 + s * draws.sin_phi0
    R = satellite.Jx * wx / satellite.Jn
    a_path = _restoring_path(satellite, H, H_star, atmosphere, n_heights)
    a0, a1 = a_path[0], a_path[-1]
    al0 = draws.alpha0
    stable = (a0 < 0) & (a1 < 0)
    args = (alpha_star, draws.sin_alpha0, draws.sin_half_alpha0, sin_psi, R, a0)
    lo, up = _separation_root(*args)
    p_sep = _conditional_probability(*args, cdf)
    # Starting guess: the separation threshold of the angle that the small-amplitude law
    # α_max ∝ |a|^(−1/4) maps onto α* at H* (where that lies in the regular regime).
    ratio = _safe_div(a1, jnp.where(stable, a0, -1.0)) ** 0.25
    al_up = jnp.minimum(jnp.asarray(alpha_star, jnp.float64) * ratio, 0.5 * (jnp.asarray(alpha_star) + jnp.pi))
    guess, up_guess = _separation_root(al_up, *args[1:])
    guess = jnp.where(up_guess, jnp.maximum(guess, lo), lo * ratio)

    # The root search on stopped constants: nothing is differentiated through the iterations.
    cst = _SG((cos_psi, sin_psi, al0, R, a_path))
    end = lambda w, cp, sp, al, R, ap, full=True: _alpha_max_end(w, cp, sp, al, R, ap, coupling, ballistic, full)  # noqa: E731
    # The iterations use the plain RK4 path (the action-based separatrix correction would put
    # the action solves into every trip) and the secant method: a slope by forward-mode
    # autodiff through the path costs ~6 path evaluations on XLA:CPU, one secant step one.
    # The final implicit step uses the corrected path.
    h_sg = lambda w: end(w, *cst, full=False)[0] - alpha_star  # noqa: E731
    unit = jnp.ones_like(lo)
    scale = 1e-3 * jnp.sqrt(jnp.maximum(-_SG(a0), _TINY))  # a rate step where x = 0 and no bracket
    x0 = _SG(guess)
    root = bracketed_secant(h_sg, x0, x0 + jnp.maximum(1e-2 * x0, scale), _SG(lo), jnp.full_like(lo, jnp.inf),
                            n_iter=n_iter, expand=lambda x: jnp.maximum(2.0 * x, x + scale))
    x = _SG(root.value)
    # Implicit-function step: ω* = x − h(x; θ)/∂h/∂ω_t, with the slope stopped, gives
    # dω*/dθ = −(∂h/∂θ)/(∂h/∂ω_t) exactly.
    # The slope comes from the plain path (the same away from separatrix crossings); forming
    # it on the corrected path would put a jvp of the action solves into every compilation.
    end_x, path_ok = end(x, cos_psi, sin_psi, al0, R, a_path)
    hx = end_x - alpha_star
    dh = _SG(jax.jvp(h_sg, (x,), (unit,))[1])
    w_star = x - _safe_div(hx, dh)
    # No root above a zero lower bound (α* ≤ α0 and α_max(H*) > α* already at rest): ω* = 0.
    none = (x <= 0) & (_SG(hx) > 0)
    w_star = jnp.where(none | ~(dh > 0), x, w_star)
    regular = up & stable
    # Converged: the final Newton step is small (ω_t* is then within ~its square), or no root above 0.
    # (The secant's own last step says nothing once it has converged: through two iterates that agree
    # to rounding it can jump anywhere in the bracket, while the best iterate is kept.)
    step_ok = (dh > 0) & (jnp.abs(_SG(w_star) - x) <= THRESHOLD_XTOL * jnp.maximum(x, scale))
    return DescentThreshold(w_star, _SG(hx), regular, p_sep, cdf, ((step_ok | none) & path_ok) | ~regular)


def descent_probability_samples(satellite: Satellite, draws: RateNoise, rates: RateLaw, alpha_star: Scalar, H: Scalar, H_star: Scalar, atmosphere: Atmosphere,
                                *, coupling: str = "drag", n_heights: int = DESCENT_HEIGHTS,
                                n_iter: int = DESCENT_ROOT_TRIPS) -> Float[Array, " n"]:
    """Per-draw conditional probabilities P(α_max(H*) ≤ α* | θ, ωx, α0, φ0) after the descent
    from the separation altitude H (m) to H_star (m).

    For fixed (ψ, ωx, α0) the event is again ω_t ≤ ω_t*, now with α_max(H*; ω_t*) = α* on the
    `descent.alpha_max_path` (``coupling`` "drag" or "article"; ``n_heights`` heights uniform
    in H from H to H*). ω_t* is found by ``n_iter`` safeguarded secant trips (`_numerics.bracketed_secant`,
    bracket [ω_t*(H), ∞): the separation threshold is a lower bound, the descent lowers α_max),
    started from the separation threshold of the angle α* (a*/a0)^(1/4) (the small-amplitude
    law), and finished by an implicit-function step (slope by forward-mode jvp), so
    the gradient w.r.t. satellite, rates and design is exact without differentiating through the
    iterations. Then P = F_t(ω_t*).

    Draws in the corner A2 = s*² − g² ≤ 0 at separation (α* within α0 of 180°, where α_max is
    not monotone in ω_t) keep their separation-altitude probability: a lower bound there.
    """
    return _descent_probability(satellite, draws, rates, alpha_star, H, H_star, atmosphere, coupling, n_heights, n_iter)[0]


def _descent_probability(satellite, draws, rates, alpha_star, H, H_star, atmosphere, coupling, n_heights, n_iter):
    """(`descent_probability_samples`, the threshold's ``converged`` flags), per draw."""
    th = descent_threshold(satellite, draws, rates, alpha_star, H, H_star, atmosphere, coupling=coupling,
                           n_heights=n_heights, n_iter=n_iter)
    return jnp.where(th.regular, th.cdf(jnp.maximum(th.w_star, 0.0)), th.p_sep), th.converged


def _at_separation(H, H_star) -> bool:
    """Whether the estimate is the separation-altitude one: no H_star, or H_star == H as plain
    numbers (a traced H_star always goes down the descent path, so one compilation serves all)."""
    return H_star is None or (not isinstance(H_star, jax.core.Tracer) and not isinstance(H, jax.core.Tracer)
                              and float(H_star) == float(H))


def _check_entry(where, alpha_star=None, p=None, H=None, H_star=None):
    """The estimators' argument checks (x64; α* in (0, π] rad, p in (0, 1), H and H* orbital
    altitudes (`_checks.check_altitude`), H* ≤ H), on concrete values: traced ones (inside
    grad/jit) were checked where they were made."""
    _checks.require_x64(where)
    if alpha_star is not None and _checks.is_concrete(alpha_star) and np.ndim(alpha_star) == 0:
        _checks.check_real(f"{where}: alpha_star", alpha_star, 0.0, np.pi, lo_open=True, unit="rad")
    if p is not None and _checks.is_concrete(p) and np.ndim(p) == 0:
        _checks.check_real(f"{where}: p", p, 0.0, 1.0, lo_open=True, hi_open=True)
    H, H_star = (h if h is not None and _checks.is_concrete(h) and np.ndim(h) == 0 else None for h in (H, H_star))
    _checks.check_descent_altitudes(f"{where}: ", H, H_star)


def _f64(x):
    return jnp.asarray(x, jnp.float64)


def stabilization_probability(satellite: Satellite, draws: RateNoise, rates: RateLaw, alpha_star: Scalar, H: Scalar, atmosphere: Atmosphere, *,
                              H_star: Scalar | None = None, coupling: str = "drag", n_heights: int = DESCENT_HEIGHTS,
                              n_iter: int = DESCENT_ROOT_TRIPS, return_converged: bool = False) -> tuple[Array, ...]:
    """Conditional-MC estimate of P(α_max ≤ α*) and its standard error.

    At the altitude H (m) where the rates are given (``H_star=None``), or at a lower H_star (m)
    after the adiabatic descent from H (`descent_probability_samples`: ``coupling``,
    ``n_heights``, ``n_iter``). Compiled by itself: one compilation per draw count and option,
    shared by every α*, H, H*, satellite and rate law of the same structure.

    ``return_converged``: also return the per-draw flags (n,) of `descent_threshold` (the
    threshold search and the corrected path at its root converged; all True at separation,
    where P is closed-form). Without it, a call outside any JAX transformation warns when a draw
    did not converge; under ``jit``/``grad`` only the flags can tell.
    """
    _check_entry("stabilization_probability", alpha_star=alpha_star, H=H, H_star=H_star)
    descent._check_coupling(coupling)
    H_star = None if _at_separation(H, H_star) else _f64(H_star)
    out = _probability(satellite, draws, rates, _f64(alpha_star), _f64(H), atmosphere, H_star, coupling, n_heights, n_iter)
    return _with_flags("stabilization_probability", out, return_converged,
                       "the threshold search or a constant-action solve of the descent path")


def _with_flags(where, out, return_converged, what):
    """``out`` = (*estimate, per-draw converged flags): all of it with ``return_converged``, else
    the estimate, after a warning if the flags are concrete and some are False."""
    *estimate, converged = out
    if return_converged:
        return (*estimate, converged)
    if not isinstance(converged, jax.core.Tracer):
        bad = int(np.count_nonzero(~np.asarray(converged)))
        if bad:
            warnings.warn(f"{where}: {what} did not converge for {bad} of {np.size(converged)} draws (their values "
                          "are the last iterates); return_converged=True gives the per-draw flags", stacklevel=3)
    return estimate[0] if len(estimate) == 1 else tuple(estimate)


def _per_draw(fn, satellite, draws: RateNoise, *args):
    """``fn(satellite, draws, *args)`` (outputs per draw on the leading axis), each local device
    computing its share of the draws (`_sharding.split_batch`; one device: the call itself), so
    the descent estimators use every core where there is a CPU device per core."""
    return split_batch(lambda d, rest: fn(rest[0], d, *rest[1:]), draws, (satellite, *args))


@eqx.filter_jit
def _probability(satellite, draws, rates, alpha_star, H, atmosphere, H_star, coupling, n_heights, n_iter):
    if H_star is None:
        samples = probability_samples(satellite, draws, rates, alpha_star, H, atmosphere)
        return (*_mean_se(samples), jnp.ones(samples.shape, bool))
    samples, converged = _per_draw(_descent_probability, satellite, draws, rates, alpha_star, H, H_star, atmosphere,
                                   coupling, n_heights, n_iter)
    return (*_mean_se(samples), converged)


def _initial_oscillations(satellite, draws: RateNoise, rates, a) -> Oscillation:
    w = draws.omega(rates)
    # `motion.initial_rates` with the stored cos φ0, sin φ0.
    alpha_dot0 = w[:, 1] * draws.cos_phi0 + w[:, 2] * draws.sin_phi0
    omega_perp0 = -w[:, 1] * draws.sin_phi0 + w[:, 2] * draws.cos_phi0
    R = satellite.Jx * w[:, 0] / satellite.Jn
    return Oscillation.from_initial_state(draws.alpha0, alpha_dot0, omega_perp0, R, a)


def oscillations(satellite: Satellite, draws: RateNoise, rates: RateLaw, H: Scalar, atmosphere: Atmosphere) -> Oscillation:
    """The closed-form oscillation of every draw at altitude H (m) (as `monte_carlo`)."""
    return _initial_oscillations(satellite, draws, rates, satellite.restoring_coefficient(H, atmosphere))


def descent_oscillations(satellite: Satellite, draws: RateNoise, rates: RateLaw, H: Scalar, H_star: Scalar, atmosphere: Atmosphere, *,
                         coupling: str = "drag", n_heights: int = DESCENT_HEIGHTS,
                         return_converged: bool = False) -> Oscillation | tuple[Oscillation, Bool[Array, " n"]]:
    """The oscillation of every draw at H_star (m) after the adiabatic descent from the separation
    altitude H (m): `descent.track` evaluated at its last height only.

    α_max follows `descent.alpha_max_path` (``coupling`` "drag" or "article") on ``n_heights``
    heights uniform in H, corrected on the action at separatrix crossings (with the implicit
    derivative of the correction); draws over the top at H are
    captured by the constant-J solve, and those still over the top at H* keep α_max = π with
    ``stabilized`` False (as for a ≥ 0): finite everywhere. R and G stay fixed. Differentiable
    in both modes (reverse mode recomputes the path's stages rather than storing them: `descent._rates`).
    ``return_converged``: also return per draw whether every constant-action solve of its path
    converged (`descent.alpha_max_path`'s flags).
    """
    _check_entry("descent_oscillations", H=H, H_star=H_star)
    a_path = _restoring_path(satellite, H, H_star, atmosphere, n_heights)
    osc0 = _initial_oscillations(satellite, draws, rates, a_path[0])
    end, converged = _descend(osc0, a_path, coupling, ballistic_model(satellite))
    osc = Oscillation.from_alpha_max(end, osc0.R, osc0.G, a_path[-1])
    osc = eqx.tree_at(lambda o: o.stabilized, osc, osc.stabilized & (end < jnp.pi))
    return (osc, converged) if return_converged else osc


def expected_beta(satellite: Satellite, draws: RateNoise, rates: RateLaw, H: Scalar, atmosphere: Atmosphere, *,
                  H_star: Scalar | None = None, coupling: str = "drag", n_heights: int = DESCENT_HEIGHTS,
                  return_converged: bool = False) -> tuple[Array, ...]:
    """Pathwise MC estimate of E[β̄] (eq. 6 on the satellite's series, m²/kg) and its standard error.

    At the altitude H (m) where the rates are given (``H_star=None``), or at a lower H_star (m),
    each draw carried down the adiabatic descent (`descent_oscillations`: ``coupling``,
    ``n_heights``). Unbiased for the β̄ of the discretized descent; rotating or unstable draws
    enter with the β̄ that `descent.track` gives them. Compiled by itself.
    ``return_converged``: also return the per-draw flags (n,) of `descent_oscillations` (all
    True at separation); without it, a call outside any JAX transformation warns when a draw's
    path did not converge.
    """
    _check_entry("expected_beta", H=H, H_star=H_star)
    descent._check_coupling(coupling)
    H_star = None if _at_separation(H, H_star) else _f64(H_star)
    out = _expected_beta(satellite, draws, rates, _f64(H), atmosphere, H_star, coupling, n_heights)
    return _with_flags("expected_beta", out, return_converged, "a constant-action solve of the descent path")


def _oscillations_and_flags(satellite, draws, rates, H, H_star, atmosphere, coupling, n_heights):
    """The draws' oscillations at H (``H_star=None``) or at H_star after the descent, and their
    converged flags, each device computing its share of the draws."""
    if H_star is None:
        osc = oscillations(satellite, draws, rates, H, atmosphere)
        return osc, jnp.ones(osc.alpha_max.shape, bool)

    def path(satellite, draws, rates, H, H_star, atmosphere, coupling, n_heights):
        return descent_oscillations(satellite, draws, rates, H, H_star, atmosphere, coupling=coupling,
                                    n_heights=n_heights, return_converged=True)

    return _per_draw(path, satellite, draws, rates, H, H_star, atmosphere, coupling, n_heights)


@eqx.filter_jit
def _expected_beta(satellite, draws, rates, H, atmosphere, H_star, coupling, n_heights):
    osc, converged = _oscillations_and_flags(satellite, draws, rates, H, H_star, atmosphere, coupling, n_heights)
    return (*_mean_se(ballistic_model(satellite).mean(osc)), converged)


def quantile(satellite: Satellite, draws: RateNoise, rates: RateLaw, p: Scalar, H: Scalar, atmosphere: Atmosphere, *,
             H_star: Scalar | None = None, coupling: str = "drag", n_heights: int = DESCENT_HEIGHTS,
             n_iter: int = 60, return_converged: bool = False) -> Array | tuple[Array, Array]:
    """p-quantile of α_max (rad).

    At the separation altitude H (m) (``H_star=None``): the root of F̂(q) = p, F̂ the
    conditional-MC CDF. Bisection on [max α0, π] with a fixed trip count, then one
    implicit-function step, so the gradient is −∂F̂/∂θ / F̂′(q) exactly (nothing is
    differentiated through the loop). Where a fraction ≥ 1 − p of the draws reaches 180° the
    quantile is π, with zero gradient.

    At a lower H_star (m): `kernel_quantile` of the per-draw α_max(H*) of
    `descent_oscillations` (``coupling``, ``n_heights``); see the module docstring for its bias
    and why it is not the conditional CDF's root. ``n_iter``: bisection trips (60 take any
    bracket in [0, π] below 3e-18 rad: converged by construction). Compiled by itself.
    ``return_converged``: also return the per-draw flags (n,) of `descent_oscillations` (all
    True at separation); without it, a call outside any JAX transformation warns when a draw's
    path did not converge.
    """
    _check_entry("quantile", p=p, H=H, H_star=H_star)
    descent._check_coupling(coupling)
    H_star = None if _at_separation(H, H_star) else _f64(H_star)
    out = _quantile(satellite, draws, rates, _f64(p), _f64(H), atmosphere, H_star, coupling, n_heights, n_iter)
    return _with_flags("quantile", out, return_converged, "a constant-action solve of the descent path")


@eqx.filter_jit
def _quantile(satellite, draws, rates, p, H, atmosphere, H_star, coupling, n_heights, n_iter):
    if H_star is not None:
        osc, converged = _oscillations_and_flags(satellite, draws, rates, H, H_star, atmosphere, coupling, n_heights)
        return kernel_quantile(osc.alpha_max, p, osc.stabilized, n_iter), converged
    return _separation_quantile(satellite, draws, rates, p, H, atmosphere, n_iter), jnp.ones(draws.alpha0.shape, bool)


def _separation_quantile(satellite, draws, rates, p, H, atmosphere, n_iter):
    """The root of the conditional-MC CDF F̂(q) = p at the separation altitude (`quantile`)."""
    R, sin_psi, a, cdf = _constants(satellite, draws, rates, H, atmosphere)
    F = lambda q, R, sin_psi, a: jnp.mean(  # noqa: E731
        _conditional_probability(q, draws.sin_alpha0, draws.sin_half_alpha0, sin_psi, R, a, cdf)
    )
    R_, psi_, a_ = _SG(R), _SG(sin_psi), _SG(a)
    lo, hi = bisect(lambda q: F(q, R_, psi_, a_) < p, jnp.max(draws.alpha0), jnp.pi, n_iter=n_iter)
    q = _SG(0.5 * (lo + hi))
    top = hi >= jnp.pi
    q = jnp.where(top, 0.5 * jnp.pi, q)  # keeps the untaken branch's derivatives finite
    slope = jax.grad(F)(q, R_, psi_, a_)
    q = q - _safe_div(F(q, R, sin_psi, a) - p, _SG(slope))
    return jnp.where(top, jnp.pi, q)


def kernel_quantile(alpha_max: Float[ArrayLike, " n"], p: Scalar, stabilized: ArrayLike | None = None, n_iter: int = 60) -> Float[Array, ""]:
    """p-quantile (rad) of the kernel-smoothed empirical distribution of per-draw α_max (rad).

    F̃(q) = mean_i F_i(q): for a librating draw (``stabilized``, default all) the Gaussian kernel
    CDF of bandwidth h reflected at π, F_i = Φ((q − α_i)/h) + 1 − Φ((2π − q − α_i)/h), so F_i(π) = 1;
    a draw over the top (α_max = π) is a point mass at π. h = s n^(−1/3), s the standard
    deviation of the librating α_i (at least 1e-9 rad). The root of F̃(q) = p is found by
    bisection on [0, π] (fixed trip count) and one implicit-function step, so the gradient is
    exactly that of the estimator (h included): dq = Σ_i F_i′ dα_i / Σ_i F_i′ + (h term), a
    kernel-weighted mean of the pathwise derivatives of the draws near the quantile. Where the
    librating fraction is ≤ p the quantile is π, with zero gradient.
    """
    x = jnp.asarray(alpha_max, jnp.float64)
    w = jnp.ones(x.shape, jnp.float64) if stabilized is None else jnp.asarray(stabilized).astype(jnp.float64)
    n = x.shape[0]
    count = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(w * x) / count
    s = _safe_sqrt(jnp.sum(w * (x - mean) ** 2) / count)
    h = jnp.maximum(s, 1e-9) * n ** (-1.0 / 3.0)
    xl = jnp.where(w > 0, x, 0.0)  # the point masses' α_max enter F̃ through w only

    def F(q, xl, h):
        ndtr = jax.scipy.special.ndtr
        return jnp.sum(w * (ndtr((q - xl) / h) + ndtr((q + xl - 2 * jnp.pi) / h))) / n

    xs, hs = _SG(xl), _SG(h)
    lo, hi = bisect(lambda q: F(q, xs, hs) < p, 0.0, jnp.pi, n_iter=n_iter)
    q = _SG(0.5 * (lo + hi))
    top = hi >= jnp.pi
    q = jnp.where(top, 0.5 * jnp.pi, q)
    slope = jax.grad(F)(q, xs, hs)
    q = q - _safe_div(F(q, xl, h) - p, _SG(slope))
    return jnp.where(top, jnp.pi, q)


def plain_monte_carlo(satellite: Satellite, sampler: SeparationSampler, key: PRNGKeyArray, n: int, alpha_star: Scalar, H: Scalar, atmosphere: Atmosphere,
                      *, block: int = 50_000, H_star: Scalar | None = None, coupling: str = "drag", dH: float = 2e3) -> dict:
    """Independent plain Monte Carlo (indicator counts), in blocks: P̂(α_max ≤ α*), its standard
    error, E[β̄] and its standard error, from n fresh samples of ``sampler`` (no conditioning).

    With ``H_star`` (m, < H) α_max and β̄ are those at H*, after `descent.track` from H on a
    height grid of step ≤ ``dH`` (m) with ``coupling``."""
    _check_entry("plain_monte_carlo", alpha_star=alpha_star, H=H, H_star=H_star)
    n = _checks.check_count("plain_monte_carlo: n", n, 1)
    block = _checks.check_count("plain_monte_carlo: block", block, 1)
    _checks.check_real("plain_monte_carlo: dH", dH, 0.0, lo_open=True, unit="m")
    stats = []
    block = min(block, n)
    alpha_star, H = jnp.asarray(alpha_star, jnp.float64), jnp.asarray(H, jnp.float64)
    if H_star is not None:
        k = max(1, int(np.ceil((float(H) - float(H_star)) / dH)))
        heights = jnp.linspace(H, jnp.asarray(H_star, jnp.float64), k + 1)
    for i, start in enumerate(range(0, n, block)):
        # Full blocks only (one compiled shape); the last one is truncated after evaluation.
        states = sampler.sample(jax.random.fold_in(key, i), block)
        if H_star is None:
            out = _indicator_block(satellite, states, alpha_star, H, atmosphere)
        else:
            out = _indicator_block_descent(satellite, states, alpha_star, heights, atmosphere, coupling)
        stats.append(jax.tree.map(lambda x: x[: n - start], out))
    hit = jnp.concatenate([s[0] for s in stats])
    beta = jnp.concatenate([s[1] for s in stats])
    amax = jnp.concatenate([s[2] for s in stats])
    return {
        "p": float(jnp.mean(hit)), "p_se": float(jnp.std(hit) / jnp.sqrt(n)),
        "beta": float(jnp.mean(beta)), "beta_se": float(jnp.std(beta) / jnp.sqrt(n)),
        "alpha_max": amax, "n": n,
    }  # fmt: skip


@eqx.filter_jit
def _indicator_block(satellite, states, alpha_star, H, atmosphere):
    osc = states.oscillation(satellite, H, atmosphere)
    amax = osc.alpha_max
    return (amax <= alpha_star).astype(jnp.float64), ballistic_model(satellite).mean(osc), amax


@eqx.filter_jit
def _indicator_block_descent(satellite, states, alpha_star, heights, atmosphere, coupling):
    a = satellite.restoring_coefficient(heights, atmosphere)
    osc0 = states.oscillation(satellite, heights[0], atmosphere, a=a[0])
    ballistic = ballistic_model(satellite)
    osc = descent.track(osc0, a, coupling, ballistic=ballistic)
    end = jax.tree.map(lambda x: x[-1], osc)
    amax = end.alpha_max
    return (amax <= alpha_star).astype(jnp.float64), ballistic.mean(end), amax
