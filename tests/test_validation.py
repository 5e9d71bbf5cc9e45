"""Bad input gives a clear one-line ValueError naming the field, never a plausible number.

Property tests draw wrong types and out-of-range values for every key of the config schema and
for the public constructors; NaN physics must come out as NaN (or an error), never "tumbling".
"""

import copy
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from nanosat_jax import _checks, closed_form, config, descent, geometry, monte_carlo, sampling, validity
from nanosat_jax import probability as P
from nanosat_jax.atmosphere import NRLMSIS, USSA76
from nanosat_jax.closed_form import Oscillation
from nanosat_jax.design import Requirement
from nanosat_jax.presets import samsat_qb50_like
from nanosat_jax.satellite import Satellite

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SAT = samsat_qb50_like()
SMP = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))

_not_number = st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2), st.just({"a": 1}), st.none())
_non_finite = st.sampled_from([math.nan, math.inf, -math.inf])


def _outside(lo, hi, lo_open=False, hi_open=False):
    """Floats outside [lo, hi] (or the half-open/open interval): below, above, or not finite."""
    parts = [_non_finite]
    if lo > -math.inf:
        parts.append(st.floats(max_value=lo, exclude_max=not lo_open, allow_nan=False, allow_infinity=False))
    if hi < math.inf:
        parts.append(st.floats(min_value=hi, exclude_min=not hi_open, allow_nan=False, allow_infinity=False))
    return st.one_of(*parts)


def _bad_real(lo, hi, lo_open=False, hi_open=False):
    return st.one_of(_outside(lo, hi, lo_open, hi_open), _not_number)


def _bad_count(lo, hi):
    return st.one_of(
        st.integers(max_value=lo - 1), st.integers(min_value=hi + 1), st.booleans(),
        st.floats(allow_nan=True), st.text(max_size=4), st.just([1]),
    )  # fmt: skip


def _bad_real_list(lo, hi):
    return st.one_of(st.just([]), st.lists(_bad_real(lo, hi), min_size=1, max_size=3), _not_number.filter(lambda v: not isinstance(v, list)))


# (section, key, strategy of bad values, extra entries that make the key apply)
SCHEMA_BAD = [
    ("study", "n", _bad_count(1, config.MAX_N), {}),
    ("study", "seed", _bad_count(0, 2**32 - 1), {}),
    ("study", "altitude_km", _bad_real(100.0, 1000.0), {}),  # from the Kármán line up
    ("study", "beta", st.one_of(st.text(max_size=6).filter(lambda s: s not in ("series", "exact")), _not_number), {}),
    ("sampler", "law", st.one_of(st.text(max_size=6).filter(lambda s: s not in ("normal", "uniform", "rayleigh")), _not_number), {}),
    ("sampler", "sigma_deg_s", _bad_real(0.0, 360.0, lo_open=True), {}),
    ("sampler", "sigma_x_deg_s", _bad_real(0.0, 360.0), {}),
    ("sampler", "alpha0_deg", _bad_real(0.0, 180.0, hi_open=True), {}),
    ("sampler", "alpha0_range_deg", st.one_of(st.lists(_bad_real(0.0, 180.0, hi_open=True), min_size=2, max_size=2),
                                              st.just([10.0, 5.0]), st.just([1.0]), _not_number), {}),
    ("descent", "H_end_km", _bad_real(100.0, 380.0, hi_open=True), {}),
    ("descent", "dH_km", st.one_of(_bad_real(0.0, 230.0, lo_open=True), st.just(7.3), st.just(100.0)), {}),
    ("descent", "report_heights_km", st.one_of(_bad_real_list(150.0, 380.0), st.just([379.0]), st.just([381.0])), {}),
    ("figures", "sigmas_deg_s", st.one_of(_bad_real_list(1e-300, 360.0), st.just([0.0]), st.just([0.1, 0.1])), {}),
    ("atmosphere", "f107", _bad_real(50.0, 400.0), {"model": "NRLMSIS", "f107a": 150.0, "ap": 15.0}),
    ("atmosphere", "f107a", _bad_real(50.0, 400.0), {"model": "NRLMSIS", "f107": 150.0, "ap": 15.0}),
    ("atmosphere", "ap", _bad_real(0.0, 400.0), {"model": "NRLMSIS", "f107": 150.0, "f107a": 150.0}),
    ("atmosphere", "model", st.one_of(st.text(max_size=6).filter(lambda s: s not in ("USSA76", "NRLMSIS")), _not_number), {}),
    ("atmosphere", "date", st.one_of(st.just("not a date"), st.just("2020-13-40"), st.integers(), st.booleans()),
     {"model": "NRLMSIS", "f107": 150.0, "f107a": 150.0, "ap": 15.0}),
]


