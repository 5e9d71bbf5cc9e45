"""Atmospheric density models rho(H), kg/m³, for geometric altitude H in metres.

Every model is an immutable ``equinox.Module`` whose ``density`` is pure ``jax.numpy``: it
broadcasts over any shape of H and works under ``jit``, ``vmap`` and ``grad``. Tabulated
profiles are interpolated in log rho with piecewise cubic Hermite polynomials, so rho and
d(rho)/dH are continuous (gradients exist everywhere in range). An altitude outside a model's
range, or NaN, raises ``ValueError`` for concrete H and gives NaN under tracing (which the
studies refuse) — never a silent extrapolation.

* ``USSA76``: US Standard Atmosphere 1976 as the piecewise-exponential table of Curtis,
  *Orbital Mechanics for Engineering Students* (M-function ``atmosphere.m``), 0-1000 km.
* ``NRLMSIS``: NRLMSIS 2.1 through ``pymsis`` at explicit F10.7, F10.7a and Ap, tabulated once
  at construction.
"""

import abc
import datetime
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _checks

if TYPE_CHECKING:
    from pathlib import Path

    from .space_weather import SpaceWeather

__all__ = [
    "AP_RANGE",
    "Atmosphere",
    "F107_RANGE",
    "H_MAX_MSIS",
    "NRLMSIS",
    "USSA76",
    "USSA76_SMOOTH_MAX_DEVIATION",
]


