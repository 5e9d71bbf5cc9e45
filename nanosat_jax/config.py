"""Study configuration: a TOML file (or the embedded defaults) → satellite, atmosphere, sampler.

Units in the file are the ones engineers quote: km, deg, deg/s. Every key is optional; unknown
keys are errors (a typo must not silently fall back to a default). Example::

    [satellite]
    preset = "samsat_qb50_like"        # or: box = { width = 0.1, length = 0.34, mass = 2.0, cm_offset = 0.034 }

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

import numpy as np

DEFAULTS = {
    "satellite": {"preset": "samsat_qb50_like"},
    "atmosphere": {"model": "USSA76"},
    "sampler": {"law": "normal", "sigma_deg_s": 0.2, "alpha0_deg": 1.0},
    "study": {"n": 10_000, "seed": 0, "altitude_km": 380.0, "beta": "series"},
    "descent": {"H_end_km": 150.0, "dH_km": 2.0, "report_heights_km": [380.0, 330.0, 280.0, 230.0]},
    "figures": {"sigmas_deg_s": [0.05, 0.1, 0.2, 0.3]},
}
_ALLOWED = {
    "satellite": {"preset", "box"},
    "atmosphere": {"model", "f107", "f107a", "ap", "date", "space_weather"},
    "sampler": {"law", "sigma_deg_s", "sigma_x_deg_s", "alpha0_deg", "alpha0_range_deg"},
    "study": {"n", "seed", "altitude_km", "beta"},
    "descent": {"H_end_km", "dH_km", "report_heights_km", "solar_activity"},
    "figures": {"sigmas_deg_s"},
}


def load(path: str | Path | None = None) -> dict:
    """The configuration: defaults updated by the TOML file at ``path`` (if given), validated."""
    config = copy.deepcopy(DEFAULTS)
    if path is not None:
        with open(path, "rb") as f:
            user = tomllib.load(f)
        for section, values in user.items():
            if section not in _ALLOWED:
                raise ValueError(f"unknown config section [{section}]; known: {sorted(_ALLOWED)}")
            unknown = set(values) - _ALLOWED[section]
            if unknown:
                raise ValueError(f"unknown keys {sorted(unknown)} in [{section}]; known: {sorted(_ALLOWED[section])}")
            if section == "satellite":
                config["satellite"] = dict(values)
            else:
                config[section].update(values)
    if config["study"]["n"] <= 0:
        raise ValueError(f"[study] n must be positive, got {config['study']['n']}")
    if config["study"]["beta"] not in ("series", "exact"):
        raise ValueError(f"[study] beta must be 'series' or 'exact', got {config['study']['beta']!r}")
    return config


def satellite(config: dict):
    """The `Satellite` of the config, and the exact roll-averaged β(α) (rad → m²/kg) if known."""
    from . import aero, presets
    from .satellite import Satellite

    sat_cfg = config["satellite"]
    if "box" in sat_cfg:
        b = sat_cfg["box"]
        sat = Satellite.from_box(**b)
        return sat, lambda alpha: aero.box_ballistic_coefficient(alpha, b["width"], b["length"], b["mass"])
    name = sat_cfg.get("preset", "samsat_qb50_like")
    if name != "samsat_qb50_like":
        raise ValueError(f"unknown satellite preset {name!r}; known: 'samsat_qb50_like'")
    return presets.samsat_qb50_like(), lambda alpha: aero.box_ballistic_coefficient(alpha, 0.1, 0.34, 2.0)


def atmosphere(config: dict):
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


def solar_activity(config: dict):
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


def sampler(config: dict, sigma_deg_s: float | None = None):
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
