"""The reduced spatial angle-of-attack motion: eq. (1), its energy (4), and its constants R, G, E.

Body axes: x is the longitudinal (symmetry) axis; the flow direction in body axes is
e_V = (cos α, −sin α sin φ, sin α cos φ) (docs/physics.md). All rates in rad/s, angles in rad.

Eq. (1), α̈ = a sin α − (G − R cos α)(R − G cos α)/sin³α, is singular at sin α = 0. We evaluate
it in an algebraically identical form that keeps only the physical centrifugal barrier singular:

    (G − R cos α)(R − G cos α)/sin³α = −(G − R)² cos α / sin³α + RG sin(α/2) / (2 cos³(α/2))
                                     = −(G + R)² cos α / sin³α + RG cos(α/2) / (2 sin³(α/2)),

using the first form for cos α ≥ 0 and the second for cos α < 0. The remaining barrier
(G ∓ R)²/sin³α is what keeps α away from 0 (or π) whenever G ≠ R (G ≠ −R); when G = R exactly the
motion passes through α = 0 and the first form is smooth and odd in α, so eq. (1) simply
continues α to negative values (a signed planar angle; |α| is the angle of attack). The energy (4)
is rewritten the same way.
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._xla_cpu import sincos
from .atmosphere import USSA76, Atmosphere
from .satellite import Satellite

__all__ = [
    "angular_acceleration",
    "effective_potential",
    "energy",
    "initial_rates",
    "motion_constants",
]


def _safe_sin(alpha):
    # Keeps the untaken branch of a jnp.where finite (and its gradient free of NaN).
    s = jnp.sin(alpha)
    return jnp.where(s == 0, 1.0, s)


def _centrifugal(alpha, R, G):
    """(G − R cos α)(R − G cos α)/sin³α without the removable 0/0 at α = 0 or α = π."""
    c = jnp.cos(alpha)
    near_zero = c >= 0
    s3 = _safe_sin(alpha) ** 3
    half = 0.5 * alpha
    t_zero = -((G - R) ** 2) * c / s3 + R * G * jnp.sin(half) / (2 * jnp.cos(jnp.where(near_zero, half, 0.0)) ** 3)
    sh = jnp.sin(jnp.where(near_zero, 0.5, half))
    t_pi = -((G + R) ** 2) * c / s3 + R * G * jnp.cos(half) / (2 * sh**3)
    return jnp.where(near_zero, t_zero, t_pi)


def angular_acceleration(
    alpha: Float[ArrayLike, "..."], R: Float[ArrayLike, "..."], G: Float[ArrayLike, "..."], a: Float[ArrayLike, "..."]
) -> Float[Array, "..."]:
    """α̈ of eq. (1), rad/s², for angle of attack α (rad), R, G (rad/s) and a (s⁻²)."""
    alpha = jnp.asarray(alpha)
    return a * jnp.sin(alpha) - _centrifugal(alpha, R, G)


def effective_potential(alpha: Float[ArrayLike, "..."], R: Float[ArrayLike, "..."], G: Float[ArrayLike, "..."], a: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """(R² + G² − 2RG cos α)/(2 sin²α) + a cos α of eq. (4), s⁻², non-singular at G = R, α = 0.

    Uses (R² + G² − 2RG cos α)/sin²α = R² + ((G − R cos α)/sin α)² and
    (G − R cos α)/sin α = (G − R)/sin α + R tan(α/2) = (G + R)/sin α − R cot(α/2).
    """
    alpha = jnp.asarray(alpha)
    c = jnp.cos(alpha)
    near_zero = c >= 0
    s = _safe_sin(alpha)
    half = 0.5 * alpha
    w_zero = (G - R) / s + R * jnp.tan(jnp.where(near_zero, half, 0.0))
    w_pi = (G + R) / s - R / jnp.tan(jnp.where(near_zero, 0.5, half))
    w = jnp.where(near_zero, w_zero, w_pi)
    return 0.5 * (R**2 + w**2) + a * c


def energy(
    alpha: Float[ArrayLike, "..."], alpha_dot: Float[ArrayLike, "..."], R: Float[ArrayLike, "..."], G: Float[ArrayLike, "..."], a: Float[ArrayLike, "..."]
) -> Float[Array, "..."]:
    """Energy integral E of eq. (4), s⁻²: α̇²/2 + (R² + G² − 2RG cos α)/(2 sin²α) + a cos α."""
    return 0.5 * jnp.asarray(alpha_dot) ** 2 + effective_potential(alpha, R, G, a)


def _rates(omega) -> Array:
    """ω as an array of shape (..., 3); a last axis of another length is an error (shapes are static)."""
    omega = jnp.asarray(omega)
    if omega.ndim == 0 or omega.shape[-1] != 3:
        raise ValueError(f"omega must have shape (..., 3) (ωx, ωy, ωz in rad/s), got shape {omega.shape}")
    return omega


def initial_rates(
    omega: Float[ArrayLike, "... 3"], phi0: Float[ArrayLike, "..."]
) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """(α̇0, ω⊥0), rad/s, from body rates ω = (ωx, ωy, ωz) (rad/s) and roll angle φ0 (rad).

    α̇ = ωy cos φ + ωz sin φ (the article), ω⊥ = −ωy sin φ + ωz cos φ (orthogonal to it).
    """
    omega = _rates(omega)
    phi0 = jnp.asarray(phi0)
    wy, wz = omega[..., 1], omega[..., 2]
    s, c = sincos(phi0)
    return wy * c + wz * s, -wy * s + wz * c


def motion_constants(
    omega: Float[ArrayLike, "... 3"],
    alpha0: Float[ArrayLike, "..."],
    phi0: Float[ArrayLike, "..."],
    satellite: Satellite,
    H: Float[ArrayLike, "..."],
    atmosphere: Atmosphere | None = None,
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Constants (R, G, a, E) of the reduced motion from the state at separation.

    The order every closed-form function takes them in (`closed_form.alpha_max(R, G, a, E)`).

    Args:
        omega: body angular velocity (ωx, ωy, ωz), rad/s, shape (..., 3).
        alpha0: initial angle of attack, rad.
        phi0: initial roll angle φ0, rad (e_V = (cos α, −sin α sin φ, sin α cos φ)).
        satellite: a `Satellite`.
        H: altitude, m.
        atmosphere: density model; default `USSA76()`.

    Returns:
        R = Jx ωx / Jn (rad/s), G = R cos α0 + ω⊥0 sin α0 (rad/s; docs/physics.md's corrected form of
        the article's misprint), a = m0 q(H) S l / Jn (s⁻²), and E of eq. (4) (s⁻²), computed
        without dividing by sin α0 as E = (α̇0² + ω⊥0² + R²)/2 + a cos α0.
    """
    atmosphere = USSA76() if atmosphere is None else atmosphere
    omega = _rates(omega)
    alpha0 = jnp.asarray(alpha0)
    a = satellite.restoring_coefficient(H, atmosphere)
    alpha_dot0, omega_perp0 = initial_rates(omega, phi0)
    R = satellite.Jx * omega[..., 0] / satellite.Jn
    G = R * jnp.cos(alpha0) + omega_perp0 * jnp.sin(alpha0)
    E = 0.5 * (alpha_dot0**2 + omega_perp0**2 + R**2) + a * jnp.cos(alpha0)
    return R, G, a, E
