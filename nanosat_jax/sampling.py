"""Random separation states: body rates ω, α0, φ0 and ψ0, drawn only through explicit PRNG keys.

Every sampler is an equinox Module with ``sample(key, n)``; the same key gives the same draws.
Rates in rad/s, angles in rad. Distribution parameters are pytree leaves, so a sensitivity study
can differentiate a reparametrized Monte Carlo estimate with respect to σ.

Frames. A deployer riding the orbit imparts rates relative to the orbital frame (e_R zenith, e_V
flight direction, e_N = e_R × e_V), which turns at the mean motion n about e_N; the absolute rate is
ω = ω_rel + n e_N. Samplers draw rates in ``frame`` ("orbital", the default, or "inertial"), and
`SeparationStates.relative_rates` gives ω_rel in either case: the closed form, whose flow direction
is fixed, uses ω_rel; the full model (`full_model`) integrates ω. ψ0 is the zenith azimuth about
the flow (see `rigid_body.initial_state`): it matters only to the full model.

Rate laws. `NormalRates`, `UniformRates` and `RayleighRates` are the concrete (final) subclasses of
`AbstractRates`, which says what a law must provide besides ``sample``: standardized,
parameter-free draws and the map from them to rates (``standard_draws``, ``from_standard``: the
reparametrization behind the pathwise gradients of `rate_noise.RateNoise`), and the conditional law
of the transverse magnitude given its direction (``conditional_transverse``,
``conditional_direction``) that the conditional Monte Carlo of `probability` integrates out, and
the σ of the planar analysis (``transverse_sigma``).
"""

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ._checks import is_concrete
from ._xla_cpu import materialize, normal
from .atmosphere import Atmosphere
from .closed_form import Oscillation
from .motion import initial_rates
from .orbit import orbital_rate
from .rigid_body import absolute_rates, initial_state, relative_rates
from .satellite import Satellite

__all__ = [
    "AbstractRates",
    "ConditionalCDF",
    "FRAMES",
    "NormalRates",
    "RayleighRates",
    "SeparationSampler",
    "SeparationStates",
    "UniformRates",
]


def _positive(name, value):
    v = np.asarray(value) if not isinstance(value, jax.core.Tracer) else None
    if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
        raise ValueError(f"{name} must be finite and non-negative, got {value}")


ConditionalCDF = Callable[[Float[ArrayLike, "..."]], Float[Array, "..."]]
"""r ↦ P(ω_t ≤ r | θ) per draw: the conditional law of the transverse magnitude ω_t (r in rad/s)."""


class AbstractRates(eqx.Module):
    """A law of the body rates ω (rad/s) at separation; the concrete laws are final subclasses.

    Besides ``sample`` and ``describe``, a law gives the conditional Monte Carlo estimators of
    `probability` what they integrate: parameter-free standardized draws e (``standard_draws``),
    the rates they stand for under the law's current parameters (``from_standard``: reparametrized,
    so gradients with respect to the parameters are pathwise), and, writing the transverse rate as
    (ωy, ωz) = ω_t (cos θ, sin θ), the conditional law of ω_t given θ for each draw
    (``conditional_transverse``, ``conditional_direction``). ``sample`` draws by its own scheme
    (its keys' draws are kept as they were); ``from_standard(standard_draws(key, n))`` has the same
    law, not the same draws.
    """

    @abc.abstractmethod
    def sample(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        """n rate vectors (n, 3), rad/s."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """The law and its parameters, as plain JSON values."""

    @abc.abstractmethod
    def standard_draws(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        """n standardized draws (n, 3), independent of every parameter of the law."""

    @abc.abstractmethod
    def from_standard(self, e: Float[Array, "n 3"]) -> Float[Array, "n 3"]:
        """The body rates (n, 3), rad/s, of the standardized draws ``e`` under this law's parameters."""

    @abc.abstractmethod
    def conditional_transverse(
        self, e: Float[Array, "n 3"]
    ) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """(ωx (rad/s), cos θ, sin θ, r ↦ P(ω_t ≤ r | θ)) of the standardized draws ``e``."""

    @abc.abstractmethod
    def conditional_direction(self, e: Float[Array, "n 3"]) -> tuple[Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """(ωx (rad/s), θ (rad), r ↦ P(ω_t ≤ r | θ)) of the standardized draws ``e``."""

    @abc.abstractmethod
    def transverse_sigma(self) -> Float[Array, ""]:
        """σ (rad/s) of the transverse components ωy, ωz for the planar Rayleigh analysis; a
        ``TypeError`` for a law whose transverse magnitude is not Rayleigh."""


def _transverse_direction(w):
    """(ω_t² > 0, 1/ω_t (0 where ω_t = 0), cos θ, sin θ) of the rates ``w`` (n, 3).

    The direction θ of (ωy, ωz) enters only through cos θ and sin θ, formed as ωy/ω_t, ωz/ω_t (no
    arctan2, cos, sin: cheaper, and so are their derivatives); θ = 0 where ω_t = 0."""
    r2 = w[:, 1] ** 2 + w[:, 2] ** 2
    ok = r2 > 0
    inv_r = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, r2, 1.0)), 0.0)
    return ok, inv_r, jnp.where(ok, w[:, 1] * inv_r, 1.0), w[:, 2] * inv_r


