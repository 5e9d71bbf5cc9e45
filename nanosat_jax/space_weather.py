"""Space weather for NRLMSIS: a CelesTrak space-weather file read by date, and solar activity as a
random input of the descent study.

**The file.** `SpaceWeather.from_csv` reads the CelesTrak ``SW-All.csv`` layout
(https://celestrak.org/SpaceData/; header ``DATE,BSRN,ND,KP1,…,KP8,KP_SUM,AP1,…,AP8,AP_AVG,CP,C9,
ISN,F10.7_OBS,F10.7_ADJ,F10.7_DATA_TYPE,F10.7_OBS_CENTER81,F10.7_OBS_LAST81,F10.7_ADJ_CENTER81,
F10.7_ADJ_LAST81``), one row per UTC day. Columns are found by name; only these are used:

* ``DATE`` (YYYY-MM-DD, consecutive days);
* ``F10.7_OBS`` — observed (not 1-AU adjusted) 10.7 cm flux, sfu: NRLMSIS takes the value of the
  *previous* day;
* ``F10.7_OBS_CENTER81`` — 81-day centred mean of the observed flux, sfu, of the day itself;
* ``AP_AVG`` — daily Ap of the day itself (NRLMSIS's daily-Ap mode; the 3-hourly ap are not used);
* ``F10.7_DATA_TYPE`` (optional) — OBS, INT (interpolated), PRD (predicted), PRM (monthly
  prediction): recorded, and predictions are left out of `SpaceWeather.history`.

This is pymsis's own convention (``pymsis.utils.get_f107_ap``). Empty fields are missing; values
outside the physical ranges F10.7 ∈ [50, 400] sfu (above 400: a radio burst) and Ap ∈ [0, 400]
are flagged too. Neither is ever used: asking for such a day raises ``ValueError`` naming the
column, the day and the value. Lines starting with ``#`` are comments. Nothing is downloaded:
users supply the file (the one in ``tests/data`` is a 184-day extract for the tests).

**One date.** `indices(sw, date)` → (F10.7, F10.7a, Ap), and
``NRLMSIS.from_space_weather(sw_or_path, date)`` the tabulated NRLMSIS profile at them (the file,
the day and the columns recorded in its ``describe()``).

**Random solar activity.** A `SolarActivity` law draws (F10.7, F10.7a, Ap) per sample through an
explicit PRNG key: `SolarActivity.lognormal` (F10.7a = F10.7, Ap fixed), `SolarActivity.from_history`
(days of a file resampled with replacement) or `SolarActivity.fixed`. `DensityTable` tabulates the
NRLMSIS profile once on a small tensor grid of nodes spanning the law's support, in the
coordinates

    s = ln F10.7a,   f = ln F10.7 (or one node of a fixed F10.7/F10.7a),   p = ln(Ap + 4)

(NRLMSIS's geomagnetic term is a function of Ap − 4), and interpolates log ρ between nodes by a
tensor product of not-a-knot cubic splines (C², pure ``jax.numpy``: differentiable in the indices
and vmappable). An axis the law does not vary has a single node, so a degenerate law reproduces
the fixed-index NRLMSIS profile exactly. The default spacing (``DEFAULT_STEPS``) keeps the density
within about 1e-3 (relative) of a direct pymsis call anywhere in the support (tests). `at` gives
the per-sample `SampledAtmosphere` that ``monte_carlo.descent_outputs`` accepts, and
``monte_carlo.descent_study(..., solar_activity=law)`` draws the indices in a PRNG stream apart
from the separation states' (`ACTIVITY_STREAM`), so a study without solar activity is unchanged.
"""

from __future__ import annotations

import abc
import csv
import dataclasses
import hashlib
import datetime
import itertools
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .atmosphere import NRLMSIS, Atmosphere, _hermite, _not_a_knot_slopes

__all__ = [
    "ACTIVITY_STREAM",
    "AP_RANGE",
    "DEFAULT_STEPS",
    "DensityTable",
    "F107_RANGE",
    "HistoryActivity",
    "LognormalActivity",
    "SampledAtmosphere",
    "SolarActivity",
    "SpaceWeather",
    "indices",
]

F107_RANGE = (50.0, 400.0)
"""Physical range of F10.7 and F10.7a, sfu (10⁻²² W m⁻² Hz⁻¹)."""

AP_RANGE = (0.0, 400.0)
"""Range of the daily Ap index (its definition caps it at 400)."""

_COLUMNS = {"date": "DATE", "f107": "F10.7_OBS", "f107a": "F10.7_OBS_CENTER81", "ap": "AP_AVG"}
_TYPE_COLUMN = "F10.7_DATA_TYPE"
_PREDICTED = ("PRD", "PRM")

