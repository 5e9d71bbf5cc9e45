"""Standardized draws behind a separation sample, for the conditional Monte Carlo of `probability`.

A `RateNoise` holds parameter-free draws: the standardized rate draws of a rate law
(`sampling.AbstractRates.standard_draws`) and α0, φ0. Every rate-dependent quantity is rebuilt
from them by the law passed in (`AbstractRates.from_standard`, `conditional_transverse`,
`conditional_direction`), so one set of draws serves every value of the law's parameters (common
random numbers) and the gradients with respect to them are pathwise.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from .sampling import AbstractRates, ConditionalCDF, SeparationSampler, SeparationStates

__all__ = [
    "RateNoise",
]


def _law(rates) -> AbstractRates:
    if not isinstance(rates, AbstractRates):
        raise TypeError(f"no conditional law for rate sampler {type(rates).__name__}")
    return rates


class RateNoise(eqx.Module):
    """Standardized draws behind a separation sample, independent of every parameter.

    ``noise`` (n, 3): standard normal (normal law), (N(0,1), U(0,1), U(0,1)) for the Rayleigh law
    (ωx, magnitude, direction) or U(−1, 1) (uniform law); ``alpha0`` and ``phi0`` (n,) in rad.
    The rates are rebuilt from them by `omega` with the law's current parameters, so gradients
    with respect to σ are pathwise.
    """

    noise: Float[Array, "n 3"]
    alpha0: Float[Array, " n"]
    phi0: Float[Array, " n"]
    sin_alpha0: Float[Array, " n"]
    sin_half_alpha0: Float[Array, " n"]
    cos_phi0: Float[Array, " n"]
    sin_phi0: Float[Array, " n"]

    def __init__(self, noise, alpha0, phi0):
        """From the standardized ``noise`` (n, 3), α0 and φ0 (n,) (rad); sin α0, sin(α0/2), cos φ0
        and sin φ0 are derived here, once: they depend on no parameter, and inside a compiled
        gradient XLA would otherwise recompute each of them in every fused loop that reads them."""
        self.noise, self.alpha0, self.phi0 = (jnp.asarray(x, jnp.float64) for x in (noise, alpha0, phi0))
        self.sin_alpha0, self.sin_half_alpha0 = jnp.sin(self.alpha0), jnp.sin(0.5 * self.alpha0)
        self.cos_phi0, self.sin_phi0 = jnp.cos(self.phi0), jnp.sin(self.phi0)

    @classmethod
    def draw(cls, sampler: SeparationSampler, key: PRNGKeyArray, n: int) -> "RateNoise":
        """n draws for ``sampler`` (a `SeparationSampler` over an `AbstractRates` law)."""
        k_rates, k_alpha, k_phi = jax.random.split(key, 3)
        noise = _law(sampler.rates).standard_draws(k_rates, n)
        if sampler.alpha0_range is None:
            alpha0 = jnp.full((n,), sampler.alpha0)
        else:
            alpha0 = jax.random.uniform(k_alpha, (n,), minval=sampler.alpha0_range[0], maxval=sampler.alpha0_range[1])
        phi0 = jax.random.uniform(k_phi, (n,), maxval=2 * jnp.pi)
        return cls(noise, alpha0, phi0)

    def omega(self, rates: AbstractRates) -> Float[Array, "n 3"]:
        """Body rates (rad/s) of these draws under ``rates`` (same law as drawn)."""
        return _law(rates).from_standard(self.noise)

    def states(self, rates: AbstractRates) -> SeparationStates:
        """The full separation states (for plain Monte Carlo with the same draws)."""
        return SeparationStates(self.omega(rates), self.alpha0, self.phi0)

    def direction(self, rates: AbstractRates) -> tuple[Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """(ωx (rad/s), θ (rad), conditional CDF r ↦ P(ω_t ≤ r | θ)) of these draws."""
        return _law(rates).conditional_direction(self.noise)

    def transverse(
        self, rates: AbstractRates
    ) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """(ωx (rad/s), cos θ, sin θ, conditional CDF r ↦ P(ω_t ≤ r | θ)) of these draws
        (`AbstractRates.conditional_transverse`: θ enters only through cos θ and sin θ)."""
        return _law(rates).conditional_transverse(self.noise)
