"""The closed form as functions of the motion constants (R, G, a, E): thin wrappers of `Oscillation`.

Arguments in the order of every closed-form function: R = Jx ωx/Jn (s⁻¹), G (s⁻¹), a (s⁻², < 0
restoring), E (s⁻², eq. 4) — the order `motion.motion_constants` returns them in.
"""

from __future__ import annotations

from jaxtyping import Array, ArrayLike, Float

from .oscillation import Oscillation, Scalar

__all__ = [
    "action_integral",
    "alpha_max",
    "cos_alpha",
    "mean_ballistic_coefficient",
    "mean_cos_powers",
    "period",
    "turning_points",
]


def turning_points(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> tuple[Array, Array, Array]:
    """Roots (x1, x2, x0) of the energy cubic: x1 = cos α_max, x2 = cos α_min, x0 ≤ −1."""
    o = Oscillation.from_constants(R, G, a, E)
    return o.x1, o.x2, o.x0


def alpha_max(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> Float[Array, "..."]:
    """α_max (rad); π where not stabilized (a ≥ 0, or α reaches 180°); NaN for NaN input."""
    return Oscillation.from_constants(R, G, a, E).alpha_max


def period(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> Float[Array, "..."]:
    """Period of α, T = 2K(k)/γ (s); inf where a ≥ 0."""
    return Oscillation.from_constants(R, G, a, E).period


def cos_alpha(R: Scalar, G: Scalar, a: Scalar, E: Scalar, t: Scalar, t0: Scalar = 0.0) -> Float[Array, "..."]:
    """cos α(t) of eq. (5), α = α_max at t = t0 (s)."""
    return Oscillation.from_constants(R, G, a, E).cos_alpha(t, t0)


def mean_cos_powers(R: Scalar, G: Scalar, a: Scalar, E: Scalar, n: int) -> Float[Array, "... n+1"]:
    """N_0…N_n = ⟨cos^i α⟩ (eq. 6), stacked on a trailing axis."""
    return Oscillation.from_constants(R, G, a, E).mean_cos_powers(n)


def mean_ballistic_coefficient(R: Scalar, G: Scalar, a: Scalar, E: Scalar, coeffs: Float[ArrayLike, "n+1"]) -> Float[Array, "..."]:
    """β̄ = Σ a_σi N_i (eq. 6); coeffs = (a_σ0, …, a_σn) of eq. (3), units of β (m²/kg)."""
    return Oscillation.from_constants(R, G, a, E).mean_ballistic_coefficient(coeffs)


def action_integral(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> Float[Array, "..."]:
    """Action J of eq. (7), the half-loop ∫α̇ dα (rad/s)."""
    return Oscillation.from_constants(R, G, a, E).action()