@SETTINGS
@given(data=st.data())
def test_every_bad_config_value_is_a_one_line_error_naming_its_key(data):
    section, key, bad, extra = data.draw(st.sampled_from(SCHEMA_BAD), label="key")
    value = data.draw(bad, label="value")
    cfg = copy.deepcopy(config.DEFAULTS)
    cfg[section].update(extra)
    cfg[section][key] = value
    with pytest.raises(ValueError) as err:
        config.validate(cfg)
    message = str(err.value)
    assert f"[{section}] {key}" in message and "\n" not in message


@SETTINGS
@given(
    box=st.fixed_dictionaries({"width": st.just(0.1), "length": st.just(0.34), "mass": st.just(2.0), "cm_offset": st.just(0.034)}),
    field=st.sampled_from(["width", "length", "mass", "cm_offset"]),
    value=st.one_of(_outside(0.0, 0.17, lo_open=True, hi_open=True), _not_number),
)
def test_bad_satellite_box_is_refused(box, field, value):
    cfg = copy.deepcopy(config.DEFAULTS)
    valid_alone = {"width": 10.0, "length": 10.0, "mass": 1000.0}  # (0, hi] is valid for these alone
    if field in valid_alone and isinstance(value, float) and math.isfinite(value) and 0 < value <= valid_alone[field]:
        value = -value
    cfg["satellite"] = {"box": {**box, field: value}}
    with pytest.raises(ValueError, match=rf"\[satellite\] box.{field}"):
        config.validate(cfg)


def test_valid_config_passes_and_the_bound_on_n_can_be_lifted():
    cfg = copy.deepcopy(config.DEFAULTS)
    config.validate(cfg)
    cfg["study"]["n"] = config.MAX_N + 1
    with pytest.raises(ValueError, match=r"\[study\] n"):
        config.validate(cfg)
    config.validate(cfg, allow_huge=True)


def test_config_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        config.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[study\nn = 1")
    with pytest.raises(ValueError, match="not valid TOML"):
        config.load(bad)
    bad.write_text("study = 5")
    with pytest.raises(ValueError, match=r"config \[study\] must be a table"):
        config.load(bad)
    bad.write_text("[study]\nnn = 5")
    with pytest.raises(ValueError, match="unknown keys"):
        config.load(bad)
    bad.write_text("[study]\nn = true")
    with pytest.raises(ValueError, match=r"\[study\] n must be an integer, got True"):
        config.load(bad)


# ----------------------------------------------------------------------- constructors
@SETTINGS
@given(
    field=st.sampled_from(["width", "length", "mass", "cm_offset"]),
    value=st.one_of(_outside(0.0, 0.17, lo_open=True, hi_open=True), st.just(10.0)),
)
def test_from_box_refuses_bad_sizes_and_a_centre_of_mass_outside(field, value):
    if field != "cm_offset" and math.isfinite(value) and value > 0:
        value = -value
    kw = {"width": 0.1, "length": 0.34, "mass": 2.0, "cm_offset": 0.034, field: value}
    with pytest.raises(ValueError, match=field):
        Satellite.from_box(**kw)


@SETTINGS
@given(
    field=st.sampled_from(["mass", "feather_count", "feather_length", "feather_mass", "ballast_mass", "deployed_mass"]),
    value=st.one_of(st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False), _non_finite, st.integers(-10, -1)),
)
def test_cubesat_refuses_negative_or_non_finite_inputs(field, value):
    if field == "feather_count" and isinstance(value, float):
        value = 2.5  # a count must be an integer
    with pytest.raises(ValueError, match=field):
        geometry.cubesat(**{field: value})


def test_cubesat_mass_zero_and_box_cm_outside():
    with pytest.raises(ValueError, match=r"cubesat: mass .* \(0, inf\)"):
        geometry.cubesat(mass=0.0)
    with pytest.raises(ValueError, match="cm_offset"):
        geometry.box(0.34, 0.1, 2.0, cm_offset=0.2)
    # Valid geometries are unchanged: the centre of mass of a homogeneous box at its centre.
    np.testing.assert_allclose(np.asarray(geometry.cubesat(units=3).cm), [0.0, 0.0, 0.0], atol=1e-15)


@SETTINGS
@given(
    alpha_star=st.one_of(_outside(0.0, math.pi, lo_open=True, hi_open=True), st.just(-0.5)),
    p_star=st.floats(0.01, 0.99),
)
def test_requirement_refuses_alpha_star_outside_open_0_pi(alpha_star, p_star):
    with pytest.raises(ValueError, match="alpha_star"):
        Requirement(alpha_star, p_star, 380e3, SMP, USSA76())


