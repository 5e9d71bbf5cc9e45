"""Where the article's model holds: the closed form against the full model over (H, σ).

The closed form (eqs. 4–8) describes a body whose flow direction is fixed in inertial space and
whose only torque is aerodynamic. On a circular orbit the flow turns at the mean motion n and the
gravity-gradient torque, ~3 n² (Jn − Jx)/Jn, competes with the aerodynamic one, |a|. The natural
measure of the closed form's validity is therefore the ratio |a|/n² at the altitude: the square of
the aerodynamic frequency in units of the orbital rate.

`validity_map` runs both models on the same draws over a grid of altitudes and rate dispersions
and reports, per point, Δmean and Δp90 of α_max (full − closed form, deg) and the Kolmogorov–Smirnov
distance between the two α_max distributions, against |a|/n². `ValidityMap.threshold` turns a map
into the ratio above which the closed form is within a tolerance.

`MIN_RATIO` is that threshold for a 1° tolerance in p90, from the map of the SamSat-QB50-like preset
(`validity_map` on its defaults: 300 draws per point, 10 orbits, USSA76, α0 = 1°). On that map the
closed form misses the full model's p90 by 19° / 12° at 400 / 380 km (σ = 0.05°/s, |a|/n² = 2.1 / 3.0),
by 1.7–2.8° at 320 km (9.3), by up to 3.0° at 290 km (17) and 1.5° at 275 km (25, σ = 0.2°/s), and by
at most 0.4° from 265 km (31) down; the mean of α_max is always larger under the full model.
The closed-form studies record |a|/n² and warn below `MIN_RATIO`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray
from tqdm.auto import tqdm

from . import full_model, provenance
from .atmosphere import USSA76, Atmosphere
from .orbit import orbital_rate

if TYPE_CHECKING:
    from .satellite import Satellite

__all__ = [
    "MIN_RATIO",
    "TOLERANCE_DEG",
    "ValidityMap",
    "closed_form_warning",
    "ks_distance",
    "ratio",
    "validity_map",
]

TOLERANCE_DEG = 1.0
"""Tolerance of the closed form in the 90th percentile of α_max, deg, behind `MIN_RATIO`."""

MIN_RATIO = 30.0
"""|a|/n² below which the closed form may miss the full model's p90 of α_max by more than
`TOLERANCE_DEG`: the preset's map violates the tolerance at 24.5 and keeps it from 30.8 up (see the
module docstring)."""


def ratio(satellite: Satellite, H: Float[ArrayLike, ""], atmosphere: Atmosphere) -> float:
    """|a|/n² at altitude H (m): aerodynamic stiffness over the orbital rate squared."""
    a = satellite.restoring_coefficient(jnp.asarray(H, jnp.float64), atmosphere)
    return float(jnp.abs(a) / orbital_rate(H) ** 2)


def closed_form_warning(
    satellite: Satellite, H: Float[ArrayLike, ""], atmosphere: Atmosphere, min_ratio: float = MIN_RATIO
) -> str | None:
    """A warning for a closed-form result at altitude H (m) where |a|/n² < ``min_ratio``, else None."""
    r = ratio(satellite, H, atmosphere)
    if r >= min_ratio:
        return None
    return (
        f"|a|/n² = {r:.3g} at {float(H) / 1e3:g} km is below {min_ratio:g}: there the orbital rotation of "
        f"the flow and the gravity-gradient torque move α_max by more than {TOLERANCE_DEG:g}° (p90) from the "
        "closed form; use model='full' (or the multi-fidelity estimates) for this altitude"
    )


def ks_distance(x: ArrayLike, y: ArrayLike) -> float:
    """Two-sample Kolmogorov–Smirnov distance sup |F_x − F_y| of the empirical CDFs."""
    x, y = np.sort(np.asarray(x, float)), np.sort(np.asarray(y, float))
    grid = np.concatenate([x, y])
    fx = np.searchsorted(x, grid, side="right") / x.size
    fy = np.searchsorted(y, grid, side="right") / y.size
    return float(np.max(np.abs(fx - fy)))


@dataclasses.dataclass
class ValidityMap:
    """The closed form against the full model per (H, σ).

    ``table`` holds one entry per point: H_m, sigma_deg_s, ratio (|a|/n²), mean and p90 of α_max
    under each model (deg), their differences full − closed form (deg), and ks; ``provenance``.
    """

    table: list[dict]
    provenance: dict

    def threshold(self, tolerance_deg: float = TOLERANCE_DEG) -> float:
        """The largest |a|/n² on the map where |Δp90| exceeds the tolerance (deg); the smallest
        ratio on the map when no point does (the map then shows no violation)."""
        bad = [p["ratio"] for p in self.table if abs(p["delta_p90_deg"]) > tolerance_deg]
        return max(bad) if bad else min(p["ratio"] for p in self.table)

    def save(self, directory: str | Path) -> Path:
        """Write ``validity.json`` (table and provenance) into ``directory``."""
        from . import _io

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        target = directory / "validity.json"
        _io.atomic_write_text(target, json.dumps({"table": self.table, "provenance": self.provenance}, indent=2))
        return target


@eqx.filter_jit
def _closed_form_alpha_max(satellite, states, H, atmosphere):
    # Module-level programs: every map (and every point of one) with the same shapes and model
    # reuses them (a jit made inside `validity_map` would compile the full model on every call).
    from .monte_carlo import separation_outputs

    return separation_outputs(satellite, states, H, atmosphere)["alpha_max"]


@eqx.filter_jit
def _full_alpha_max(satellite, states, H, atmosphere, model):
    return full_model.separation_outputs(satellite, states, H, atmosphere, None, model)["alpha_max"]


def validity_map(
    satellite: Satellite,
    key: PRNGKeyArray,
    heights: Sequence[float] = (400e3, 380e3, 350e3, 320e3, 290e3, 275e3, 265e3, 250e3),
    sigmas_deg_s: Sequence[float] = (0.05, 0.1, 0.2),
    n: int = 300,
    *,
    atmosphere: Atmosphere | None = None,
    model: full_model.FullModel = full_model.FullModel(),
    sampler: Callable[[float], object] | None = None,
    progress: bool = True,
) -> ValidityMap:
    """Closed form and full model on the same n draws at every (H, σ): Δmean, Δp90 of α_max, KS.

    Args:
        satellite: a `Satellite`. key: PRNG key (the draws are the studies' first block).
        heights: altitudes, m. sigmas_deg_s: rate dispersions σ (deg/s).
        n: draws per point (≤ `monte_carlo.BLOCK`). atmosphere: default `USSA76()`.
        model: the full model's options (horizon in orbits, effects).
        sampler: σ (rad/s) → `SeparationSampler`; default the article's normal rates
            (σx = σ/3) with α0 = 1°, ψ0 uniform, rates relative to the orbital frame.
    """
    from . import _checks, monte_carlo
    from .sampling import NormalRates, SeparationSampler

    atmosphere = USSA76() if atmosphere is None else atmosphere
    _checks.check_count("validity_map: n", n, 2, monte_carlo.BLOCK)
    if len(heights) == 0 or len(sigmas_deg_s) == 0:
        raise ValueError("validity_map: heights and sigmas_deg_s must be non-empty")
    for H in heights:
        _checks.check_altitude("validity_map: height", H, atmosphere)
    for s in sigmas_deg_s:
        _checks.check_real("validity_map: sigma", s, 0.0, 10.0, lo_open=True, unit="deg/s")
    sampler = sampler or (lambda sigma: SeparationSampler(NormalRates.article(sigma)))
    points = [(H, s) for H in heights for s in sigmas_deg_s]
    table = []
    for H, sigma in tqdm(points, desc="validity map", unit="point", disable=not progress):
        states = monte_carlo.sample_block(sampler(float(np.deg2rad(sigma))), key, 0, n)
        H_arr = jnp.asarray(H, jnp.float64)
        cf = np.rad2deg(np.asarray(_closed_form_alpha_max(satellite, states, H_arr, atmosphere)))
        fm = np.rad2deg(np.asarray(_full_alpha_max(satellite, states, H_arr, atmosphere, model)))
        table.append({
            "H_m": float(H),
            "sigma_deg_s": float(sigma),
            "ratio": ratio(satellite, H, atmosphere),
            "mean_closed_form_deg": float(cf.mean()),
            "mean_full_deg": float(fm.mean()),
            "p90_closed_form_deg": float(np.percentile(cf, 90)),
            "p90_full_deg": float(np.percentile(fm, 90)),
            "delta_mean_deg": float(fm.mean() - cf.mean()),
            "delta_p90_deg": float(np.percentile(fm, 90) - np.percentile(cf, 90)),
            "ks": ks_distance(cf, fm),
        })
    prov = provenance.record(
        study="validity", n=n, key=np.asarray(jax.random.key_data(key)).tolist(), heights_m=list(map(float, heights)),
        sigmas_deg_s=list(map(float, sigmas_deg_s)), satellite=satellite.describe(), atmosphere=atmosphere.describe(),
        model=model.describe(), sampler=sampler(1.0).describe(),
    )
    return ValidityMap(table, prov)
