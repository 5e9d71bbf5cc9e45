"""Circular-orbit kinematics as functions of altitude H (m): V(H), g(H), n(H), q(H)."""

import jax.numpy as jnp
from jaxtyping import ArrayLike, Array, Float

from .atmosphere import Atmosphere
from .constants import MU_EARTH, R_EARTH

__all__ = [
    "circular_velocity",
    "dynamic_pressure",
    "gravity",
    "orbital_rate",
]


def circular_velocity(H: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """Circular orbital speed V = sqrt(mu / (R_E + H)), m/s, for altitude H in m."""
    return jnp.sqrt(MU_EARTH / (R_EARTH + jnp.asarray(H)))


def gravity(H: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """Gravitational acceleration g = mu / (R_E + H)², m/s², for altitude H in m."""
    return MU_EARTH / (R_EARTH + jnp.asarray(H)) ** 2


def orbital_rate(H: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """Mean motion n = sqrt(mu / (R_E + H)³), rad/s, of a circular orbit at altitude H in m."""
    return jnp.sqrt(MU_EARTH / (R_EARTH + jnp.asarray(H)) ** 3)


def dynamic_pressure(H: Float[ArrayLike, "..."], atmosphere: Atmosphere) -> Float[Array, "..."]:
    """Dynamic pressure q = rho(H) V(H)² / 2, Pa, on a circular orbit at altitude H in m."""
    return 0.5 * atmosphere.density(H) * circular_velocity(H) ** 2