@SETTINGS
@given(p_star=st.one_of(_outside(0.0, 1.0, lo_open=True, hi_open=True), st.just(1.5)))
def test_requirement_refuses_p_star_outside_open_0_1(p_star):
    with pytest.raises(ValueError, match="p_star"):
        Requirement(0.5, p_star, 380e3, SMP, USSA76())


@SETTINGS
@given(alpha0=st.one_of(st.floats(min_value=math.pi, exclude_min=True, max_value=1e6), st.floats(max_value=-1e-12, min_value=-1e6)))
def test_oscillation_refuses_an_angle_outside_0_pi(alpha0):
    with pytest.raises(ValueError, match=r"alpha0 must lie in \[0, π\]"):
        Oscillation.from_initial_state(alpha0, 0.0, 0.0, 0.0, -1e-4)
    with pytest.raises(ValueError, match=r"alpha_max must lie in \[0, π\]"):
        Oscillation.from_alpha_max(alpha0, 0.0, 0.0, -1e-4)


@SETTINGS
@given(
    name=st.sampled_from(["f107", "f107a", "ap"]),
    value=st.one_of(st.sampled_from([0.0, 1e6, -1.0, 401.0]), _non_finite),
)
def test_nrlmsis_refuses_space_weather_outside_its_range(name, value):
    kw = {"f107": 150.0, "f107a": 150.0, "ap": 15.0, name: value}
    if name == "ap" and value == 0.0:
        kw["ap"] = -1.0  # Ap = 0 is a valid (quiet) day
    with pytest.raises(ValueError, match=f"NRLMSIS: {name} must be finite and in"):
        NRLMSIS(**kw)


@pytest.mark.parametrize("value", [True, 2.0, "3", None, np.float64(4.0)])
def test_counts_refuse_bool_and_float(value):
    with pytest.raises(ValueError, match="n must be an integer"):
        _checks.check_count("n", value)


# --------------------------------------------------------------------------- NaN physics
def test_nan_in_gives_nan_out_never_tumbling():
    # alpha_max(R, G, a, NaN) was π ("tumbling"); it must be NaN, like every other output.
    assert np.isnan(closed_form.alpha_max(0.01, 0.01, -1e-4, np.nan))
    for args in [(0.1, 0.0, 0.0, 0.0, np.nan), (np.nan, 0.0, 0.0, 0.0, -1e-4), (0.1, np.nan, 0.0, 0.0, -1e-4)]:
        o = Oscillation.from_initial_state(*args)
        assert np.isnan(o.alpha_max) and np.isnan(o.alpha_min) and np.isnan(o.period)
        assert np.isnan(o.mean_ballistic_coefficient(jnp.array([0.01, 0.02]))) and np.isnan(o.action())
        assert bool(o.stabilized)  # NaN is not counted as "not stabilized"
    o = Oscillation.from_initial_state(0.1, 0.0, 0.0, 0.0, -1e-4)
    assert np.isnan(descent.at_altitude(o, np.nan).alpha_max)


def test_real_tumbling_still_reads_as_not_stabilized():
    # No restoring torque (a > 0), and a planar swing with more energy than the separatrix
    # (α̇0² > 2|a|(1 + cos α0), energy integral of eq. 4 with R = G = 0) both go over the top.
    a = -1e-4
    o = Oscillation.from_initial_state(0.1, 0.0, 0.0, 0.0, 1e-4)
    assert not bool(o.stabilized) and float(o.alpha_max) == np.pi
    over = math.sqrt(2 * -a * (1 + math.cos(0.1))) * 1.01
    under = math.sqrt(2 * -a * (1 + math.cos(0.1))) * 0.99
    assert not bool(Oscillation.from_initial_state(0.1, over, 0.0, 0.0, a).stabilized)
    o = Oscillation.from_initial_state(0.1, under, 0.0, 0.0, a)
    assert bool(o.stabilized) and float(o.alpha_max) < np.pi


def _nan_block(satellite, states):
    return {"x": states.alpha0 * jnp.where(states.phi0 > 3.0, jnp.nan, 1.0)}


def test_run_chunks_refuses_nan_outputs():
    with pytest.raises(ValueError, match=r"output 'x' is NaN for \d+ of the 300 samples"):
        monte_carlo.run_chunks(_nan_block, (SAT,), SMP, jax.random.PRNGKey(0), 300, progress=False)


# ------------------------------------------------------------------- studies: n, key, x64
@pytest.mark.parametrize("n", [10**12, True, 1e3, "100", 0, -5])
def test_study_refuses_bad_or_huge_n_before_computing(n):
    with pytest.raises(ValueError, match="n"):
        monte_carlo.separation_study(SAT, SMP, jax.random.PRNGKey(0), n, progress=False)


