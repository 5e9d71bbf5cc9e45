"""Random separation states: body rates ω, α0 and φ0, drawn only through explicit PRNG keys.

Every sampler is an equinox Module with ``sample(key, n)``; the same key gives the same draws.
Rates in rad/s, angles in rad. Distribution parameters are pytree leaves, so a sensitivity study
can differentiate a reparametrized Monte Carlo estimate with respect to σ.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray


def _positive(name, value):
    v = np.asarray(value) if not isinstance(value, jax.core.Tracer) else None
    if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
        raise ValueError(f"{name} must be finite and non-negative, got {value}")


class NormalRates(eqx.Module):
    """Independent normal rate components ω_i ~ N(0, σ_i²), rad/s (the article's sampler)."""

    sigma_x: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    sigma_y: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    sigma_z: Float[Array, ""] = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        for name in ("sigma_x", "sigma_y", "sigma_z"):
            _positive(f"NormalRates.{name}", getattr(self, name))

    @classmethod
    def article(cls, sigma: float) -> "NormalRates":
        """σ_y = σ_z = σ, σ_x = σ/3 (rad/s), as in the article's figures."""
        return cls(sigma / 3.0, sigma, sigma)

    def sample(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        scale = jnp.stack([self.sigma_x, self.sigma_y, self.sigma_z])
        return scale * jax.random.normal(key, (n, 3))

    def describe(self) -> dict:
        return {"law": "normal", "sigma_rad_s": [float(self.sigma_x), float(self.sigma_y), float(self.sigma_z)]}


class UniformRates(eqx.Module):
    """Independent uniform rate components ω_i ~ U(−w_i, w_i), rad/s."""

    half_width_x: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    half_width_y: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    half_width_z: Float[Array, ""] = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        for name in ("half_width_x", "half_width_y", "half_width_z"):
            _positive(f"UniformRates.{name}", getattr(self, name))

    def sample(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        w = jnp.stack([self.half_width_x, self.half_width_y, self.half_width_z])
        return w * jax.random.uniform(key, (n, 3), minval=-1.0, maxval=1.0)

    def describe(self) -> dict:
        return {"law": "uniform", "half_width_rad_s": [float(self.half_width_x), float(self.half_width_y), float(self.half_width_z)]}


class RayleighRates(eqx.Module):
    """Transverse rate magnitude ω_t ~ Rayleigh(σ_t) in a uniform direction; ωx ~ N(0, σ_x²), rad/s.

    (A Rayleigh magnitude with uniform direction is the same law as normal ωy, ωz of σ_t; this form
    states the magnitude explicitly, as in the planar analysis of docs/physics.md.)
    """

    sigma_transverse: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    sigma_x: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.0)

    def __check_init__(self):
        _positive("RayleighRates.sigma_transverse", self.sigma_transverse)
        _positive("RayleighRates.sigma_x", self.sigma_x)

    def sample(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        k_mag, k_dir, k_x = jax.random.split(key, 3)
        # Inverse CDF of Rayleigh: reparametrized, so d(sample)/dσ exists.
        u = jax.random.uniform(k_mag, (n,), minval=jnp.finfo(jnp.float64).tiny)
        magnitude = self.sigma_transverse * jnp.sqrt(-2.0 * jnp.log(u))
        theta = jax.random.uniform(k_dir, (n,), maxval=2 * jnp.pi)
        wx = self.sigma_x * jax.random.normal(k_x, (n,))
        return jnp.stack([wx, magnitude * jnp.cos(theta), magnitude * jnp.sin(theta)], axis=-1)

    def describe(self) -> dict:
        return {"law": "rayleigh", "sigma_transverse_rad_s": float(self.sigma_transverse), "sigma_x_rad_s": float(self.sigma_x)}


class SeparationStates(eqx.Module):
    """A batch of separation states: ω (n, 3) rad/s, α0 (n,) rad, φ0 (n,) rad."""

    omega: Float[Array, "n 3"]
    alpha0: Float[Array, " n"]
    phi0: Float[Array, " n"]


class SeparationSampler(eqx.Module):
    """Rates from ``rates``; α0 fixed (a float) or uniform in ``alpha0_range``; φ0 ~ U(0, 2π).

    Attributes:
        rates: a rate sampler (`NormalRates`, `UniformRates`, `RayleighRates`).
        alpha0: fixed initial angle of attack, rad (used when alpha0_range is None).
        alpha0_range: (lo, hi) in rad for a uniform random α0, or None.
    """

    rates: eqx.Module
    alpha0: float = eqx.field(static=True, default=float(np.deg2rad(1.0)))
    alpha0_range: tuple[float, float] | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        lo, hi = self.alpha0_range if self.alpha0_range is not None else (self.alpha0, self.alpha0)
        if not (0 <= lo <= hi <= np.pi):
            raise ValueError(f"initial angle of attack must lie in [0, π], got {self.alpha0_range or self.alpha0}")

    def sample(self, key: PRNGKeyArray, n: int) -> SeparationStates:
        if n <= 0:
            raise ValueError(f"number of samples must be positive, got {n}")
        k_rates, k_alpha, k_phi = jax.random.split(key, 3)
        omega = self.rates.sample(k_rates, n)
        if self.alpha0_range is None:
            alpha0 = jnp.full((n,), self.alpha0)
        else:
            alpha0 = jax.random.uniform(k_alpha, (n,), minval=self.alpha0_range[0], maxval=self.alpha0_range[1])
        phi0 = jax.random.uniform(k_phi, (n,), maxval=2 * jnp.pi)
        return SeparationStates(omega, alpha0, phi0)

    def describe(self) -> dict:
        return {
            "rates": self.rates.describe(),
            "alpha0_rad": None if self.alpha0_range is not None else self.alpha0,
            "alpha0_range_rad": list(self.alpha0_range) if self.alpha0_range is not None else None,
            "phi0": "uniform [0, 2π)",
        }
