"""Study configuration: a TOML file (or the embedded defaults) → satellite, atmosphere, sampler.

Units in the file are the ones engineers quote: km, deg, deg/s. Every key is optional; unknown
keys are errors (a typo must not silently fall back to a default). Example::

    [satellite]
    preset = "samsat_qb50_like"        # or: box = { width = 0.1, length = 0.34, mass = 2.0, cm_offset = 0.034 }
    # or a CAD model (nanosat_jax.mesh; a relative path is taken from the working directory):
    # mesh = { file = "sat.stl", units = "mm", axis = "z", mass = 4.0, center_of_mass = [0.02, 0, 0] }
    # (optional: mass_model = "solid" | "shell", rotation = [[...], [...], [...]], inertia, ref_area, ref_length)

    [atmosphere]
    model = "USSA76"                   # or "NRLMSIS" with f107 = 150, f107a = 150, ap = 15
    # NRLMSIS at the indices of a date in a CelesTrak space-weather CSV (nanosat_jax.space_weather),
    # instead of f107/f107a/ap; a relative path is taken from the working directory:
    # space_weather = "SW-All.csv"
    # date = "2024-05-01"

    [sampler]
    law = "normal"                     # normal | uniform | rayleigh
    sigma_deg_s = 0.2                  # σ_y = σ_z (normal), half-width (uniform), Rayleigh σ
    sigma_x_deg_s = 0.0667             # default σ/3
    alpha0_deg = 1.0                   # or alpha0_range_deg = [0, 15]

    [study]
    n = 10000
    seed = 0
    altitude_km = 380.0
    beta = "series"                    # series (eq. 6 on the fit) | exact (quadrature of β(α))

    [descent]
    H_end_km = 150.0
    dH_km = 2.0
    report_heights_km = [380, 330, 280, 230]
    # Random solar activity (needs model = "NRLMSIS", whose date and location it keeps): one of
    # solar_activity = { law = "lognormal", median_f107 = 150, sigma_log = 0.3, ap = 15 }  # optional f107_range = [lo, hi]
    # solar_activity = { law = "history", file = "SW-All.csv", start = "2000-01-01", end = "2010-12-31" }
    # solar_activity = { law = "fixed", f107 = 150, f107a = 150, ap = 15 }

    [figures]
    sigmas_deg_s = [0.05, 0.1, 0.2, 0.3]
"""

import copy
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import _checks, atmosphere as _atmosphere

if TYPE_CHECKING:  # the models are imported where they are built: reading a config stays light
    from .ballistic import ExactBallistic
    from .geometry import Geometry
    from .sampling import SeparationSampler
    from .satellite import Satellite
    from .space_weather import SolarActivity

__all__ = [
    "AP_RANGE",
    "atmosphere",
    "BOX_KINKS",
    "DEFAULTS",
    "F107_RANGE_SFU",
    "geometry",
    "load",
    "MAX_N",
    "sampler",
    "satellite",
    "solar_activity",
    "validate",
]

DEFAULTS = {
    "satellite": {"preset": "samsat_qb50_like"},
    "atmosphere": {"model": "USSA76"},
    "sampler": {"law": "normal", "sigma_deg_s": 0.2, "alpha0_deg": 1.0},
    "study": {"n": 10_000, "seed": 0, "altitude_km": 380.0, "beta": "series"},
    "descent": {"H_end_km": 150.0, "dH_km": 2.0, "report_heights_km": [380.0, 330.0, 280.0, 230.0]},
    "figures": {"sigmas_deg_s": [0.05, 0.1, 0.2, 0.3]},
}
_ALLOWED = {
    "satellite": {"preset", "box", "mesh"},
    "atmosphere": {"model", "f107", "f107a", "ap", "date", "space_weather"},
    "sampler": {"law", "sigma_deg_s", "sigma_x_deg_s", "alpha0_deg", "alpha0_range_deg"},
    "study": {"n", "seed", "altitude_km", "beta"},
    "descent": {"H_end_km", "dH_km", "report_heights_km", "solar_activity"},
    "figures": {"sigmas_deg_s"},
}