ACTIVITY_STREAM = 0x5017A
"""fold_in tag of the solar-activity draws within a block's key: a stream apart from the
separation states', which therefore stay the same with or without solar activity."""

DEFAULT_STEPS = (0.2, 0.2, 0.6)
"""Largest node spacing of `DensityTable` in ln F10.7a, ln F10.7 and ln(Ap + 4)."""

_AP_SHIFT = 4.0
"""Ap offset of the table coordinate p = ln(Ap + 4), Ap − 4 being NRLMSIS's geomagnetic variable."""


def _check_range(field: str, value, lo: float, hi: float, unit: str = "") -> None:
    """ValueError naming ``field`` unless every value is finite and within [lo, hi]."""
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value, dtype=float)
    bad = ~((v >= lo) & (v <= hi))
    if np.any(bad):
        shown = v[bad].ravel()[0] if v.ndim else v
        raise ValueError(f"{field} = {shown:g} is outside [{lo:g}, {hi:g}]{unit}")


def _day(date) -> np.datetime64:
    """The UTC day (datetime64[D]) of an ISO string, ``datetime`` or ``numpy.datetime64``."""
    if isinstance(date, datetime.datetime):
        date = date.replace(tzinfo=None) if date.tzinfo is None else date.astimezone(datetime.timezone.utc).replace(tzinfo=None)
    return np.datetime64(date, "s").astype("datetime64[D]")


# ----------------------------------------------------------------------------- the file
@dataclasses.dataclass(frozen=True, eq=False)
class SpaceWeather:
    """Daily indices of a space-weather file (numpy arrays, one entry per consecutive UTC day).

    Attributes:
        path: the file read.
        dates: the days, ``datetime64[D]``.
        f107_obs: ``F10.7_OBS``, sfu (NaN where missing).
        f107_obs_center81: ``F10.7_OBS_CENTER81``, sfu (NaN where missing).
        ap_avg: ``AP_AVG``, daily Ap (NaN where missing).
        f107_type: ``F10.7_DATA_TYPE`` (OBS, INT, PRD, PRM; "" where the file has no such column).
    """

    path: str
    dates: np.ndarray
    f107_obs: np.ndarray
    f107_obs_center81: np.ndarray
    ap_avg: np.ndarray
    f107_type: np.ndarray

    @classmethod
    def from_csv(cls, path: str | Path) -> SpaceWeather:
        """Read a CelesTrak-layout CSV (module docstring); ValueError naming the line if malformed."""
        path = Path(path)
        with open(path, newline="") as f:
            lines = [(k, line) for k, line in enumerate(f, start=1) if line.strip() and not line.lstrip().startswith("#")]
        if not lines:
            raise ValueError(f"{path}: no header line (empty file)")
        rows = csv.reader(line for _, line in lines)
        header = [h.strip() for h in next(rows)]
        missing = [c for c in _COLUMNS.values() if c not in header]
        if missing:
            raise ValueError(f"{path} line {lines[0][0]}: missing columns {missing} (CelesTrak SW-All.csv layout)")
        col = {key: header.index(name) for key, name in _COLUMNS.items()}
        type_col = header.index(_TYPE_COLUMN) if _TYPE_COLUMN in header else None
        dates, values, types = [], {k: [] for k in ("f107", "f107a", "ap")}, []
        for (k, _), row in zip(lines[1:], rows):
            if len(row) != len(header):
                raise ValueError(f"{path} line {k}: {len(row)} fields, the header has {len(header)}")
            text = row[col["date"]].strip()
            try:
                dates.append(np.datetime64(text, "D"))
            except ValueError:
                raise ValueError(f"{path} line {k}: DATE = {text!r} is not a YYYY-MM-DD date") from None
            for key in values:
                field = row[col[key]].strip()
                try:
                    values[key].append(float(field) if field else math.nan)
                except ValueError:
                    raise ValueError(f"{path} line {k}: {_COLUMNS[key]} = {field!r} is not a number") from None
            types.append(row[type_col].strip() if type_col is not None else "")
        if len(dates) < 2:
            raise ValueError(f"{path}: needs at least 2 days of data, got {len(dates)}")
        dates = np.array(dates, dtype="datetime64[D]")
        step = np.diff(dates).astype(int)
        if np.any(step != 1):
            i = int(np.flatnonzero(step != 1)[0])
            raise ValueError(f"{path} line {lines[i + 2][0]}: DATE = {dates[i + 1]} does not follow {dates[i]} by one day")
        return cls(
            str(path), dates,
            np.array(values["f107"]), np.array(values["f107a"]), np.array(values["ap"]), np.array(types),
        )  # fmt: skip

    def _row(self, day: np.datetime64) -> int:
        return int((day - self.dates[0]).astype(int))

    def _checked(self, column: str, row: int) -> float:
        value = {"F10.7_OBS": self.f107_obs, "F10.7_OBS_CENTER81": self.f107_obs_center81, "AP_AVG": self.ap_avg}[column][row]
        lo, hi = AP_RANGE if column == "AP_AVG" else F107_RANGE
        if not lo <= value <= hi:
            what = "missing" if np.isnan(value) else f"{value:g}, outside [{lo:g}, {hi:g}]"
            raise ValueError(f"space weather {self.path}: {column} of {self.dates[row]} is {what} (flagged, not used)")
        return float(value)

    def indices(self, date: str | datetime.datetime | np.datetime64) -> tuple[float, float, float]:
        """(F10.7 of the previous day, F10.7a, Ap) in sfu, sfu, – for the UTC day of ``date``."""
        day = _day(date)
        first, last = self.dates[0] + 1, self.dates[-1]
        if not first <= day <= last:
            raise ValueError(
                f"space weather {self.path}: date {day} is outside [{first}, {last}] "
                "(the file's range; F10.7 is the previous day's)"
            )
        i = self._row(day)
        return self._checked("F10.7_OBS", i - 1), self._checked("F10.7_OBS_CENTER81", i), self._checked("AP_AVG", i)

    def history(
        self,
        start: str | datetime.datetime | np.datetime64 | None = None,
        end: str | datetime.datetime | np.datetime64 | None = None,
    ) -> dict[str, np.ndarray]:
        """Every day in [start, end] (default: the whole file) whose three indices are present, in
        range and not predicted (PRD/PRM): ``dates`` and the arrays ``f107``, ``f107a``, ``ap``."""
        f107 = np.concatenate([[np.nan], self.f107_obs[:-1]])
        predicted = np.isin(self.f107_type, _PREDICTED)
        ok = (
            (f107 >= F107_RANGE[0]) & (f107 <= F107_RANGE[1])
            & (self.f107_obs_center81 >= F107_RANGE[0]) & (self.f107_obs_center81 <= F107_RANGE[1])
            & (self.ap_avg >= AP_RANGE[0]) & (self.ap_avg <= AP_RANGE[1])
            & ~predicted & ~np.concatenate([[True], predicted[:-1]])
        )  # fmt: skip
        if start is not None:
            ok &= self.dates >= _day(start)
        if end is not None:
            ok &= self.dates <= _day(end)
        if not np.any(ok):
            raise ValueError(f"space weather {self.path}: no complete observed day in [{start}, {end}]")
        return {"dates": self.dates[ok], "f107": f107[ok], "f107a": self.f107_obs_center81[ok], "ap": self.ap_avg[ok]}

    def describe(self) -> dict:
        return {"file": self.path, "first_day": str(self.dates[0]), "last_day": str(self.dates[-1])}