def _arctan2_direction(law, e):
    """(ωx, θ = arctan2(sin θ, cos θ), cdf) from ``law.conditional_transverse(e)``."""
    wx, c, s, cdf = law.conditional_transverse(e)
    return wx, jnp.arctan2(s, c), cdf


def _planar_only(law) -> TypeError:
    return TypeError(f"the planar path needs normal or Rayleigh transverse rates, got {type(law).__name__}")


class NormalRates(AbstractRates):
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
        return scale * normal(key, (n, 3))

    def describe(self) -> dict:
        return {"law": "normal", "sigma_rad_s": [float(self.sigma_x), float(self.sigma_y), float(self.sigma_z)]}

    def standard_draws(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        """e ~ N(0, 1) (n, 3): the same draws as ``sample`` of the same key, before scaling."""
        return normal(key, (n, 3))

    def from_standard(self, e: Float[Array, "n 3"]) -> Float[Array, "n 3"]:
        """ω = σ e (rad/s)."""
        return e * jnp.stack([self.sigma_x, self.sigma_y, self.sigma_z])

    def conditional_transverse(
        self, e: Float[Array, "n 3"]
    ) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """Given θ, ω_t is Rayleigh with σ_θ⁻² = cos²θ/σy² + sin²θ/σz² (any σy, σz): the 2-D normal
        density along the ray, ∝ r exp(−r²/(2σ_θ²)). In the standard draws e that scale is
        1/(2σ_θ²) = (e_y² + e_z²)/(2ω_t²)."""
        w = self.from_standard(e)
        ok, inv_r, c, s = _transverse_direction(w)
        k = jnp.where(ok, (0.5 * (e[:, 1] ** 2 + e[:, 2] ** 2)) * (inv_r * inv_r), jnp.inf)
        return w[:, 0], c, s, lambda r: -jnp.expm1(-k * (r * r))

    def conditional_direction(self, e: Float[Array, "n 3"]) -> tuple[Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """(ωx (rad/s), θ = arctan2(ωz, ωy) (rad, in (−π, π]), r ↦ P(ω_t ≤ r | θ)) of ``e``."""
        return _arctan2_direction(self, e)

    def transverse_sigma(self) -> Float[Array, ""]:
        """σy, which must equal σz (an isotropic transverse law: the planar analysis is Rayleigh);
        the check runs on concrete values only."""
        if is_concrete((self.sigma_y, self.sigma_z)) and np.any(np.asarray(self.sigma_y) != np.asarray(self.sigma_z)):
            raise ValueError(
                "NormalRates.sigma_y and NormalRates.sigma_z must be equal for the planar path (an isotropic "
                f"transverse law), got sigma_y={self.sigma_y}, sigma_z={self.sigma_z}"
            )
        return self.sigma_y


class UniformRates(AbstractRates):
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

    def standard_draws(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        """e ~ U(−1, 1) (n, 3): the same draws as ``sample`` of the same key, before scaling."""
        return jax.random.uniform(key, (n, 3), minval=-1.0, maxval=1.0)

    def from_standard(self, e: Float[Array, "n 3"]) -> Float[Array, "n 3"]:
        """ω = w e (rad/s)."""
        return e * jnp.stack([self.half_width_x, self.half_width_y, self.half_width_z])

    def conditional_transverse(
        self, e: Float[Array, "n 3"]
    ) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """Uniform on a rectangle: given θ the radius has density ∝ r up to the edge r_max(θ), so
        P(ω_t ≤ r | θ) = min(r/r_max, 1)², with 1/r_max = max(|cos θ|/w_y, |sin θ|/w_z) =
        max(|e_y|, |e_z|)/ω_t."""
        w = self.from_standard(e)
        ok, inv_r, c, s = _transverse_direction(w)
        inv_rmax = jnp.where(ok, jnp.maximum(jnp.abs(e[:, 1]), jnp.abs(e[:, 2])) * inv_r, jnp.inf)
        return w[:, 0], c, s, lambda r: jnp.clip(r * inv_rmax, 0.0, 1.0) ** 2

    def conditional_direction(self, e: Float[Array, "n 3"]) -> tuple[Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """(ωx (rad/s), θ = arctan2(ωz, ωy) (rad, in (−π, π]), r ↦ P(ω_t ≤ r | θ)) of ``e``."""
        return _arctan2_direction(self, e)

    def transverse_sigma(self) -> Float[Array, ""]:
        """No σ: the transverse magnitude of a uniform law is not Rayleigh (``TypeError``)."""
        raise _planar_only(self)


class RayleighRates(AbstractRates):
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
        wx = self.sigma_x * normal(k_x, (n,))
        return jnp.stack([wx, magnitude * jnp.cos(theta), magnitude * jnp.sin(theta)], axis=-1)

    def describe(self) -> dict:
        return {"law": "rayleigh", "sigma_transverse_rad_s": float(self.sigma_transverse), "sigma_x_rad_s": float(self.sigma_x)}

    def standard_draws(self, key: PRNGKeyArray, n: int) -> Float[Array, "n 3"]:
        """(N(0, 1), U(0, 1), U(0, 1)) (n, 3): ωx, magnitude and direction (not the draws of
        ``sample``, which splits its key differently)."""
        kx, ku = jax.random.split(key)
        u = jax.random.uniform(ku, (n, 2), minval=jnp.finfo(jnp.float64).tiny)
        return jnp.concatenate([normal(kx, (n, 1)), u], axis=1)

    def from_standard(self, e: Float[Array, "n 3"]) -> Float[Array, "n 3"]:
        """ωx = σx e_x, ω_t = σ_t √(−2 ln e_1) (inverse CDF), θ = 2π e_2 (rad/s)."""
        mag = self.sigma_transverse * jnp.sqrt(-2.0 * jnp.log(e[:, 1]))
        th = 2 * jnp.pi * e[:, 2]
        return jnp.stack([self.sigma_x * e[:, 0], mag * jnp.cos(th), mag * jnp.sin(th)], axis=-1)

    def conditional_transverse(
        self, e: Float[Array, "n 3"]
    ) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """θ = 2π e_2 is drawn directly, and given θ, ω_t ~ Rayleigh(σ_t)."""
        th = 2 * jnp.pi * e[:, 2]
        k = 0.5 / self.sigma_transverse**2
        return self.sigma_x * e[:, 0], jnp.cos(th), jnp.sin(th), lambda r: -jnp.expm1(-k * (r * r))

    def conditional_direction(self, e: Float[Array, "n 3"]) -> tuple[Float[Array, " n"], Float[Array, " n"], ConditionalCDF]:
        """θ = 2π e_2 itself (in [0, 2π), not arctan2's (−π, π])."""
        wx, _, _, cdf = self.conditional_transverse(e)
        return wx, 2 * jnp.pi * e[:, 2], cdf

    def transverse_sigma(self) -> Float[Array, ""]:
        """σ_t."""
        return self.sigma_transverse


FRAMES = ("orbital", "inertial")
"""Frames the separation rates can be given in."""

_PSI_STREAM = 1000
"""fold_in tag of ψ0's key: a stream apart from the split(key, 3) of the other draws, so adding
ψ0 left the rates, α0 and φ0 of every key unchanged."""


class SeparationStates(eqx.Module):
    """A batch of separation states.

    Attributes:
        omega: body rates (n, 3), rad/s, relative to ``frame``.
        alpha0: initial angle of attack (n,), rad.
        phi0: roll angle (n,), rad: e_V = (cos α0, −sin α0 sin φ0, sin α0 cos φ0).
        psi0: zenith azimuth about the flow (n,), rad, or None (then only the closed form applies).
        frame: "orbital" (rates relative to the orbital frame) or "inertial".
    """

    omega: Float[Array, "n 3"]
    alpha0: Float[Array, " n"]
    phi0: Float[Array, " n"]
    psi0: Float[Array, " n"] | None = None
    frame: str = eqx.field(static=True, default="orbital")

    def __check_init__(self):
        if self.frame not in FRAMES:
            raise ValueError(f"SeparationStates.frame must be one of {FRAMES}, got {self.frame!r}")
        if np.ndim(self.omega) < 1 or np.shape(self.omega)[-1] != 3:
            raise ValueError(f"SeparationStates.omega must have shape (..., 3), got {np.shape(self.omega)}")

    def rigid_body_state(
        self, n: Float[ArrayLike, ""] = 0.0
    ) -> tuple[Float[Array, "n 3"], Float[Array, "n 3"], Float[Array, "n 3"]]:
        """(ω, e_V, e_R) in body axes with absolute rates ω (rad/s), for an orbital rate n (rad/s)."""
        if self.psi0 is None:
            raise ValueError("SeparationStates.psi0 is None: the full model needs the zenith azimuth ψ0")
        omega, e_V, e_R = jax.vmap(initial_state)(self.omega, self.alpha0, self.phi0, self.psi0)
        if self.frame == "orbital":
            omega = absolute_rates(omega, e_V, e_R, jnp.broadcast_to(n, self.alpha0.shape))
        return omega, e_V, e_R

    def relative_rates(self, n: Float[ArrayLike, ""] = 0.0) -> Float[Array, "n 3"]:
        """ω_rel = ω − n e_N (rad/s): the rates the closed form takes (= ω in the orbital frame)."""
        if self.frame == "orbital":
            return self.omega
        omega, e_V, e_R = self.rigid_body_state()
        return relative_rates(omega, e_V, e_R, jnp.broadcast_to(n, self.alpha0.shape))

    def oscillation(
        self,
        satellite: Satellite,
        H: Float[ArrayLike, ""],
        atmosphere: Atmosphere,
        *,
        a: Float[ArrayLike, "..."] | None = None,
    ) -> Oscillation:
        """The closed-form oscillation of every state at altitude H (m), built without forming E.

        The closed form fixes the flow direction, so it takes the rates relative to the orbital
        frame at n(H) (`relative_rates`); R = Jx ωx/Jn. ``a`` (s⁻²) replaces the satellite's
        restoring coefficient at H where the caller has it (e.g. the first height of a descent).
        """
        omega = self.relative_rates(orbital_rate(H))
        alpha_dot0, omega_perp0 = initial_rates(omega, self.phi0)
        R = satellite.Jx * omega[..., 0] / satellite.Jn
        a = satellite.restoring_coefficient(H, atmosphere) if a is None else a
        # Computed once: XLA:CPU would otherwise recompute the trigonometry of the rates in every
        # kernel of the closed form (3× the time of a study's block).
        inputs = materialize(*jnp.broadcast_arrays(self.alpha0, alpha_dot0, omega_perp0, R, a))
        return Oscillation.from_initial_state(*inputs)


class SeparationSampler(eqx.Module):
    """Rates from ``rates``; α0 fixed (a float) or uniform in ``alpha0_range``; φ0 ~ U(0, 2π).

    Attributes:
        rates: a rate law (an `AbstractRates`: `NormalRates`, `UniformRates`, `RayleighRates`).
        alpha0: fixed initial angle of attack, rad (used when alpha0_range is None).
        alpha0_range: (lo, hi) in rad for a uniform random α0, or None.
    """

    rates: eqx.Module
    alpha0: float = eqx.field(static=True, default=float(np.deg2rad(1.0)), converter=float)
    alpha0_range: tuple[float, float] | None = eqx.field(
        static=True, default=None, converter=lambda r: None if r is None else (float(r[0]), float(r[1]))
    )
    psi0: float | None = eqx.field(static=True, default=None, converter=lambda v: None if v is None else float(v))
    frame: str = eqx.field(static=True, default="orbital")

    def __check_init__(self):
        lo, hi = self.alpha0_range if self.alpha0_range is not None else (self.alpha0, self.alpha0)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi <= np.pi):
            field = "alpha0_range" if self.alpha0_range is not None else "alpha0"
            raise ValueError(f"SeparationSampler.{field} must lie in [0, π] rad (lo ≤ hi), got {getattr(self, field)}")
        if self.psi0 is not None and not np.isfinite(self.psi0):
            raise ValueError(f"SeparationSampler.psi0 must be finite (rad) or None (uniform), got {self.psi0}")
        if self.frame not in FRAMES:
            raise ValueError(f"SeparationSampler.frame must be one of {FRAMES}, got {self.frame!r}")

    def sample(self, key: PRNGKeyArray, n: int) -> SeparationStates:
        from . import _checks

        n = _checks.check_count("SeparationSampler.sample: n", n, 1)
        k_rates, k_alpha, k_phi = jax.random.split(key, 3)
        omega = self.rates.sample(k_rates, n)
        if self.alpha0_range is None:
            alpha0 = jnp.full((n,), self.alpha0)
        else:
            alpha0 = jax.random.uniform(k_alpha, (n,), minval=self.alpha0_range[0], maxval=self.alpha0_range[1])
        phi0 = jax.random.uniform(k_phi, (n,), maxval=2 * jnp.pi)
        if self.psi0 is None:
            psi0 = jax.random.uniform(jax.random.fold_in(key, _PSI_STREAM), (n,), maxval=2 * jnp.pi)
        else:
            psi0 = jnp.full((n,), self.psi0)
        return SeparationStates(omega, alpha0, phi0, psi0, self.frame)

    def describe(self) -> dict:
        return {
            "rates": self.rates.describe(),
            "alpha0_rad": None if self.alpha0_range is not None else self.alpha0,
            "alpha0_range_rad": list(self.alpha0_range) if self.alpha0_range is not None else None,
            "phi0": "uniform [0, 2π)",
            "psi0": "uniform [0, 2π)" if self.psi0 is None else self.psi0,
            "frame": self.frame,
        }