class Atmosphere(eqx.Module):
    """Common interface: density rho(H) in kg/m³ for altitude H in m, within [h_min, h_max]."""

    h_min: eqx.AbstractVar[float]
    h_max: eqx.AbstractVar[float]

    @abc.abstractmethod
    def _density(self, H: Float[Array, "..."]) -> Float[Array, "..."]:
        """Density, kg/m³, for H (m) already checked to be in range."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """JSON-serialisable provenance: model name and all its inputs."""

    def density(self, H: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Mass density rho(H), kg/m³, for altitude H in m (any shape)."""
        H = _checked_altitude(type(self).__name__, H, self.h_min, self.h_max)
        if isinstance(H, jax.core.Tracer):
            return self._density(H)
        # Concrete H (checked above): one compiled call, not an eager dispatch per operation.
        return _compiled_density(self, H)

    def scale_height(self, H: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Local density scale height -rho / (d rho/dH), m, for altitude H in m (any shape)."""
        H = _checked_altitude(type(self).__name__, H, self.h_min, self.h_max)
        if isinstance(H, jax.core.Tracer):
            return _scale_height(self, H)
        return _compiled_scale_height(self, H)


@eqx.filter_jit
def _compiled_density(atmosphere: Atmosphere, H: Float[Array, "..."]) -> Float[Array, "..."]:
    return atmosphere._density(H)


def _scale_height(atmosphere: Atmosphere, H: Float[Array, "..."]) -> Float[Array, "..."]:
    # The density is elementwise in H, so a JVP with unit tangents is the elementwise derivative.
    rho, drho_dH = jax.jvp(atmosphere._density, (H,), (jnp.ones_like(H),))
    return -rho / drho_dH


_compiled_scale_height = eqx.filter_jit(_scale_height)


def _checked_altitude(model: str, H: Float[ArrayLike, "..."], h_min: float, h_max: float):
    """H as a float array: a ValueError if a concrete element is outside [h_min, h_max] or NaN.

    Under tracing an element outside the range becomes NaN (so the density and everything built
    on it is NaN there, which the studies refuse with an error naming the block). Not a runtime
    error: a host callback would keep XLA from caching the compiled program (the persistent
    compilation cache skips executables that contain one).
    """
    H = jnp.asarray(H, dtype=float)
    message = f"{model}: altitude H must lie in [{h_min:g}, {h_max:g}] m (and not be NaN)"
    # Written as "not inside" so that NaN counts as out of range.
    outside = ~((H >= h_min) & (H <= h_max))
    # Under a jit trace even a constant H gives a traced ``outside`` (omnistaging): test that.
    if isinstance(outside, jax.core.Tracer):
        # Added, not selected: the derivative is NaN there too (a select would give it 0).
        return H + jnp.where(outside, jnp.nan, 0.0)
    if np.any(np.asarray(outside)):
        raise ValueError(f"{message}; got H = {np.asarray(H)[np.asarray(outside)]} m")
    return H


def _hermite(
    x: Float[Array, "..."],
    knots: Float[ArrayLike, " n"],
    values: Float[ArrayLike, " n"],
    slopes: Float[ArrayLike, " n"],
) -> Float[Array, "..."]:
    """Piecewise cubic Hermite interpolant with given nodal values and slopes, evaluated at x."""
    knots, values, slopes = (jnp.asarray(a) for a in (knots, values, slopes))
    i = jnp.clip(jnp.searchsorted(knots, x, side="right") - 1, 0, knots.shape[0] - 2)
    dx = knots[i + 1] - knots[i]
    t = (x - knots[i]) / dx
    m0, m1 = slopes[i], slopes[i + 1]
    secant = (values[i + 1] - values[i]) / dx
    # Offsets from values[i] in powers of t: the derivative then never differences the large
    # log-densities themselves, which keeps d/dH accurate to rounding.
    return values[i] + dx * t * (m0 + t * ((3 * secant - 2 * m0 - m1) + t * (m0 + m1 - 2 * secant)))

# --- US Standard Atmosphere 1976, piecewise exponential ---------------------------------------
# Curtis, "Orbital Mechanics for Engineering Students", M-function atmosphere.m: base altitudes
# (km), USSA76 densities at the bases (kg/m³) and the scale height (km) of each band
# [h_i, h_{i+1}); the last band (900 km) also serves H = 1000 km. Transcribed from the public
# MATLAB copy github.com/jeremy-penn/Orbital_Mechanics/blob/13faa53194fb8d12f5c57dffb632cbd767c890d0/atmosphere.m
_USSA76_BASE_KM = np.array(
    [0, 25, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120, 130, 140,
     150, 180, 200, 250, 300, 350, 400, 450, 500, 600, 700, 800, 900, 1000],
    dtype=float,
)  # fmt: skip
_USSA76_RHO = np.array(
    [1.225, 4.008e-2, 1.841e-2, 3.996e-3, 1.027e-3, 3.097e-4, 8.283e-5,
     1.846e-5, 3.416e-6, 5.606e-7, 9.708e-8, 2.222e-8, 8.152e-9, 3.831e-9,
     2.076e-9, 5.194e-10, 2.541e-10, 6.073e-11, 1.916e-11, 7.014e-12, 2.803e-12,
     1.184e-12, 5.215e-13, 1.137e-13, 3.070e-14, 1.136e-14, 5.759e-15, 3.561e-15]
)  # fmt: skip
_USSA76_SCALE_KM = np.array(
    [7.310, 6.427, 6.546, 7.360, 8.342, 7.583, 6.661,
     5.927, 5.533, 5.703, 6.782, 9.973, 13.243, 16.322,
     21.652, 27.974, 34.934, 43.342, 49.755, 54.513, 58.019,
     60.980, 65.654, 76.377, 100.587, 147.203, 208.020]
)  # fmt: skip
_USSA76_BASE = 1e3 * _USSA76_BASE_KM
_USSA76_SCALE = 1e3 * _USSA76_SCALE_KM

_USSA76_SUBDIVISIONS = 4
"""Hermite intervals per table band in the smooth USSA76 profile."""

USSA76_SMOOTH_MAX_DEVIATION = 0.009
"""Bound on |rho_smooth / rho_exact - 1| over 0-1000 km (measured maximum 0.874 %, at 119 km)."""


def _ussa76_band(H):
    """Index of the table band [h_i, h_{i+1}) holding H; H = 1000 km uses the last band."""
    base = jnp.asarray(_USSA76_BASE)
    return jnp.clip(jnp.searchsorted(base, H, side="right") - 1, 0, _USSA76_SCALE.size - 1)


def _ussa76_exact(H):
    """Curtis's table law rho_i exp(-(H - h_i) / H_i), kg/m³, for H in m."""
    i = _ussa76_band(H)
    base, rho, scale = (jnp.asarray(a) for a in (_USSA76_BASE, _USSA76_RHO, _USSA76_SCALE))
    return rho[i] * jnp.exp(-(H - base[i]) / scale[i])


def _ussa76_smooth_knots():
    """Knots (m), log rho and d(log rho)/dH (1/m) of the smooth (C¹) USSA76 profile.

    Each band is cut into ``_USSA76_SUBDIVISIONS`` equal Hermite intervals. Interior knots carry
    the exact table law (value and slope -1/H_i); base knots carry the tabulated log rho_i and,
    since the table law's slope jumps there from -1/H_{i-1} to -1/H_i, the average of the two
    weighted by the adjacent interval lengths, which equalises the deviation on both sides.
    Only the intervals touching a base altitude differ from the table law.
    """
    k = np.arange(_USSA76_SUBDIVISIONS) / _USSA76_SUBDIVISIONS
    width = np.diff(_USSA76_BASE)
    knots = np.append((_USSA76_BASE[:-1, None] + k * width[:, None]).ravel(), _USSA76_BASE[-1])
    band = np.repeat(np.arange(width.size), _USSA76_SUBDIVISIONS)
    offset = knots[:-1] - _USSA76_BASE[band]
    log_rho = np.log(_USSA76_RHO[band]) - offset / _USSA76_SCALE[band]
    log_rho = np.append(log_rho, np.log(_USSA76_RHO[-1]))
    slopes = np.append(-1 / _USSA76_SCALE[band], -1 / _USSA76_SCALE[-1])
    below, above = -1 / _USSA76_SCALE[:-1], -1 / _USSA76_SCALE[1:]
    dl, dr = width[:-1] / _USSA76_SUBDIVISIONS, width[1:] / _USSA76_SUBDIVISIONS
    slopes[_USSA76_SUBDIVISIONS:-1:_USSA76_SUBDIVISIONS] = (below * dl + above * dr) / (dl + dr)
    return knots, log_rho, slopes


_USSA76_KNOTS, _USSA76_LOG_RHO, _USSA76_SLOPES = _ussa76_smooth_knots()


class USSA76(Atmosphere):
    """US Standard Atmosphere 1976, piecewise-exponential table of Curtis, 0-1000 km.

    ``smooth=False`` is the table law rho_i exp(-(H - h_i)/H_i) on each band [h_i, h_{i+1}):
    continuous to 0.015 %, but d(rho)/dH jumps at the 26 interior base altitudes.
    ``smooth=True`` (default) is a C¹ monotone cubic Hermite interpolant of log rho (see
    ``_ussa76_smooth_knots``): equal to the table at every base altitude and within 0.9 %
    (`USSA76_SMOOTH_MAX_DEVIATION`) of the table law everywhere (maximum 0.874 %, near 119 km
    where the scale height changes most).
    """

    smooth: bool = eqx.field(default=True, static=True)

    @property
    def h_min(self) -> float:
        """Lowest altitude of the table, m."""
        return float(_USSA76_BASE[0])

    @property
    def h_max(self) -> float:
        """Highest altitude of the table, m."""
        return float(_USSA76_BASE[-1])

    def _density(self, H):
        if not self.smooth:
            return _ussa76_exact(H)
        return jnp.exp(_hermite(H, _USSA76_KNOTS, _USSA76_LOG_RHO, _USSA76_SLOPES))

    def describe(self) -> dict:
        return {
            "model": "USSA76",
            "source": "US Standard Atmosphere 1976, piecewise-exponential table of Curtis, "
            "Orbital Mechanics for Engineering Students (atmosphere.m)",
            "smooth": self.smooth,
            "interpolation": (
                f"C1 cubic Hermite in log rho, {_USSA76_SUBDIVISIONS} intervals per band"
                if self.smooth
                else "exact piecewise exponential"
            ),
            "h_min_m": self.h_min,
            "h_max_m": self.h_max,
        }


# --- NRLMSIS 2.1 via pymsis -------------------------------------------------------------------
_MSIS_GRID_STEP = 500.0
"""Largest altitude step of the NRLMSIS table, m: interpolation error then stays below the
single-precision noise of NRLMSIS itself (about 1e-6 relative)."""

_MSIS_GLOBAL_LATS = np.arange(-85.0, 90.0, 10.0)
"""Latitudes (deg) of the global average: centres of 10° bands."""

_MSIS_GLOBAL_LONS = np.arange(0.0, 360.0, 15.0)
"""Longitudes (deg) of the global average: at a fixed UT, 1-hour steps of local time."""


def _not_a_knot_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Nodal slopes of the not-a-knot cubic spline (C²) through (x, y), by the Thomas algorithm."""
    dx, secant = np.diff(x), np.diff(y) / np.diff(x)
    n = x.size
    lower, diag, upper, rhs = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    # Interior rows: continuity of the second derivative at x[1..n-2].
    lower[1:-1], diag[1:-1], upper[1:-1] = dx[1:], 2 * (dx[:-1] + dx[1:]), dx[:-1]
    rhs[1:-1] = 3 * (dx[1:] * secant[:-1] + dx[:-1] * secant[1:])
    # End rows: continuity of the third derivative at x[1] and x[n-2] (not-a-knot).
    d0, d1 = x[2] - x[0], x[-1] - x[-3]
    diag[0], upper[0] = dx[1], d0
    rhs[0] = ((dx[0] + 2 * d0) * dx[1] * secant[0] + dx[0] ** 2 * secant[1]) / d0
    lower[-1], diag[-1] = d1, dx[-2]
    rhs[-1] = (dx[-1] ** 2 * secant[-2] + (2 * d1 + dx[-1]) * dx[-2] * secant[-1]) / d1
    for i in range(1, n):
        w = lower[i] / diag[i - 1]
        diag[i] -= w * upper[i - 1]
        rhs[i] -= w * rhs[i - 1]
    slopes = np.empty(n)
    slopes[-1] = rhs[-1] / diag[-1]
    for i in range(n - 2, -1, -1):
        slopes[i] = (rhs[i] - upper[i] * slopes[i + 1]) / diag[i]
    return slopes


F107_RANGE = (50.0, 400.0)
"""Accepted F10.7 and F10.7a, sfu: the quietest observed days are ~63 sfu and the strongest daily
values of recent solar cycles ~370; NRLMSIS 2.1 was fitted within this span."""
AP_RANGE = (0.0, 400.0)
"""Accepted daily Ap (the scale ends at 400)."""
H_MAX_MSIS = 1000e3
"""Highest altitude of an NRLMSIS table, m (the model's upper limit, exospheric above)."""


class NRLMSIS(Atmosphere):
    """NRLMSIS 2.1 total mass density (``pymsis``) tabulated into a smooth profile, kg/m³.

    Space weather is explicit: ``f107`` (daily F10.7 of the previous day), ``f107a`` (81-day
    centred mean), both in sfu, and daily ``ap`` (used for all seven Ap slots; pymsis's default
    daily-Ap mode reads only the first), so pymsis never looks up or downloads space-weather
    files. ``date`` is UTC (ISO string, ``datetime`` or ``numpy.datetime64``).

    With ``lat``/``lon`` (geodetic deg) the profile is the one above that point. Without them
    (default) it is the global mean at ``date``: the area-weighted mean of rho over 18 latitude
    bands (centres -85..85°, weights cos lat = exact band areas) times 24 longitudes (every 15°,
    i.e. every hour of local time), a stand-in for the average seen along an orbit.

    The profile is computed once, at construction, on a grid of at most 0.5 km over
    [h_min, h_max] (m), then interpolated by a not-a-knot cubic spline (C²) in log rho. NRLMSIS
    runs in single precision: point profiles carry ~1e-6 relative noise (at most ~5e-6), which
    averaging reduces; the spline reproduces the global mean to better than 1e-6.

    ``NRLMSIS.from_space_weather(file, date)`` takes the indices of ``date`` from a CelesTrak
    space-weather file (`nanosat_jax.space_weather`); ``space_weather`` then records their source.
    """

    f107: float = eqx.field(static=True)
    f107a: float = eqx.field(static=True)
    ap: float = eqx.field(static=True)
    date: str = eqx.field(static=True)
    lat: float | None = eqx.field(static=True)
    lon: float | None = eqx.field(static=True)
    h_min: float = eqx.field(static=True)
    h_max: float = eqx.field(static=True)
    knots: Float[Array, " n"]
    log_rho: Float[Array, " n"]
    slopes: Float[Array, " n"]
    space_weather: tuple[tuple[str, str], ...] | None = eqx.field(static=True, default=None)

    def __init__(
        self,
        f107: float,
        f107a: float,
        ap: float,
        date: str | datetime.datetime | np.datetime64 = "2020-03-20T12:00:00",
        lat: float | None = None,
        lon: float | None = None,
        h_min: float = 80e3,
        h_max: float = 1000e3,
        space_weather: tuple[tuple[str, str], ...] | None = None,
    ):
        import pymsis  # only needed to build the table

        # Outside these NRLMSIS returns NaN density (F10.7 = 0, 1e6) or extrapolates unphysically.
        for name, value, (lo, hi) in (("f107", f107, F107_RANGE), ("f107a", f107a, F107_RANGE), ("ap", ap, AP_RANGE)):
            _checks.check_real(f"NRLMSIS: {name}", value, lo, hi, unit="sfu" if name != "ap" else "")
        if (lat is None) != (lon is None):
            raise ValueError("NRLMSIS: give both lat and lon, or neither (global mean)")
        if lat is not None:
            _checks.check_real("NRLMSIS: lat", lat, -90.0, 90.0, unit="deg")
            _checks.check_real("NRLMSIS: lon", lon, -360.0, 360.0, unit="deg")
        _checks.check_real("NRLMSIS: h_min", h_min, 0.0, H_MAX_MSIS, unit="m")
        _checks.check_real("NRLMSIS: h_max", h_max, 0.0, H_MAX_MSIS, unit="m")
        if not h_min < h_max:
            raise ValueError(f"NRLMSIS: need h_min < h_max; got [{h_min:g}, {h_max:g}] m")
        try:
            np.datetime64(date, "s")
        except (ValueError, TypeError):
            raise ValueError(f"NRLMSIS: date must be a UTC date (ISO string, datetime or datetime64), got {date!r}") from None
        self.f107, self.f107a, self.ap = float(f107), float(f107a), float(ap)
        when = np.datetime64(date, "s")
        self.date = str(when)
        self.lat = None if lat is None else float(lat)
        self.lon = None if lon is None else float(lon)
        self.h_min, self.h_max = float(h_min), float(h_max)
        self.space_weather = None if space_weather is None else tuple((str(k), str(v)) for k, v in space_weather)

        n = int(np.ceil((h_max - h_min) / _MSIS_GRID_STEP)) + 1
        # pymsis passes altitudes to NRLMSIS as float32 km: use the rounded values as knots so
        # each tabulated density sits exactly at its own knot.
        alts_km = (np.linspace(h_min, h_max, n) / 1e3).astype(np.float32).astype(float)
        lats = _MSIS_GLOBAL_LATS if lat is None else np.array([self.lat])
        lons = _MSIS_GLOBAL_LONS if lon is None else np.array([self.lon])
        out = pymsis.calculate(
            when, lons, lats, alts_km,
            f107s=[self.f107], f107as=[self.f107a], aps=[[self.ap] * 7], version=2.1,
        )  # fmt: skip
        rho = out[0, ..., pymsis.Variable.MASS_DENSITY].astype(float)  # (lon, lat, alt)
        weights = np.cos(np.radians(lats))
        # Mean of rho itself (drag is linear in rho), not of log rho.
        rho = np.einsum("ija,j->a", rho, weights) / (weights.sum() * lons.size)
        knots = 1e3 * alts_km
        self.knots = jnp.asarray(knots)
        self.log_rho = jnp.asarray(np.log(rho))
        self.slopes = jnp.asarray(_not_a_knot_slopes(knots, np.log(rho)))

    @classmethod
    def from_space_weather(
        cls,
        space_weather: "SpaceWeather | str | Path",
        date: str | datetime.datetime | np.datetime64,
        **kwargs: float | None,
    ) -> "NRLMSIS":
        """NRLMSIS at the indices of ``date`` (UTC day) in a space-weather file.

        ``space_weather``: a `space_weather.SpaceWeather` or the path of a CelesTrak-layout CSV.
        F10.7 is ``F10.7_OBS`` of the previous day, F10.7a ``F10.7_OBS_CENTER81`` and Ap
        ``AP_AVG`` of the day; ``date`` (with its time of day) also dates the profile. Other
        keywords (lat, lon, h_min, h_max) as for ``NRLMSIS``. ValueError for a date outside the
        file or a missing/flagged index.
        """
        from . import space_weather as sw

        weather = space_weather if isinstance(space_weather, sw.SpaceWeather) else sw.SpaceWeather.from_csv(space_weather)
        f107, f107a, ap = weather.indices(date)
        return cls(f107, f107a, ap, date, space_weather=sw.provenance(weather, date), **kwargs)

    def _density(self, H):
        return jnp.exp(_hermite(H, self.knots, self.log_rho, self.slopes))

    def describe(self) -> dict:
        import pymsis

        source = {} if self.space_weather is None else {"space_weather": dict(self.space_weather)}
        return {
            "model": "NRLMSIS 2.1",
            "package": f"pymsis {pymsis.__version__}",
            "f107_sfu": self.f107,
            "f107a_sfu": self.f107a,
            "ap": self.ap,
            "date_utc": self.date,
            "location": (
                "global mean: cos(lat)-weighted, lat -85..85 step 10 deg, lon 0..345 step 15 deg"
                if self.lat is None
                else {"lat_deg": self.lat, "lon_deg": self.lon}
            ),
            "interpolation": "not-a-knot cubic spline in log rho",
            "grid_step_m": float(np.max(np.diff(np.asarray(self.knots)))),
            "h_min_m": self.h_min,
            "h_max_m": self.h_max,
            **source,
        }
