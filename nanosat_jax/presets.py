"""Ready-made satellites. Their numbers are documented assumptions, not flight data."""

from .satellite import Satellite


def samsat_qb50_like() -> Satellite:
    """A SamSat-QB50-like CubeSat: a 2U that deploys to a 3U shape for aerodynamic stability.

    The article gives no numbers for SamSat-QB50; these are **assumptions**, plausible for the
    deployed configuration: a homogeneous box 0.1 × 0.1 × 0.34 m of 2.0 kg (Jx = 3.33e-3 kg m²,
    Jn = 2.09e-2 kg m²), centre of mass 0.034 m ahead of the geometric centre (static stability
    margin Δ/l = 0.1, m0 = −0.2), S = 0.01 m², l = 0.34 m, and the degree-6 fit of eq. (3) to the
    absolutely inelastic roll-averaged β(α) (β(0) ≈ 0.01 m²/kg, β(90°) ≈ 0.043 m²/kg).
    """
    return Satellite.from_box(width=0.1, length=0.34, mass=2.0, cm_offset=0.034, degree=6)