MAX_N = 100_000_000
"""Largest ``[study] n`` accepted without ``allow_huge`` (the CLI's ``--allow-huge``): the samples
are held in memory (`monte_carlo.MAX_SAMPLES`)."""

F107_RANGE_SFU = _atmosphere.F107_RANGE
"""Accepted F10.7 and F10.7a, sfu (`atmosphere.F107_RANGE`)."""

AP_RANGE = _atmosphere.AP_RANGE
"""Accepted daily Ap (`atmosphere.AP_RANGE`)."""

_ALPHA_MAX_DEG = 180.0


def load(path: str | Path | None = None, allow_huge: bool = False) -> dict:
    """The configuration: defaults updated by the TOML file at ``path`` (if given), validated.

    Every error is a one-line ValueError naming the section and key, the value and what is
    allowed (a missing file: FileNotFoundError). ``allow_huge`` lifts the bound `MAX_N` on n.
    """
    config = copy.deepcopy(DEFAULTS)
    if path is not None:
        path = Path(path)
        if path.is_dir():
            raise ValueError(f"config file {path} is a folder")
        try:
            with open(path, "rb") as f:
                user = tomllib.load(f)
        except FileNotFoundError:
            raise FileNotFoundError(f"config file {path} not found") from None
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"config file {path} is not valid TOML: {e}") from None
        except UnicodeDecodeError:
            raise ValueError(f"config file {path} is not valid TOML: not UTF-8 text") from None
        for section, values in user.items():
            if section not in _ALLOWED:
                raise ValueError(f"unknown config section [{section}]; known: {sorted(_ALLOWED)}")
            if not isinstance(values, dict):
                raise ValueError(f"config [{section}] must be a table of keys, got {values!r}")
            unknown = set(values) - _ALLOWED[section]
            if unknown:
                raise ValueError(f"unknown keys {sorted(unknown)} in [{section}]; known: {sorted(_ALLOWED[section])}")
            if section == "satellite":
                config["satellite"] = dict(values)
            else:
                config[section].update(values)
    validate(config, allow_huge)
    return config


def _key(section, key):
    return f"[{section}] {key}"


def _real(section, key, value, lo=-np.inf, hi=np.inf, unit="", **kw):
    return _checks.check_real(_key(section, key), value, lo, hi, unit=unit, **kw)


def _reals(section, key, value, lo, hi, unit, length=None, lo_open=False):
    if not isinstance(value, list) or not value or (length is not None and len(value) != length):
        want = f"a list of {length} numbers" if length is not None else "a non-empty list of numbers"
        raise ValueError(f"{_key(section, key)} must be {want}, got {value!r}")
    return [_real(section, key, v, lo, hi, unit, lo_open=lo_open) for v in value]


def _altitude_range_km(config) -> tuple[float, float]:
    """The orbital altitudes the config's atmosphere covers, km (from `MIN_ORBIT_ALTITUDE` up)."""
    from .atmosphere import USSA76
    from .constants import MIN_ORBIT_ALTITUDE

    if config["atmosphere"].get("model", "USSA76") == "USSA76":
        atm = USSA76()
        lo, hi = atm.h_min / 1e3, atm.h_max / 1e3
    else:
        lo, hi = 80.0, 1000.0  # NRLMSIS's default table (NRLMSIS.__init__ h_min, h_max)
    return max(lo, MIN_ORBIT_ALTITUDE / 1e3), hi