def indices(sw: SpaceWeather | str | Path, date: str | datetime.datetime | np.datetime64) -> tuple[float, float, float]:
    """(F10.7, F10.7a, Ap) of ``date`` (UTC day) from a `SpaceWeather` or the path of its file.

    F10.7 is ``F10.7_OBS`` of the previous day, F10.7a ``F10.7_OBS_CENTER81`` and Ap ``AP_AVG``
    of the day (sfu, sfu, –). ValueError for a date outside the file or a missing/flagged value.
    """
    sw = sw if isinstance(sw, SpaceWeather) else SpaceWeather.from_csv(sw)
    return sw.indices(date)


def provenance(sw: SpaceWeather, date) -> tuple[tuple[str, str], ...]:
    """Where the indices of ``date`` come from, as (key, value) pairs (hashable, for a static field)."""
    day = _day(date)
    return (
        ("file", sw.path),
        ("day", str(day)),
        ("f107", f"F10.7_OBS of {day - 1}"),
        ("f107a", f"F10.7_OBS_CENTER81 of {day}"),
        ("ap", f"AP_AVG of {day}"),
        ("f107_data_type", str(sw.f107_type[sw._row(day) - 1])),
    )


# ------------------------------------------------------------------------- random laws
class SolarActivity(eqx.Module):
    """A law of the daily indices (F10.7, F10.7a, Ap), drawn through an explicit PRNG key."""

    @abc.abstractmethod
    def sample(self, key: PRNGKeyArray, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"]]:
        """n draws of (F10.7 sfu, F10.7a sfu, Ap); the same key gives the same draws."""

    @abc.abstractmethod
    def support(self) -> dict[str, tuple[float, float]]:
        """Bounds (concrete floats) of the draws' ``f107``, ``f107a`` (sfu), ``ratio`` F10.7/F10.7a and ``ap``."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """JSON-serialisable record of the law."""

    @staticmethod
    def lognormal(
        median_f107: float, sigma_log: float, ap: float = 15.0, f107_range: tuple[float, float] | None = None
    ) -> LognormalActivity:
        """F10.7 = F10.7a = median · exp(σ z), z standard normal truncated to ``f107_range``; Ap fixed."""
        return LognormalActivity(median_f107, sigma_log, ap, f107_range)

    @staticmethod
    def from_history(
        sw: SpaceWeather | str | Path,
        start: str | datetime.datetime | np.datetime64 | None = None,
        end: str | datetime.datetime | np.datetime64 | None = None,
    ) -> HistoryActivity:
        """Days of a file (`SpaceWeather.history` in [start, end]) drawn uniformly with replacement.

        Each sample keeps its day's indices for its whole descent. A descent of weeks averages
        the day-to-day variation out, so this law overstates the lifetime spread that comes from
        it; the spread between quiet and active windows (``start``/``end``) is the robust part.
        """
        sw = sw if isinstance(sw, SpaceWeather) else SpaceWeather.from_csv(sw)
        h = sw.history(start, end)
        source = f"{sw.path}: {h['dates'].size} observed days {h['dates'][0]}..{h['dates'][-1]}"
        return HistoryActivity(h["f107"], h["f107a"], h["ap"], source)

    @staticmethod
    def fixed(f107: float, f107a: float, ap: float) -> HistoryActivity:
        """Every sample at the same (F10.7, F10.7a, Ap): the degenerate law."""
        return HistoryActivity([f107], [f107a], [ap], "fixed")


class LognormalActivity(SolarActivity):
    """F10.7 = F10.7a = median_f107 · exp(sigma_log · z) with z ~ N(0, 1) truncated so that F10.7
    stays in ``f107_range`` (sfu; default median · exp(±4 σ) within [50, 400]); Ap fixed.

    The draws are reparametrized (``jax.random.truncated_normal``), so they are differentiable in
    ``median_f107`` and ``sigma_log``; ``sigma_log = 0`` is the fixed law F10.7 = F10.7a = median.
    """

    median_f107: Float[Array, ""] = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float64))
    sigma_log: Float[Array, ""] = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float64))
    ap: float = eqx.field(static=True)
    f107_range: tuple[float, float] = eqx.field(static=True)

    def __init__(
        self, median_f107: float, sigma_log: float, ap: float = 15.0, f107_range: tuple[float, float] | None = None
    ):
        _check_range("LognormalActivity.median_f107", median_f107, *F107_RANGE, " sfu")
        _check_range("LognormalActivity.sigma_log", sigma_log, 0.0, 2.0)
        _check_range("LognormalActivity.ap", ap, *AP_RANGE)
        median, sigma = float(median_f107), float(sigma_log)
        if f107_range is None:
            f107_range = (max(F107_RANGE[0], median * math.exp(-4 * sigma)), min(F107_RANGE[1], median * math.exp(4 * sigma)))
        lo, hi = (float(v) for v in f107_range)
        _check_range("LognormalActivity.f107_range[0]", lo, F107_RANGE[0], median, " sfu")
        _check_range("LognormalActivity.f107_range[1]", hi, median, F107_RANGE[1], " sfu")
        if sigma > 0 and lo == hi:
            raise ValueError(f"LognormalActivity.f107_range = ({lo:g}, {hi:g}) is empty for sigma_log = {sigma:g} > 0")
        self.median_f107, self.sigma_log = median_f107, sigma_log
        self.ap, self.f107_range = float(ap), (lo, hi)

    def sample(self, key: PRNGKeyArray, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"]]:
        spread = self.sigma_log > 0
        sigma = jnp.where(spread, self.sigma_log, 1.0)
        log_median = jnp.log(self.median_f107)
        lower = jnp.where(spread, (math.log(self.f107_range[0]) - log_median) / sigma, -1.0)
        upper = jnp.where(spread, (math.log(self.f107_range[1]) - log_median) / sigma, 1.0)
        z = jax.random.truncated_normal(key, lower, upper, (n,), jnp.float64)
        f107 = self.median_f107 * jnp.exp(jnp.where(spread, self.sigma_log, 0.0) * z)
        # Rounding of exp/log must not push a draw past the table built on f107_range.
        f107 = jnp.clip(f107, *self.f107_range)
        return f107, f107, jnp.full((n,), self.ap)

    def support(self) -> dict[str, tuple[float, float]]:
        return {"f107": self.f107_range, "f107a": self.f107_range, "ratio": (1.0, 1.0), "ap": (self.ap, self.ap)}

    def describe(self) -> dict:
        return {
            "law": "truncated lognormal F10.7 = F10.7a, fixed Ap",
            "median_f107_sfu": float(self.median_f107), "sigma_log": float(self.sigma_log),
            "f107_range_sfu": list(self.f107_range), "ap": self.ap,
        }  # fmt: skip


class HistoryActivity(SolarActivity):
    """Rows (F10.7, F10.7a, Ap) drawn uniformly with replacement (days of a file's history)."""

    f107: Float[Array, " m"] = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float64))
    f107a: Float[Array, " m"] = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float64))
    ap: Float[Array, " m"] = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float64))
    source: str = eqx.field(static=True, default="rows")

    def __check_init__(self):
        shapes = {np.shape(self.f107), np.shape(self.f107a), np.shape(self.ap)}
        if len(shapes) != 1 or np.ndim(self.f107) != 1 or np.size(self.f107) == 0:
            raise ValueError(f"HistoryActivity: f107, f107a, ap must be 1-D of one non-zero length, got shapes {shapes}")
        _check_range("HistoryActivity.f107", self.f107, *F107_RANGE, " sfu")
        _check_range("HistoryActivity.f107a", self.f107a, *F107_RANGE, " sfu")
        _check_range("HistoryActivity.ap", self.ap, *AP_RANGE)

    def sample(self, key: PRNGKeyArray, n: int) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"]]:
        i = jax.random.randint(key, (n,), 0, self.f107.shape[0])
        return self.f107[i], self.f107a[i], self.ap[i]

    def support(self) -> dict[str, tuple[float, float]]:
        f107, f107a, ap = (np.asarray(v) for v in (self.f107, self.f107a, self.ap))
        bounds = lambda v: (float(v.min()), float(v.max()))  # noqa: E731
        return {"f107": bounds(f107), "f107a": bounds(f107a), "ratio": bounds(f107 / f107a), "ap": bounds(ap)}

    def describe(self) -> dict:
        rows = np.stack([np.asarray(v) for v in (self.f107, self.f107a, self.ap)])
        out = {
            "law": "rows drawn uniformly with replacement", "source": self.source, "rows": int(self.f107.shape[0]),
            "rows_sha256": hashlib.sha256(np.ascontiguousarray(rows).tobytes()).hexdigest(),
        }  # fmt: skip
        if self.f107.shape[0] == 1:
            out.update(law="fixed", f107_sfu=float(self.f107[0]), f107a_sfu=float(self.f107a[0]), ap=float(self.ap[0]))
        return out


