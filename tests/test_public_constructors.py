"""The public API: constructors as the README calls them raise no warning (warnings are errors
here); every public function is annotated and takes the options of a long signature by keyword."""

import importlib
import inspect
import pkgutil
import warnings

import jax
import numpy as np

import nanosat_jax as nj
from nanosat_jax import aero, full_model, geometry, presets, space_weather
from nanosat_jax import design as D
from nanosat_jax import probability as P


def test_readme_constructors_are_warning_free():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sat = presets.samsat_qb50_like()
        nj.Satellite.from_box(width=0.1, length=0.34, mass=2.0, cm_offset=0.05)
        atm = nj.USSA76()
        nj.NRLMSIS(f107=150, f107a=150, ap=15)
        sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.2)), alpha0=np.deg2rad(1.0))
        nj.SeparationSampler(nj.NormalRates.article(4e-3), alpha0_range=(0.0, np.deg2rad(10)))
        nj.SeparationSampler(nj.RayleighRates(np.deg2rad(0.2)), psi0=np.float64(0.3), frame="inertial")
        nj.SeparationSampler(nj.UniformRates(1e-3, 2e-3, 2e-3))
        full_model.FullModel(orbits=10)
        full_model.FullModel.article(np.float64(3.0))
        nj.Oscillation.from_alpha_max(np.deg2rad(40.0), 1e-3, 1.2e-3, sat.restoring_coefficient(380e3, atm))
        geometry.cubesat(units=2, deployed_units=1, mass=2.0, deployed_mass=0.1, feather_count=4,
                         feather_length=0.2, feather_cant=0.35, feather_mass=0.05)
        aero.FlowModel(surface=aero.Diffuse.at_altitude(300e3, wall_temperature=300, accommodation=1.0),
                       shadowing=aero.Shadowing(samples=4, width=0.0), roll=aero.RollQuadrature(8, 8))
        req = D.Requirement(np.deg2rad(45), 0.9, 300e3, sampler, atm)
        D.Requirement(np.deg2rad(45), 0.9, 300e3, sampler, atm, H_star=250e3)
        base = D.CubeSatDesign(cm_x=0.0, feather_length=0.2, feather_cant=0.35, num=31)
        D.Bounds(base.replace(cm_x=-0.02), base.replace(cm_x=0.10))
        P.RateNoise.draw(req.sampler, jax.random.key(0), 16)
        space_weather.SolarActivity.lognormal(median_f107=150, sigma_log=0.3, ap=15)


def _public_functions():
    """(dotted name, function) of every public function and public method of a public class in
    the package's public modules."""
    for info in pkgutil.walk_packages(nj.__path__, "nanosat_jax."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", [n for n in vars(module) if not n.startswith("_")]):
            obj = getattr(module, name)
            if getattr(obj, "__module__", None) != info.name:
                continue
            where = f"{info.name.removeprefix('nanosat_jax.')}.{name}"
            if inspect.isfunction(obj):
                yield where, obj
            elif inspect.isclass(obj):
                for k, v in vars(obj).items():
                    if not k.startswith("_") and inspect.isfunction(v):
                        yield f"{where}.{k}", v


def test_public_functions_annotate_their_arguments_and_returns():
    missing = []
    for where, fn in _public_functions():
        sig = inspect.signature(fn)
        args = [p.name for p in sig.parameters.values() if p.annotation is p.empty and p.name not in ("self", "cls")
                and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
        if args or sig.return_annotation is sig.empty:
            missing.append(f"{where}: {args}{'' if sig.return_annotation is not sig.empty else ' and the return'}")
    assert missing == []


# Block functions the chunked driver calls as ``fn(args[0], states, *args[1:])``, and the roots'
# precomputed terms passed through by `Oscillation`: positional by design.
_POSITIONAL_BY_DESIGN = {"monte_carlo.descent_outputs", "full_model.run", "closed_form.roots.libration_roots"}


def test_long_signatures_take_their_options_by_keyword():
    """A public function with more than six positional parameters takes its options (two or more
    defaulted arguments) by keyword only, so a positional call cannot shift a value into the
    wrong option."""
    offenders = []
    for where, fn in _public_functions():
        params = [p for p in inspect.signature(fn).parameters.values()
                  if p.kind is p.POSITIONAL_OR_KEYWORD and p.name not in ("self", "cls")]
        options = [p.name for p in params if p.default is not p.empty]
        if len(params) > 6 and len(options) >= 2 and where not in _POSITIONAL_BY_DESIGN:
            offenders.append(f"{where}: {options}")
    assert offenders == []
