"""The ballistic coefficient β(α) (m²/kg, α the angle of attack in rad) as one model object.

`CosSeries` is the article's eq. (3), β(α) = Σ a_σi cosⁱα, averaged over an oscillation by
eq. (6); `ExactBallistic` wraps any β(α) (e.g. `aero.ballistic_coefficient`), averaged by
quadrature. Every model gives β(α), its oscillation mean β̄ = ⟨β⟩, the swing mean ⟨β y⟩/⟨β⟩
with y = (cos α − x1)/A ∈ [0, 1] (the "drag" coupling of `descent`) and β of the body-frame flow
direction e_V (`full_model`, cos α = e_Vx).
"""

from __future__ import annotations

import abc
from math import comb
from typing import TYPE_CHECKING, Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _checks

if TYPE_CHECKING:
    from .closed_form import Oscillation
    from .satellite import Satellite

__all__ = ["BallisticModel", "CosSeries", "ExactBallistic", "ballistic_model", "check_model"]

_FlowDirection = tuple[Float[ArrayLike, "..."], Float[ArrayLike, "..."], Float[ArrayLike, "..."]] | Float[ArrayLike, "3 ..."]
"""A unit flow direction by components (e_Vx, e_Vy, e_Vz): three equal-shape values, or an array
whose leading axis of length 3 holds them."""