# ------------------------------------------------------------------- the density table
def _slope_matrix(x: np.ndarray) -> np.ndarray:
    """M with nodal slopes M @ y of the not-a-knot cubic spline through (x, y): for 3 nodes the
    parabola through them, for 2 the straight line."""
    n = x.size
    if n == 2:
        return np.array([[-1.0, 1.0], [-1.0, 1.0]]) / (x[1] - x[0])
    if n == 3:
        return np.stack([np.polyval(np.polyder(np.polyfit(x, e, 2)), x) for e in np.eye(n)], axis=1)
    return np.stack([_not_a_knot_slopes(x, e) for e in np.eye(n)], axis=1)


def _cardinal_weights(x: Float[Array, "..."], nodes: Float[Array, " k"], M: Float[Array, "k k"]) -> Float[Array, "... k"]:
    """Weights w(x) with spline(x) = w(x) · y for every y at the nodes (C¹ cubic Hermite form)."""
    k = nodes.shape[0]
    if k == 1:
        return jnp.ones(jnp.shape(x) + (1,))
    i = jnp.clip(jnp.searchsorted(nodes, x, side="right") - 1, 0, k - 2)
    dx = nodes[i + 1] - nodes[i]
    t = (x - nodes[i]) / dx
    h00, h01 = (1 + 2 * t) * (1 - t) ** 2, t**2 * (3 - 2 * t)
    h10, h11 = t * (1 - t) ** 2, t**2 * (t - 1)
    eye = jnp.eye(k)
    col = lambda v: v[..., None]  # noqa: E731
    return col(h00) * eye[i] + col(h01) * eye[i + 1] + col(dx) * (col(h10) * M[i] + col(h11) * M[i + 1])