def test_huge_n_names_the_way_past_the_bound():
    with pytest.raises(ValueError, match="max_samples"):
        monte_carlo.descent_study(SAT, SMP, jax.random.PRNGKey(0), 10**12, progress=False)
    with pytest.raises(ValueError, match="max_samples"):
        monte_carlo.run_chunks(monte_carlo.separation_outputs, (SAT, 380e3, USSA76(), None), SMP, jax.random.PRNGKey(0), 11,
                               progress=False, max_samples=10)


def test_study_refuses_altitudes_outside_the_atmosphere_and_bad_keys():
    with pytest.raises(ValueError, match="H must be finite and in"):
        monte_carlo.separation_study(SAT, SMP, jax.random.PRNGKey(0), 10, H=1200e3, progress=False)
    with pytest.raises(ValueError, match="H_end"):
        monte_carlo.descent_study(SAT, SMP, jax.random.PRNGKey(0), 10, H_end=-1.0, progress=False)
    with pytest.raises(ValueError, match="dH"):
        monte_carlo.descent_study(SAT, SMP, jax.random.PRNGKey(0), 10, dH=0.0, progress=False)
    with pytest.raises(ValueError, match="key"):
        monte_carlo.separation_study(SAT, SMP, 0, 10, progress=False)


def test_altitudes_in_km_and_a_rising_h_star_are_refused_everywhere():
    """An altitude given in km (380 for 380e3 m) would run: USSA76 is defined down to sea level.
    Every study, estimator and requirement refuses altitudes below the Kármán line, and an H* above
    the separation altitude (the descent only goes down), naming the argument, before computing."""
    key, atm = jax.random.PRNGKey(0), USSA76()
    draws = P.RateNoise.draw(SMP, jax.random.key(1), 8)
    below = r"must be finite and in \[100000, .*[])] m \(an orbital altitude.*got 380.0 m"
    calls = {
        "separation_study: H": lambda: monte_carlo.separation_study(SAT, SMP, key, 10, H=380.0, progress=False),
        "descent_study: H0": lambda: monte_carlo.descent_study(SAT, SMP, key, 10, H0=380.0, H_end=230.0, dH=5.0,
                                                               report_heights=(380.0,), progress=False),
        "stabilization_probability: H": lambda: P.stabilization_probability(SAT, draws, SMP.rates, 0.5, 380.0, atm),
        "expected_beta: H_star": lambda: P.expected_beta(SAT, draws, SMP.rates, 400e3, atm, H_star=380.0),
        "quantile: H": lambda: P.quantile(SAT, draws, SMP.rates, 0.9, 380.0, atm),
        "plain_monte_carlo: H": lambda: P.plain_monte_carlo(SAT, SMP, key, 10, 0.5, 380.0, atm),
        "descent_oscillations: H_star": lambda: P.descent_oscillations(SAT, draws, SMP.rates, 400e3, 380.0, atm),
        "Requirement.H": lambda: Requirement(0.5, 0.9, 380.0, SMP, atm),
        "validity_map: height": lambda: validity.validity_map(SAT, key, heights=(380.0,), progress=False),
    }
    for name, call in calls.items():
        with pytest.raises(ValueError, match=re.escape(name) + " " + below):
            call()
    rising = {
        "stabilization_probability": lambda: P.stabilization_probability(SAT, draws, SMP.rates, 0.5, 300e3, atm, H_star=350e3),
        "expected_beta": lambda: P.expected_beta(SAT, draws, SMP.rates, 300e3, atm, H_star=350e3),
        "quantile": lambda: P.quantile(SAT, draws, SMP.rates, 0.9, 300e3, atm, H_star=350e3),
        "descent_threshold": lambda: P.descent_threshold(SAT, draws, SMP.rates, 0.5, 300e3, 350e3, atm),
        "descent_oscillations": lambda: P.descent_oscillations(SAT, draws, SMP.rates, 300e3, 350e3, atm),
    }
    for name, call in rising.items():
        with pytest.raises(ValueError, match=rf"{name}: H_star must lie at or below the separation altitude H .*"
                                             r"got H_star = 350000 m > H = 300000 m"):
            call()
    with pytest.raises(ValueError, match="H_star must lie at or below"):
        Requirement(0.5, 0.9, 300e3, SMP, atm, H_star=350e3)


def test_x64_off_or_float32_inputs_are_refused():
    smp32 = sampling.SeparationSampler(sampling.NormalRates(*(jnp.asarray(v, jnp.float32) for v in (0.001, 0.003, 0.003))))
    with pytest.raises(ValueError, match="float32"):
        monte_carlo.separation_study(SAT, smp32, jax.random.PRNGKey(0), 10, progress=False)
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(RuntimeError, match="jax_enable_x64"):
            monte_carlo.separation_study(SAT, SMP, jax.random.PRNGKey(0), 10, progress=False)
    finally:
        jax.config.update("jax_enable_x64", True)
