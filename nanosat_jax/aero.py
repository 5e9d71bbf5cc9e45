"""Free-molecular aerodynamics of a box body with absolutely inelastic impact (PHYSICS.md).

Body a × a × L (width ``a``, length ``L`` along the longitudinal axis x); the flow direction in
body axes is e_V = (cos α, −sin α sin φ, sin α cos φ). With absolutely inelastic impact every wetted
face takes the momentum flux ρV² (n·e_V) A along the flow, so the force is pure drag on the
projected area S_p and the centre of pressure is the geometric centre.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def box_projected_area(
    alpha: Float[ArrayLike, "..."], phi: Float[ArrayLike, "..."], width, length
) -> Float[Array, "..."]:
    """Projected area S_p(α, φ) = a²|cos α| + a L sin α (|cos φ| + |sin φ|), m²."""
    alpha, phi = jnp.asarray(alpha), jnp.asarray(phi)
    return width**2 * jnp.abs(jnp.cos(alpha)) + width * length * jnp.abs(jnp.sin(alpha)) * (
        jnp.abs(jnp.cos(phi)) + jnp.abs(jnp.sin(phi))
    )


def box_mean_projected_area(alpha: Float[ArrayLike, "..."], width, length) -> Float[Array, "..."]:
    """Roll-averaged projected area ⟨S_p⟩_φ = a²|cos α| + (4/π) a L sin α, m²."""
    alpha = jnp.asarray(alpha)
    return width**2 * jnp.abs(jnp.cos(alpha)) + (4.0 / jnp.pi) * width * length * jnp.abs(
        jnp.sin(alpha)
    )


def box_ballistic_coefficient(alpha: Float[ArrayLike, "..."], width, length, mass) -> Float[Array, "..."]:
    """Roll-averaged ballistic coefficient β(α) = C_xa S / m = 2⟨S_p⟩/m, m²/kg (eq. 3's left side)."""
    return 2.0 * box_mean_projected_area(alpha, width, length) / mass


def box_restoring_moment(alpha: Float[ArrayLike, "..."], width, length, cm_offset) -> Float[Array, "..."]:
    """Roll-averaged moment coefficient m(α) = −(2Δ/l)(⟨S_p⟩/S) sin α, with S = a², l = L.

    ``cm_offset`` Δ (m) is how far the centre of mass lies ahead of the geometric centre (towards
    the flow); Δ > 0 is statically stable. Small-α slope: m0 = −2Δ/l.
    """
    alpha = jnp.asarray(alpha)
    return (
        -(2.0 * cm_offset / length)
        * box_mean_projected_area(alpha, width, length)
        / width**2
        * jnp.sin(alpha)
    )


def fit_cos_series(beta_fn, degree: int, num: int = 721) -> tuple[Float[Array, " n"], Float[Array, ""]]:
    """Least-squares fit β(α) ≈ Σ_{i≤degree} a_σi cos^i α on a uniform grid of α ∈ [0, π] (eq. 3).

    Returns ``(coeffs, max_abs_error)`` with coeffs = (a_σ0, …, a_σn) in the units of β. The fit
    is a QR solve, so gradients flow from geometry inside ``beta_fn`` to the coefficients. A box's
    β(α) contains |sin α|, which a power series in cos α fits poorly near α = 0 and π: always look
    at the returned error (PHYSICS.md), or use the exact quadrature average instead.
    """
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    alpha = jnp.linspace(0.0, jnp.pi, num)
    values = jnp.asarray(beta_fn(alpha))
    # Chebyshev-like conditioning is unnecessary up to degree ~10 in float64; plain powers keep
    # the coefficients in the article's form.
    basis = jnp.cos(alpha)[:, None] ** jnp.arange(degree + 1)[None, :]
    q, r = jnp.linalg.qr(basis)
    coeffs = jax.scipy.linalg.solve_triangular(r, q.T @ values)
    return coeffs, jnp.max(jnp.abs(basis @ coeffs - values))