def _axis_nodes(lo: float, hi: float, count: int | None, step: float, name: str) -> np.ndarray:
    """Node values on [lo, hi] (> 0), evenly spaced in the logarithm; [lo] when lo = hi."""
    width = math.log(hi / lo)
    if count is None:
        count = 1 if width <= 1e-12 else max(3, math.ceil(width / step) + 1)
    if count > 1 and width <= 1e-12:
        raise ValueError(f"DensityTable: the law does not vary {name}, but {count} nodes were asked for it")
    if count == 1 and width > 1e-12:
        raise ValueError(f"DensityTable: the law varies {name} over [{lo:g}, {hi:g}]: one node cannot hold it")
    return np.array([lo]) if count == 1 else np.geomspace(lo, hi, count)


class DensityTable(eqx.Module):
    """NRLMSIS log ρ(H) on a tensor grid of space-weather nodes, interpolated per sample.

    Built from a law (`SolarActivity.support`) and a template ``NRLMSIS`` whose date and location
    (global mean or lat/lon) every node keeps; its own indices are not used. Node profiles are
    ``NRLMSIS`` tables over [h_min, h_max] (m; 0.5 km knots), so every node lies in NRLMSIS's
    accepted ranges. Axes: s = ln F10.7a; f = ln F10.7, or, when the law fixes F10.7/F10.7a
    (e.g. the lognormal law, F10.7 = F10.7a), a single node of that ratio; p = ln(Ap + 4). Nodes per
    axis: one where the law does not vary it, else ``max(3, ⌈range/step⌉ + 1)`` with ``steps``
    (default `DEFAULT_STEPS`), or the counts ``nodes``. Construction costs one NRLMSIS global mean
    per node (about 0.2 s per 230 km of altitude on one core).
    """

    axes: tuple[Float[Array, " k"], Float[Array, " k"], Float[Array, " k"]]
    slope_matrices: tuple[Float[Array, "k k"], Float[Array, "k k"], Float[Array, "k k"]]
    knots: Float[Array, " h"]
    log_rho: Float[Array, "N h"]
    slopes: Float[Array, "N h"]
    ratio_axis: bool = eqx.field(static=True)
    node_values: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] = eqx.field(static=True)
    template: str = eqx.field(static=True)
    law: str = eqx.field(static=True)
    h_min: float = eqx.field(static=True)
    h_max: float = eqx.field(static=True)

    def __init__(
        self,
        law: SolarActivity,
        template: NRLMSIS,
        h_min: float | None = None,
        h_max: float | None = None,
        nodes: tuple[int, int, int] | None = None,
        steps: tuple[float, float, float] = DEFAULT_STEPS,
    ):
        if not isinstance(template, NRLMSIS):
            raise ValueError(f"DensityTable: the template must be an NRLMSIS atmosphere (date, location), got {type(template).__name__}")
        h_min = template.h_min if h_min is None else float(h_min)
        h_max = template.h_max if h_max is None else float(h_max)
        if not template.h_min <= h_min < h_max <= template.h_max:
            raise ValueError(f"DensityTable: [h_min, h_max] = [{h_min:g}, {h_max:g}] m must lie in the template's [{template.h_min:g}, {template.h_max:g}] m")
        if nodes is not None and (len(nodes) != 3 or any(int(k) < 1 for k in nodes)):
            raise ValueError(f"DensityTable: nodes must be 3 positive counts (F10.7a, F10.7, Ap), got {nodes}")
        count = (None, None, None) if nodes is None else tuple(int(k) for k in nodes)
        support = law.support()
        r_lo, r_hi = support["ratio"]
        self.ratio_axis = math.log(r_hi / r_lo) <= 1e-12
        # Physical node values; an axis of one node holds the law's own value (no exp(log x)).
        f107a_n = _axis_nodes(*support["f107a"], count[0], steps[0], "F10.7a")
        if self.ratio_axis:
            second = _axis_nodes(r_lo, r_lo, count[1], steps[1], "F10.7/F10.7a")
        else:
            second = _axis_nodes(*support["f107"], count[1], steps[1], "F10.7")
        ap_lo, ap_hi = support["ap"]
        ap_n = np.array([ap_lo]) if ap_lo == ap_hi and count[2] in (None, 1) else (
            _axis_nodes(ap_lo + _AP_SHIFT, ap_hi + _AP_SHIFT, count[2], steps[2], "Ap") - _AP_SHIFT
        )  # fmt: skip
        f107_of = (lambda a, r: a if r == 1.0 else a * r) if self.ratio_axis else (lambda a, f: f)
        profiles = [
            NRLMSIS(f107_of(a, x), a, p, template.date, template.lat, template.lon, h_min, h_max)
            for a, x, p in itertools.product(f107a_n, second, ap_n)
        ]
        coords = (np.log(f107a_n), np.log(second), np.log(ap_n + _AP_SHIFT))
        self.axes = tuple(jnp.asarray(c) for c in coords)
        self.slope_matrices = tuple(jnp.asarray(_slope_matrix(c) if c.size > 1 else np.ones((1, 1))) for c in coords)
        self.knots = profiles[0].knots
        self.log_rho = jnp.stack([p.log_rho for p in profiles])
        self.slopes = jnp.stack([p.slopes for p in profiles])
        self.node_values = (tuple(f107a_n.tolist()), tuple(second.tolist()), tuple(ap_n.tolist()))
        # Static fields must be hashable: the descriptions are kept as JSON text.
        described = template.describe()
        keys = ("model", "package", "date_utc", "location", "interpolation", "grid_step_m")
        self.template = json.dumps({k: described[k] for k in keys})
        self.law = json.dumps(law.describe())
        self.h_min, self.h_max = h_min, h_max

    def _coordinates(self, f107, f107a, ap):
        """Table coordinates (ln F10.7a, ln F10.7 or ln(F10.7/F10.7a), ln(Ap + 4))."""
        second = jnp.log(f107 / f107a) if self.ratio_axis else jnp.log(f107)
        return jnp.broadcast_arrays(jnp.log(f107a), second, jnp.log(ap + _AP_SHIFT))

    def weights(
        self, f107: Float[ArrayLike, "..."], f107a: Float[ArrayLike, "..."], ap: Float[ArrayLike, "..."]
    ) -> Float[Array, "... N"]:
        """Interpolation weights over the N nodes for indices F10.7 (sfu), F10.7a (sfu) and Ap (–)
        of any shapes that broadcast together (the weights have that shape, then N)."""
        coords = self._coordinates(*(jnp.asarray(v, jnp.float64) for v in (f107, f107a, ap)))
        w = [_cardinal_weights(c, ax, M) for c, ax, M in zip(coords, self.axes, self.slope_matrices)]
        full = w[0][..., :, None, None] * w[1][..., None, :, None] * w[2][..., None, None, :]
        return full.reshape(full.shape[:-3] + (-1,))

    def _check_indices(self, f107, f107a, ap):
        """The indices, or a ValueError if a concrete one lies outside the table's nodes (slack:
        rounding). Under tracing such indices become NaN (so is the density built on them, which
        the studies refuse); not a runtime check (`equinox.error_if`), whose host callback would
        keep every program using the table out of the persistent compilation cache."""
        coords = self._coordinates(f107, f107a, ap)
        outside = jnp.zeros(jnp.shape(coords[0]), bool)
        for c, ax in zip(coords, self.axes):
            slack = 1e-9 * (1.0 + jnp.abs(ax[-1]))
            outside = outside | ~((c >= ax[0] - slack) & (c <= ax[-1] + slack))
        (a, x, p) = self.node_values
        second = f"F10.7/F10.7a = {x[0]:g}" if self.ratio_axis else f"F10.7 in [{x[0]:g}, {x[-1]:g}] sfu"
        message = f"DensityTable: indices outside the table's F10.7a in [{a[0]:g}, {a[-1]:g}] sfu, {second}, Ap in [{p[0]:g}, {p[-1]:g}]"
        if isinstance(outside, jax.core.Tracer):
            # Added, not selected: the derivatives are NaN there too.
            bad = jnp.where(outside, jnp.nan, 0.0)
            return f107 + bad, f107a + bad, ap + bad
        if np.any(np.asarray(outside)):
            i = int(np.flatnonzero(np.asarray(outside).ravel())[0])
            got = [float(np.ravel(v)[i if np.size(v) > 1 else 0]) for v in (f107, f107a, ap)]
            raise ValueError(f"{message}; got (F10.7, F10.7a, Ap) = {tuple(got)}")
        return f107, f107a, ap

    def at(self, f107: Float[ArrayLike, " n"], f107a: Float[ArrayLike, " n"], ap: Float[ArrayLike, " n"]) -> SampledAtmosphere:
        """The per-sample atmosphere of n samples' indices (sfu, sfu, –), shape (n,) each."""
        f107, f107a, ap = jnp.broadcast_arrays(*(jnp.atleast_1d(jnp.asarray(v, jnp.float64)) for v in (f107, f107a, ap)))
        f107, f107a, ap = self._check_indices(f107, f107a, ap)
        return SampledAtmosphere(self, self.weights(f107, f107a, ap), f107, f107a, ap)

    def node_log_density(self, H: Float[Array, "..."]) -> Float[Array, "... N"]:
        """log ρ (ρ in kg/m³) of every node's profile at altitude H (m, already in range)."""
        return jax.vmap(_hermite, in_axes=(None, None, 0, 0), out_axes=-1)(H, self.knots, self.log_rho, self.slopes)

    def describe(self) -> dict:
        template = json.loads(self.template)
        second = "f107_over_f107a" if self.ratio_axis else "f107_sfu"
        return {
            **template,
            "model": f"{template['model']}, per-sample space weather",
            "law": json.loads(self.law),
            "nodes": dict(zip(("f107a_sfu", second, "ap"), (list(v) for v in self.node_values))),
            "index_interpolation": "tensor not-a-knot cubic splines in ln F10.7a, "
            + ("ln(F10.7/F10.7a)" if self.ratio_axis else "ln F10.7") + ", ln(Ap + 4)",
            "h_min_m": self.h_min,
            "h_max_m": self.h_max,
        }


