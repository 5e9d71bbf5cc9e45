"""Earth constants (SI units), in one place.

``G0`` is *defined* as ``MU_EARTH / R_EARTH**2`` rather than the standard 9.80665 m/s²: with
``g(H) = MU_EARTH / (R_EARTH + H)**2`` the article's descent equation (2) is then exactly the
circular-orbit energy decay ``da/dt = -beta rho sqrt(mu r)`` (see docs/physics.md).
"""

__all__ = [
    "G0",
    "G0_STANDARD",
    "MIN_ORBIT_ALTITUDE",
    "MU_EARTH",
    "R_EARTH",
]

MU_EARTH = 3.986004418e14
"""Gravitational parameter of the Earth, m³/s² (WGS-84 / EGM96)."""

R_EARTH = 6378.137e3
"""Equatorial radius of the Earth, m (WGS-84)."""

G0 = MU_EARTH / R_EARTH**2
"""Surface gravity consistent with MU_EARTH and R_EARTH, m/s² (≈ 9.798)."""

G0_STANDARD = 9.80665
"""Standard gravity, m/s² — for reference only; the library uses G0."""

MIN_ORBIT_ALTITUDE = 100e3
"""Lowest altitude, m, that the studies, estimators and requirements accept (the Kármán line):
no satellite completes an orbit below it, so a smaller number is most likely an altitude in km."""
