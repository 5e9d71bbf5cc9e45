"""The `Satellite` pytree: mass, inertia, aerodynamic reference data (SI units)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _checks, aero
from .atmosphere import Atmosphere
from .geometry import Geometry
from .orbit import dynamic_pressure

__all__ = [
    "Satellite",
]


def _as_float(x):
    return jnp.asarray(x, dtype=jnp.float64)


def _concrete(x) -> np.ndarray | None:
    """The value of ``x`` as numpy if it is known at trace time, else None (inside jit/grad)."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


class Satellite(eqx.Module):
    """A dynamically symmetric satellite in free-molecular flow (the article's model).

    Every field is a float64 array leaf, so ``jax.grad`` reaches all of them.

    Attributes:
        mass: mass m, kg.
        Jx: moment of inertia about the longitudinal axis x, kg m².
        Jn: transverse moment of inertia, kg m².
        S: reference area of the aerodynamic coefficients, m².
        l: reference length of the moment coefficient, m.
        m0: restoring-moment coefficient of m(α) ≈ m0 sin α (relative to q S l); m0 < 0 is
            statically stable.
        ballistic_coeffs: (a_σ0, …, a_σn) of eq. (3), β(α) = Σ a_σi cosⁱα, m²/kg.
    """

    mass: Float[Array, ""] = eqx.field(converter=_as_float)
    Jx: Float[Array, ""] = eqx.field(converter=_as_float)
    Jn: Float[Array, ""] = eqx.field(converter=_as_float)
    S: Float[Array, ""] = eqx.field(converter=_as_float)
    l: Float[Array, ""] = eqx.field(converter=_as_float)
    m0: Float[Array, ""] = eqx.field(converter=_as_float)
    ballistic_coeffs: Float[Array, " n"] = eqx.field(converter=_as_float)

    def __check_init__(self):
        # Checks run only on concrete values: inside jit/grad the fields are tracers and the
        # satellite was necessarily validated when the user built it.
        for name in ("mass", "Jx", "Jn", "S", "l", "m0"):
            value = _concrete(getattr(self, name))
            if value is None:
                continue
            if value.shape != ():
                raise ValueError(f"Satellite.{name} must be a scalar, got shape {value.shape}")
            if not np.isfinite(value):
                raise ValueError(f"Satellite.{name} must be finite, got {value}")
            if name != "m0" and value <= 0:
                raise ValueError(f"Satellite.{name} must be positive, got {value}")
        m0 = _concrete(self.m0)
        if m0 is not None and m0 >= 0:
            raise ValueError(
                f"Satellite.m0 must be negative (statically stable), got {m0}: the centre of "
                "mass must lie ahead of the centre of pressure"
            )
        Jx, Jn = _concrete(self.Jx), _concrete(self.Jn)
        if Jx is not None and Jn is not None and Jx > 2 * Jn:
            raise ValueError(
                f"Satellite.Jx = {Jx} exceeds 2 Jn = {2 * Jn}: impossible for a rigid body "
                "(triangle inequality of the principal moments)"
            )
        coeffs = _concrete(self.ballistic_coeffs)
        if coeffs is not None:
            if coeffs.ndim != 1 or coeffs.size == 0:
                raise ValueError(
                    f"Satellite.ballistic_coeffs must be a non-empty 1-D array, got shape {coeffs.shape}"
                )
            if not np.all(np.isfinite(coeffs)):
                raise ValueError(f"Satellite.ballistic_coeffs must be finite, got {coeffs}")

    def ballistic_coefficient(self, alpha: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """β(α) = Σ a_σi cosⁱα of eq. (3), m²/kg, for angle of attack α in rad."""
        c = jnp.cos(jnp.asarray(alpha))
        return jnp.polyval(self.ballistic_coeffs[::-1], c)

    def restoring_coefficient(self, H: Float[ArrayLike, "..."], atmosphere: Atmosphere) -> Float[Array, "..."]:
        """a(H) = m0 q(H) S l / Jn of eq. (1), s⁻² (negative when stable), at altitude H in m."""
        return self.m0 * dynamic_pressure(H, atmosphere) * self.S * self.l / self.Jn

    def describe(self) -> dict:
        """JSON-serialisable record of every field (SI units), for saved results."""
        return {
            name: np.asarray(getattr(self, name)).tolist()
            for name in ("mass", "Jx", "Jn", "S", "l", "m0", "ballistic_coeffs")
        }

    @classmethod
    def from_box(
        cls,
        width: float,
        length: float,
        mass: float,
        cm_offset: float,
        Jx: float | None = None,
        Jn: float | None = None,
        degree: int = 6,
    ) -> "Satellite":
        """A box body width × width × length (m) with absolutely inelastic impact (docs/physics.md).

        Args:
            width: side a of the square cross-section, m.
            length: length L along the longitudinal axis, m (also the reference length l).
            mass: mass, kg.
            cm_offset: distance Δ (m) of the centre of mass ahead of the geometric centre (the
                box's centre of pressure); the static stability margin is Δ/L, m0 = −2Δ/L.
            Jx, Jn: moments of inertia about the centre of mass, kg m²; default: a homogeneous
                box, Jx = m a²/6 and Jn = m (a² + L²)/12 (the offset is taken to come from a small
                internal mass shift that leaves the inertia unchanged).
            degree: degree n of the eq. (3) cos-power fit of the roll-averaged β(α).

        The reference area is S = a² (so C_xa(0) = 2).
        """
        for name, value in (("width", width), ("length", length), ("mass", mass)):
            _checks.check_real(f"Satellite.from_box: {name}", value, 0.0, lo_open=True)
        # Ahead of the centre of pressure (stable) and inside the body.
        _checks.check_real("Satellite.from_box: cm_offset", cm_offset, 0.0, length / 2, lo_open=True, hi_open=True,
                           unit="m (ahead of the centre, inside the body: < length/2)")
        for name, value in (("Jx", Jx), ("Jn", Jn)):
            if value is not None:
                _checks.check_real(f"Satellite.from_box: {name}", value, 0.0, lo_open=True, unit="kg m^2")
        _checks.check_count("Satellite.from_box: degree", degree, 1, 20)
        Jx = mass * width**2 / 6.0 if Jx is None else Jx
        Jn = mass * (width**2 + length**2) / 12.0 if Jn is None else Jn
        coeffs, _ = aero.fit_cos_series(
            lambda alpha: aero.box_ballistic_coefficient(alpha, width, length, mass), degree
        )
        return cls(
            mass=mass,
            Jx=Jx,
            Jn=Jn,
            S=width**2,
            l=length,
            m0=-2.0 * cm_offset / length,
            ballistic_coeffs=coeffs,
        )

    @classmethod
    def from_geometry(
        cls,
        geometry: Geometry,
        degree: int = 6,
        flow: aero.FlowModel | None = None,
        m0: str = "slope",
        Jx: float | None = None,
        Jn: float | None = None,
        num: int = 181,
    ) -> "Satellite":
        """A satellite consistent with a panel geometry (`nanosat_jax.geometry`), differentiable.

        Args:
            geometry: a `geometry.Geometry` (panels, mass, centre of mass, inertia, S, l).
            degree: degree of the eq. (3) fit of the φ-averaged β(α) (``num`` α points on [0, π]).
            flow: an `aero.FlowModel` (default: inelastic impact, hard shadowing).
            m0: "slope" — the small-α slope lim m(α)/sin α (as `from_box`: −2Δ/l for a box;
                it misses shadows that start at α = 0⁺, see `aero.restoring_slope`);
                "fit" — least squares m(α) ≈ m0 sin α over [0, π] (the article's fit).
            Jx, Jn: override the inertia; default Jx = I_xx and Jn = (I_yy + I_zz)/2 of the
                geometry's inertia tensor about the centre of mass (exact for a body with
                three- or more-fold roll symmetry).

        Fit errors, the centre of pressure and the margin: `aero.summarize(geometry, ...)`.
        An unstable geometry (m0 ≥ 0) raises, as `Satellite` does, when the values are concrete.
        """
        if m0 not in ("slope", "fit"):
            raise ValueError(f"m0 must be 'slope' or 'fit', got {m0!r}")
        flow = aero.FlowModel() if flow is None else flow
        summary = aero.summarize(geometry, degree, flow, num)
        inertia = geometry.inertia
        return cls(
            mass=geometry.mass,
            Jx=inertia[0, 0] if Jx is None else Jx,
            Jn=(inertia[1, 1] + inertia[2, 2]) / 2 if Jn is None else Jn,
            S=summary.S,
            l=summary.l,
            m0=summary.m0 if m0 == "slope" else summary.m0_fit,
            ballistic_coeffs=summary.ballistic_coeffs,
        )