class SampledAtmosphere(Atmosphere):
    """NRLMSIS density of n samples, each at its own (F10.7, F10.7a, Ap) (`DensityTable.at`).

    ``density(H)``: H of shape () or (..., 1) gives every sample at every H, shape (..., n); any
    other shape broadcasts against the sample axis (..., n) elementwise. kg/m³, H in m.
    """

    table: DensityTable
    weights: Float[Array, "n N"]
    f107: Float[Array, " n"]
    f107a: Float[Array, " n"]
    ap: Float[Array, " n"]

    @property
    def h_min(self) -> float:
        return self.table.h_min

    @property
    def h_max(self) -> float:
        return self.table.h_max

    def _density(self, H):
        P = self.table.node_log_density(H)
        if H.ndim == 0:
            return jnp.exp(P @ self.weights.T)
        if H.shape[-1] == 1:
            return jnp.exp(P[..., 0, :] @ self.weights.T)
        return jnp.exp(jnp.sum(P * self.weights, axis=-1))

    def describe(self) -> dict:
        return self.table.describe()


# --------------------------------------------------- the descent study's per-block input
class DrawnStates(eqx.Module):
    """A block's separation states with each sample's drawn (F10.7, F10.7a, Ap)."""

    states: eqx.Module
    f107: Float[Array, " n"]
    f107a: Float[Array, " n"]
    ap: Float[Array, " n"]

    @property
    def alpha0(self) -> Float[Array, " n"]:
        """The states' initial angles of attack α0 (n,), rad."""
        return self.states.alpha0