def validate(config: dict, allow_huge: bool = False) -> None:
    """ValueError (one line: section, key, value, allowed range) for any invalid entry of ``config``."""
    sat = config["satellite"]
    if len({"box", "preset", "mesh"} & set(sat)) > 1:
        raise ValueError(f"[satellite] takes one of preset, box or mesh, got {sorted(sat)}")
    if "mesh" in sat:
        m = sat["mesh"]
        required = {"file", "mass"}
        optional = {"units", "axis", "rotation", "center_of_mass", "inertia", "mass_model", "ref_area", "ref_length"}
        if not isinstance(m, dict) or not required <= set(m) or set(m) - required - optional:
            raise ValueError(f"[satellite] mesh must be a table with {sorted(required)} (optional {sorted(optional)}), got {m!r}")
        if not isinstance(m["file"], str) or not Path(m["file"]).is_file():
            raise ValueError(f"[satellite] mesh.file: no mesh file at {m['file']!r}")
        _real("satellite", "mesh.mass", m["mass"], 0.0, 1000.0, "kg", lo_open=True)
    if "preset" in sat:
        _checks.check_choice(_key("satellite", "preset"), sat["preset"], ("samsat_qb50_like",))
    if "box" in sat:
        box = sat["box"]
        required, optional = {"width", "length", "mass", "cm_offset"}, {"Jx", "Jn", "degree"}
        if not isinstance(box, dict) or not required <= set(box) or set(box) - required - optional:
            raise ValueError(f"[satellite] box must be a table with {sorted(required)} (optional {sorted(optional)}), got {box!r}")
        _real("satellite", "box.width", box["width"], 0.0, 10.0, "m", lo_open=True)
        length = _real("satellite", "box.length", box["length"], 0.0, 10.0, "m", lo_open=True)
        _real("satellite", "box.mass", box["mass"], 0.0, 1000.0, "kg", lo_open=True)
        _real("satellite", "box.cm_offset", box["cm_offset"], 0.0, length / 2, "m (inside the body, ahead of its centre)", lo_open=True, hi_open=True)
        for k in ("Jx", "Jn"):
            if k in box:
                _real("satellite", f"box.{k}", box[k], 0.0, 1e3, "kg m^2", lo_open=True)
        if "degree" in box:
            _checks.check_count(_key("satellite", "box.degree"), box["degree"], 1, 12)

    atm = config["atmosphere"]
    model = _checks.check_choice(_key("atmosphere", "model"), atm.get("model", "USSA76"), ("USSA76", "NRLMSIS"))
    if model == "USSA76" and set(atm) - {"model"}:
        raise ValueError(f"[atmosphere] USSA76 takes no parameters, got {sorted(set(atm) - {'model'})}")
    for k in ("f107", "f107a"):
        if k in atm:
            _real("atmosphere", k, atm[k], *F107_RANGE_SFU, "sfu")
    if "ap" in atm:
        _real("atmosphere", "ap", atm["ap"], *AP_RANGE)
    if "date" in atm:
        _date("atmosphere", "date", atm["date"])
    if "space_weather" in atm and not isinstance(atm["space_weather"], str):
        raise ValueError(f"[atmosphere] space_weather must be a file name (string), got {atm['space_weather']!r}")

    smp = config["sampler"]
    _checks.check_choice(_key("sampler", "law"), smp["law"], ("normal", "uniform", "rayleigh"))
    _real("sampler", "sigma_deg_s", smp["sigma_deg_s"], 0.0, 360.0, "deg/s", lo_open=True)
    if "sigma_x_deg_s" in smp:
        _real("sampler", "sigma_x_deg_s", smp["sigma_x_deg_s"], 0.0, 360.0, "deg/s")
    _real("sampler", "alpha0_deg", smp["alpha0_deg"], 0.0, _ALPHA_MAX_DEG, "deg", hi_open=True)
    if "alpha0_range_deg" in smp:
        lo, hi = _reals("sampler", "alpha0_range_deg", smp["alpha0_range_deg"], 0.0, _ALPHA_MAX_DEG, "deg", length=2)
        if not lo <= hi or hi >= _ALPHA_MAX_DEG:
            raise ValueError(f"[sampler] alpha0_range_deg must be [lo, hi] with 0 <= lo <= hi < 180 deg, got {smp['alpha0_range_deg']!r}")

    study = config["study"]
    _checks.check_count(_key("study", "n"), study["n"], 1, None if allow_huge else MAX_N)
    _checks.check_count(_key("study", "seed"), study["seed"], 0, 2**32 - 1)
    h_lo, h_hi = _altitude_range_km(config)
    unit = f"km (the {model} range)"
    alt = _real("study", "altitude_km", study["altitude_km"], h_lo, h_hi, unit)
    _checks.check_choice(_key("study", "beta"), study["beta"], ("series", "exact"))

    d = config["descent"]
    h_end = _real("descent", "H_end_km", d["H_end_km"], h_lo, alt, f"km (the {model} range, below [study] altitude_km)", hi_open=True)
    dH = _real("descent", "dH_km", d["dH_km"], 0.0, alt - h_end, "km (at most altitude_km - H_end_km)", lo_open=True)
    steps = (alt - h_end) / dH
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise ValueError(f"[descent] dH_km must divide altitude_km - H_end_km = {alt - h_end:g} km into whole steps, got {dH:g}")
    for h in _reals("descent", "report_heights_km", d["report_heights_km"], h_end, alt, "km (between H_end_km and altitude_km)"):
        k = (alt - h) / dH
        if abs(k - round(k)) > 1e-6:
            raise ValueError(f"[descent] report_heights_km: {h:g} km is not on the grid {alt:g}, {alt - dH:g}, ... {h_end:g} km")
    if "solar_activity" in d and not isinstance(d["solar_activity"], dict):
        raise ValueError(f"[descent] solar_activity must be a table, got {d['solar_activity']!r}")

    sigmas = _reals("figures", "sigmas_deg_s", config["figures"]["sigmas_deg_s"], 0.0, 360.0, "deg/s", lo_open=True)
    if len(set(sigmas)) != len(sigmas):
        raise ValueError(f"[figures] sigmas_deg_s must not repeat a value, got {config['figures']['sigmas_deg_s']!r}")


