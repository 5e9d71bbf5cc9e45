"""Ready-made satellites. Their numbers are documented assumptions, not flight data."""

from jaxtyping import ArrayLike

from . import geometry
from .geometry import Geometry
from .satellite import Satellite

__all__ = [
    "samsat_qb50_geometry",
    "samsat_qb50_like",
    "shuttlecock_3u",
    "shuttlecock_3u_geometry",
]


def samsat_qb50_like() -> Satellite:
    """A SamSat-QB50-like CubeSat: a 2U that deploys to a 3U shape for aerodynamic stability.

    The article gives no numbers for SamSat-QB50; these are **assumptions**, plausible for the
    deployed configuration: a homogeneous box 0.1 × 0.1 × 0.34 m of 2.0 kg (Jx = 3.33e-3 kg m²,
    Jn = 2.09e-2 kg m²), centre of mass 0.034 m ahead of the geometric centre (static stability
    margin Δ/l = 0.1, m0 = −0.2), S = 0.01 m², l = 0.34 m, and the degree-6 fit of eq. (3) to the
    absolutely inelastic roll-averaged β(α) (β(0) ≈ 0.01 m²/kg, β(90°) ≈ 0.043 m²/kg).
    """
    return Satellite.from_box(width=0.1, length=0.34, mass=2.0, cm_offset=0.034, degree=6)


def samsat_qb50_geometry() -> Geometry:
    """The panel geometry behind `samsat_qb50_like` (same assumed numbers): a homogeneous box
    0.1 × 0.1 × 0.34 m of 2.0 kg with the centre of mass 0.034 m ahead of its centre.
    ``Satellite.from_geometry(samsat_qb50_geometry(), num=721)`` reproduces `samsat_qb50_like`."""
    return geometry.box(length=0.34, width=0.1, mass=2.0, cm_offset=0.034)


def shuttlecock_3u_geometry(
    feather_length: ArrayLike = 0.2, feather_cant: ArrayLike = 0.35, cm_x: ArrayLike | None = None
) -> Geometry:
    """A 3U CubeSat with a four-feather shuttlecock stabilizer (assumed, not flight, numbers).

    Body 0.1 × 0.1 × 0.3405 m, 2.6 kg homogeneous; four feathers 0.1 m wide, ``feather_length``
    (m) long, canted ``feather_cant`` (rad, default ≈ 20°) from the axis, 0.05 kg each, hinged
    at the centre lines of the rear edges. Centre of mass computed from the components unless
    ``cm_x`` (m, body axes, origin at the box centre) is given.
    """
    return geometry.cubesat(
        units=3, mass=2.6, feather_count=4, feather_length=feather_length,
        feather_cant=feather_cant, feather_mass=0.05, cm_x=cm_x,
    )  # fmt: skip


def shuttlecock_3u(degree: int = 6) -> Satellite:
    """`Satellite.from_geometry` of `shuttlecock_3u_geometry()` (inelastic impact, shadowing on).

    With the default numbers: mass 2.8 kg, S = 0.01 m², l = 0.3405 m, centre of mass 0.019 m
    behind the box centre, centre of pressure 0.278 m behind it (static margin 0.76 l),
    m0 ≈ −5.7 (small-α slope), β(0) ≈ 0.027 m²/kg.
    """
    return Satellite.from_geometry(shuttlecock_3u_geometry(), degree=degree)