class WithActivity(eqx.Module):
    """A separation sampler whose blocks also carry solar-activity draws (key ``fold_in(key,
    ACTIVITY_STREAM)``); the separation states are those of ``sampler`` for the same key."""

    sampler: eqx.Module
    law: SolarActivity

    def sample(self, key: PRNGKeyArray, n: int) -> DrawnStates:
        f107, f107a, ap = self.law.sample(jax.random.fold_in(key, ACTIVITY_STREAM), n)
        return DrawnStates(self.sampler.sample(key, n), f107, f107a, ap)

    def describe(self) -> dict:
        return {"separation": self.sampler.describe(), "solar_activity": self.law.describe()}


def descent_outputs_drawn(satellite, drawn: DrawnStates, heights, table: DensityTable, *rest) -> dict:
    """``monte_carlo.descent_outputs`` with each sample's density from ``table`` at its indices;
    adds the drawn ``f107``, ``f107a`` (sfu) and ``ap`` to the outputs."""
    from .monte_carlo import descent_outputs

    out = descent_outputs(satellite, drawn.states, heights, table.at(drawn.f107, drawn.f107a, drawn.ap), *rest)
    return {**out, "f107": drawn.f107, "f107a": drawn.f107a, "ap": drawn.ap}


def descent_inputs(law: SolarActivity, sampler, atmosphere, H_end: float, H0: float):
    """(fn, sampler, atmosphere) for ``monte_carlo.run_chunks`` of a descent with random solar
    activity: the table spans [H_end, H0] (m) at the date and location of ``atmosphere``."""
    if not isinstance(law, SolarActivity):
        raise ValueError(f"solar_activity must be a SolarActivity law, got {type(law).__name__}")
    if not isinstance(atmosphere, NRLMSIS):
        raise ValueError(
            f"solar_activity needs atmosphere=NRLMSIS(...) for its date and location, got {type(atmosphere).__name__}"
        )
    return descent_outputs_drawn, WithActivity(sampler, law), DensityTable(law, atmosphere, H_end, H0)