class BallisticModel(eqx.Module):
    """β(α), m²/kg, and its averages over an `closed_form.Oscillation` (abstract)."""

    @abc.abstractmethod
    def __call__(self, alpha: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """β(α), m²/kg, for the angle of attack α in rad (elementwise)."""

    @abc.abstractmethod
    def mean(self, osc: Oscillation) -> Float[Array, "..."]:
        """β̄ = ⟨β(α)⟩ over one period of the oscillation ``osc``, m²/kg."""

    @abc.abstractmethod
    def swing_means(self, osc: Oscillation) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        """(⟨β y⟩/⟨β⟩, ⟨y⟩) over one period, y = (cos α − x1)/A ∈ [0, 1] (dimensionless).

        Both from one set of moments: `descent` needs the weighted and the plain swing mean."""

    @abc.abstractmethod
    def of_flow(self, e_V: _FlowDirection) -> Float[Array, "..."]:
        """β (m²/kg) for the body-frame flow direction e_V = (e_Vx, e_Vy, e_Vz) (unit; three
        components of one shape, or an array of leading axis 3), cos α = e_Vx."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """JSON-serialisable record of the model, for provenance."""

    def swing_mean(self, osc: Oscillation) -> Float[Array, "..."]:
        """μ = ⟨β y⟩/⟨β⟩ ∈ [0, 1] over one period (the "drag" weight of `descent.mean_swing`)."""
        return self.swing_means(osc)[0]


def _as_coeffs(x):
    return jnp.asarray(x, jnp.float64)


class CosSeries(BallisticModel):
    """β(α) = Σ a_σi cosⁱα (eq. 3), coeffs = (a_σ0, …, a_σn) in m²/kg; β̄ by eq. (6).

    ``coeffs`` is an array leaf (gradients reach it), e.g. ``Satellite.ballistic_coeffs``.
    """

    coeffs: Float[Array, " n+1"] = eqx.field(converter=_as_coeffs)

    def __check_init__(self):
        if not _checks.is_concrete(self.coeffs):
            return  # traced: checked where it was made
        c = np.asarray(self.coeffs)
        if c.ndim != 1 or c.size == 0:
            raise ValueError(f"CosSeries: coeffs must be a non-empty 1-D array, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"CosSeries: coeffs must be finite, got {c}")

    def __call__(self, alpha: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        return jnp.polyval(self.coeffs[::-1], jnp.cos(jnp.asarray(alpha)))

    def mean(self, osc: Oscillation) -> Float[Array, "..."]:
        return osc.mean_ballistic_coefficient(self.coeffs)

    def swing_means(self, osc: Oscillation) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        c = self.coeffs
        n = c.shape[-1] - 1
        g = osc.mean_swing_powers(n + 1)
        # β(x1 + A y) = Σ_r b_r y^r with b_r = A^r Σ_i C(i, r) x1^(i−r) c_i; then ⟨β⟩ = Σ b_r ⟨y^r⟩
        # and ⟨β y⟩ = Σ b_r ⟨y^(r+1)⟩ (the offset-free moments ⟨y^j⟩, full precision at any
        # amplitude). Written as a few array ops (compiles small, also backwards).
        k = np.arange(n + 1)
        shift = np.array([[comb(i, r) if i >= r else 0 for i in k] for r in k], dtype=np.float64)
        x1p = jnp.stack([osc.x1**j for j in k], axis=-1)
        Ap = jnp.stack([osc.amp**j for j in k], axis=-1)
        b = Ap * jnp.einsum("ri,...ri->...r", shift * c, x1p[..., np.clip(k[None, :] - k[:, None], 0, n)])
        beta, beta_y = jnp.sum(b * g[..., :-1], axis=-1), jnp.sum(b * g[..., 1:], axis=-1)
        return beta_y / beta, g[..., 1]

    def of_flow(self, e_V: _FlowDirection) -> Float[Array, "..."]:
        return jnp.polyval(self.coeffs[::-1], e_V[0])

    def describe(self) -> dict:
        return {"model": "CosSeries", "beta": "eq. (6) on the cos-series", "coeffs": np.asarray(self.coeffs).tolist()}


def _as_kinks(kinks):
    from .closed_form.moments import check_kinks

    return check_kinks(kinks, "ExactBallistic: kinks")


class ExactBallistic(BallisticModel):
    """An exact β(α): ``fn`` maps α (rad, elementwise) to m²/kg; its averages are by quadrature.

    ``fn`` is a plain (non-array) leaf: `eqx.filter_jit` treats it as static (hashed by identity),
    and checkpoint stamps fingerprint its code and closure (`_io.fingerprint`), stable across runs.
    E.g. ``ExactBallistic(lambda alpha: aero.ballistic_coefficient(geo, alpha))``.

    ``kinks``: the angles (rad, static, each in (0, π)) where β(α) has a kink (a jump in dβ/dα),
    e.g. ``kinks=(math.pi / 2,)`` for a box (the end faces' |cos α|; `config` declares it). The
    quadrature (`closed_form.moments.mean_value`) converges exponentially only for a β smooth
    on the swing: an undeclared kink inside [α_min, α_max] costs accuracy, ~1e-5 relative in β̄
    for a box swinging through 90°. A declared one splits the rule there (~1e-12 again) for the
    swings that contain it; the others keep the unsplit rule, bitwise. A mesh's
    `aero.ballistic_coefficient` has kinks wherever a panel turns edge-on to the flow or a shadow
    begins: declare those you know (from the panel normals: α where n·e_V changes sign for every
    roll angle), or leave them out and accept the error where a swing crosses one.
    """

    fn: Callable[[Array], Array]
    kinks: tuple[float, ...] = eqx.field(static=True, default=(), converter=_as_kinks)

    def __check_init__(self):
        if not callable(self.fn):
            raise ValueError(f"ExactBallistic: fn must be a function of α (rad) returning m²/kg, got {self.fn!r}")

    def __call__(self, alpha: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        return self.fn(alpha)

    def mean(self, osc: Oscillation) -> Float[Array, "..."]:
        return osc.mean_value(self.fn, self.kinks)

    def swing_means(self, osc: Oscillation) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        beta_y, beta = osc.mean_swing_value(self.fn, self.kinks), osc.mean_value(self.fn, self.kinks)
        return beta_y / beta, osc.mean_swing_powers(1)[..., 1]

    def of_flow(self, e_V: _FlowDirection) -> Float[Array, "..."]:
        return self.fn(jnp.arctan2(jnp.hypot(e_V[1], e_V[2]), e_V[0]))

    def describe(self) -> dict:
        name = f"{getattr(self.fn, '__module__', '')}.{getattr(self.fn, '__qualname__', type(self.fn).__qualname__)}"
        out = {"model": "ExactBallistic", "beta": "exact quadrature of fn", "fn": name}
        return {**out, "kinks": list(self.kinks)} if self.kinks else out


def check_model(ballistic: object, where: str = "ballistic") -> BallisticModel | None:
    """``ballistic`` if it is a `BallisticModel` or None; else a ValueError naming ``where``
    (the package's one exception type for bad input, `_checks`)."""
    if ballistic is None or isinstance(ballistic, BallisticModel):
        return ballistic
    if callable(ballistic):
        hint = ": wrap an exact β(α) as ExactBallistic(fn)"
    elif np.ndim(ballistic) == 1:
        hint = ": wrap eq. (3)'s coefficients as CosSeries(coeffs)"
    else:
        hint = ""
    raise ValueError(f"{where} must be a BallisticModel (CosSeries(coeffs), ExactBallistic(fn)) or None, "
                    f"got {type(ballistic).__name__}{hint}")


def ballistic_model(satellite: Satellite, ballistic: BallisticModel | None = None, where: str = "ballistic") -> BallisticModel:
    """``ballistic``, or for None the satellite's eq. (3) series ``CosSeries(satellite.ballistic_coeffs)``."""
    ballistic = check_model(ballistic, where)
    return CosSeries(satellite.ballistic_coeffs) if ballistic is None else ballistic