def _date(section, key, value) -> None:
    import datetime

    if isinstance(value, (datetime.date, datetime.datetime)):
        return
    if not isinstance(value, str):
        raise ValueError(f"{_key(section, key)} must be an ISO date (\"2020-03-20T12:00:00\"), got {value!r}")
    try:
        np.datetime64(value, "s")
    except ValueError:
        raise ValueError(f"{_key(section, key)} must be an ISO date (\"2020-03-20T12:00:00\"), got {value!r}") from None


BOX_KINKS = (np.pi / 2,)
"""The kinks (rad) on (0, π) of a box's roll-averaged β(α) = (2/m)(a²|cos α| + (4/π) a L sin α)
(`aero.box_mean_projected_area`): the end faces' |cos α| at 90°; the side faces' sin α is smooth there."""


def satellite(config: dict) -> "tuple[Satellite, ExactBallistic]":
    """The `Satellite` of the config, and its exact roll-averaged β(α) (α in rad → m²/kg) as a
    `ballistic.ExactBallistic` (what ``[study] beta = "exact"`` averages); a box's declares its
    kink at 90° (`BOX_KINKS`), a mesh's none."""
    from . import aero, presets
    from .ballistic import ExactBallistic
    from .satellite import Satellite

    sat_cfg = config["satellite"]
    if "mesh" in sat_cfg:
        from . import mesh

        kwargs = dict(sat_cfg["mesh"])
        geo = mesh.from_file(kwargs.pop("file"), **kwargs)
        # A mesh's kinks (panels edge-on to the flow, shadow onsets) are not known here: undeclared
        # (an average over a swing through one is good to ~1e-5, see `ExactBallistic`).
        return Satellite.from_geometry(geo), ExactBallistic(lambda alpha: aero.ballistic_coefficient(geo, alpha))
    if "box" in sat_cfg:
        b = sat_cfg["box"]
        sat = Satellite.from_box(**b)
        return sat, ExactBallistic(lambda alpha: aero.box_ballistic_coefficient(alpha, b["width"], b["length"], b["mass"]),
                                   kinks=BOX_KINKS)
    name = sat_cfg.get("preset", "samsat_qb50_like")
    if name != "samsat_qb50_like":
        raise ValueError(f"unknown satellite preset {name!r}; known: 'samsat_qb50_like'")
    return presets.samsat_qb50_like(), ExactBallistic(lambda alpha: aero.box_ballistic_coefficient(alpha, 0.1, 0.34, 2.0),
                                                      kinks=BOX_KINKS)


def geometry(config: dict) -> "Geometry":
    """The panel `geometry.Geometry` of the config's satellite (for the full model's panel moment)."""
    from . import geometry as _geometry

    sat_cfg = config["satellite"]
    if "mesh" in sat_cfg:
        from . import mesh

        kwargs = dict(sat_cfg["mesh"])
        return mesh.from_file(kwargs.pop("file"), **kwargs)
    if "box" in sat_cfg:
        b = sat_cfg["box"]
        return _geometry.box(b["length"], b["width"], b["mass"], b.get("cm_offset", 0.0))
    # samsat_qb50_like: the box of `presets.samsat_qb50_like`
    return _geometry.box(0.34, 0.1, 2.0, 0.034)


def atmosphere(config: dict) -> "_atmosphere.Atmosphere":
    """The atmosphere model of the config."""
    from .atmosphere import NRLMSIS, USSA76

    cfg = dict(config["atmosphere"])
    model = cfg.pop("model", "USSA76")
    if model == "USSA76":
        if cfg:
            raise ValueError(f"USSA76 takes no parameters, got {sorted(cfg)}")
        return USSA76()
    if model == "NRLMSIS" and "space_weather" in cfg:
        given = sorted({"f107", "f107a", "ap"} & set(cfg))
        if given or "date" not in cfg:
            raise ValueError(f"[atmosphere] space_weather takes the indices of a date: needs date and no {given or 'f107/f107a/ap'}")
        return NRLMSIS.from_space_weather(cfg.pop("space_weather"), cfg.pop("date"), **cfg)
    if model == "NRLMSIS":
        missing = {"f107", "f107a", "ap"} - set(cfg)
        if missing:
            raise ValueError(f"NRLMSIS needs explicit space weather: missing {sorted(missing)}")
        return NRLMSIS(**cfg)
    raise ValueError(f"unknown atmosphere model {model!r}; known: 'USSA76', 'NRLMSIS'")


_SOLAR_LAWS = {"lognormal": {"median_f107", "sigma_log", "ap", "f107_range"}, "history": {"file", "start", "end"}, "fixed": {"f107", "f107a", "ap"}}


def solar_activity(config: dict) -> "SolarActivity | None":
    """The `space_weather.SolarActivity` law of ``[descent] solar_activity``, or None."""
    from .space_weather import SolarActivity

    cfg = dict(config["descent"].get("solar_activity") or {})
    if not cfg:
        return None
    law = cfg.pop("law", None)
    if law not in _SOLAR_LAWS:
        raise ValueError(f"[descent] solar_activity law must be one of {sorted(_SOLAR_LAWS)}, got {law!r}")
    unknown = set(cfg) - _SOLAR_LAWS[law]
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)} in [descent] solar_activity ({law}); known: {sorted(_SOLAR_LAWS[law])}")
    if law == "lognormal":
        return SolarActivity.lognormal(**cfg)
    if law == "history":
        if "file" not in cfg:
            raise ValueError("[descent] solar_activity (history) needs file = <space-weather CSV>")
        return SolarActivity.from_history(cfg["file"], cfg.get("start"), cfg.get("end"))
    missing = sorted({"f107", "f107a", "ap"} - set(cfg))
    if missing:
        raise ValueError(f"[descent] solar_activity (fixed) needs {missing}")
    return SolarActivity.fixed(**cfg)


def sampler(config: dict, sigma_deg_s: float | None = None) -> "SeparationSampler":
    """The `SeparationSampler` of the config (optionally with another σ, deg/s)."""
    from . import sampling

    cfg = config["sampler"]
    sigma = np.deg2rad(cfg["sigma_deg_s"] if sigma_deg_s is None else sigma_deg_s)
    sigma_x = np.deg2rad(cfg["sigma_x_deg_s"]) if "sigma_x_deg_s" in cfg and sigma_deg_s is None else sigma / 3.0
    law = cfg["law"]
    if law == "normal":
        rates = sampling.NormalRates(sigma_x, sigma, sigma)
    elif law == "uniform":
        rates = sampling.UniformRates(sigma_x, sigma, sigma)
    elif law == "rayleigh":
        rates = sampling.RayleighRates(sigma, sigma_x)
    else:
        raise ValueError(f"unknown rate law {law!r}; known: normal, uniform, rayleigh")
    if "alpha0_range_deg" in cfg:
        lo, hi = cfg["alpha0_range_deg"]
        return sampling.SeparationSampler(rates, alpha0_range=(float(np.deg2rad(lo)), float(np.deg2rad(hi))))
    return sampling.SeparationSampler(rates, alpha0=float(np.deg2rad(cfg["alpha0_deg"])))
