"""Tests of space_weather: the CelesTrak file reader, indices by date, NRLMSIS from the file, the
per-sample density table and solar activity as a random input of the descent study.

References are independent: the sample file parsed by ``numpy.genfromtxt`` and by pymsis's own
reader (``pymsis.utils.get_f107_ap``), direct ``pymsis.calculate`` global means, scipy's
not-a-knot ``CubicSpline`` and ``truncnorm``, and central differences.
The sample file (tests/data) holds real CelesTrak rows 2000-03-01..2000-08-31 (see its header).
"""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pymsis
import pytest
from pymsis import utils as pymsis_utils
from scipy.interpolate import CubicSpline
from scipy.stats import truncnorm

import nanosat_jax  # noqa: F401  (enables float64)
from nanosat_jax import monte_carlo, presets, sampling, space_weather
from nanosat_jax.atmosphere import NRLMSIS
from nanosat_jax.space_weather import DensityTable, SolarActivity, SpaceWeather

SAMPLE = Path(__file__).parent / "data" / "sw_celestrak_2000_03_08.csv"
LATS = np.arange(-85.0, 90.0, 10.0)
LONS = np.arange(0.0, 360.0, 15.0)


def table_rows():
    """The sample file parsed independently of the library."""
    header = sum(1 for line in SAMPLE.read_text().splitlines() if line.startswith("#"))
    return np.genfromtxt(SAMPLE, delimiter=",", names=True, skip_header=header, dtype=None, encoding="utf-8")


def direct_global_log_rho(date, alts_km, f107, f107a, ap):
    """log of the cos(lat)-weighted mean pymsis mass density (kg/m³, variable 0) over lat/lon."""
    assert pymsis.Variable.MASS_DENSITY == 0
    out = pymsis.calculate(np.datetime64(date), LONS, LATS, np.asarray(alts_km, float),
                           f107s=[f107], f107as=[f107a], aps=[[ap] * 7], version=2.1)  # fmt: skip
    w = np.cos(np.radians(LATS))
    rho = (out[0, ..., 0].astype(float) * w[None, :, None]).sum(axis=(0, 1)) / (w.sum() * LONS.size)
    return np.log(rho)


def write_variant(tmp_path, edit):
    """A copy of the sample file with ``edit(lines)`` applied to its lines (header included)."""
    lines = SAMPLE.read_text().splitlines()
    path = tmp_path / "variant.csv"
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


def replace_field(lines, date, column, value):
    header = next(line for line in lines if line.startswith("DATE")).split(",")
    j = header.index(column)
    out = []
    for line in lines:
        if line.startswith(date):
            fields = line.split(",")
            fields[j] = value
            line = ",".join(fields)
        out.append(line)
    return out


@eqx.filter_jit
def _weights(table, f107, f107a, ap):
    """``table.weights(f107, f107a, ap)`` as one compiled program (not an eager dispatch per operation)."""
    return table.weights(f107, f107a, ap)


@eqx.filter_jit
def _density(table, f107, f107a, ap, H):
    """``table.at(f107, f107a, ap).density(H)`` (kg/m³, H in m) as one compiled program."""
    return table.at(f107, f107a, ap).density(H)


@pytest.fixture(scope="module")
def sw():
    return SpaceWeather.from_csv(SAMPLE)


# --- the file --------------------------------------------------------------------------------


def test_reader_matches_independent_parse(sw):
    rows = table_rows()
    np.testing.assert_array_equal(sw.dates, rows["DATE"].astype("datetime64[D]"))
    np.testing.assert_array_equal(sw.f107_obs, rows["F107_OBS"])
    np.testing.assert_array_equal(sw.f107_obs_center81, rows["F107_OBS_CENTER81"])
    np.testing.assert_array_equal(sw.ap_avg, rows["AP_AVG"])
    np.testing.assert_array_equal(sw.f107_type, rows["F107_DATA_TYPE"])
    assert sw.dates.size == 184


def test_indices_match_pymsis_reader(sw, tmp_path, monkeypatch):
    # pymsis's own reader of the same rows (it takes no comment lines) is the reference.
    plain = write_variant(tmp_path, lambda lines: [x for x in lines if not x.startswith("#")])
    monkeypatch.setattr(pymsis_utils, "_SPACE_WEATHER", pymsis_utils._SpaceWeatherState(plain))
    dates = ["2000-03-02", "2000-04-06T00:00", "2000-04-07T13:30", "2000-07-15T12:00", "2000-08-31T21:00"]
    f107, f107a, ap = pymsis_utils.get_f107_ap(np.array(dates, dtype="datetime64[m]"))
    for k, date in enumerate(dates):
        assert sw.indices(date) == pytest.approx((f107[k], f107a[k], ap[k, 0]), rel=0, abs=0)
        assert space_weather.indices(SAMPLE, date) == sw.indices(date)


def test_indices_by_date_named_values(sw):
    # 2000-07-15 (the Bastille-day storm): F10.7 of 07-14, F10.7a and Ap of 07-15, from the rows.
    rows = table_rows()
    day = np.flatnonzero(rows["DATE"] == "2000-07-15")[0]
    expected = (rows["F107_OBS"][day - 1], rows["F107_OBS_CENTER81"][day], rows["AP_AVG"][day])
    assert sw.indices(np.datetime64("2000-07-15T18:00")) == expected
    assert expected[2] == 164


@pytest.mark.parametrize("date", ["2000-03-01", "2000-02-10", "2000-09-01T00:00"])
def test_date_outside_file(sw, date):
    with pytest.raises(ValueError, match=r"outside \[2000-03-02, 2000-08-31\]"):
        sw.indices(date)


def test_missing_and_flagged_values_are_not_used(tmp_path):
    path = write_variant(tmp_path, lambda x: replace_field(replace_field(x, "2000-05-10", "AP_AVG", ""),
                                                           "2000-06-01", "F10.7_OBS", "999"))  # fmt: skip
    weather = SpaceWeather.from_csv(path)
    assert np.isnan(weather.ap_avg[weather.dates == np.datetime64("2000-05-10")][0])
    with pytest.raises(ValueError, match=r"AP_AVG of 2000-05-10 .* missing"):
        weather.indices("2000-05-10")
    # F10.7 of 06-01 serves 06-02.
    with pytest.raises(ValueError, match=r"F10.7_OBS of 2000-06-01 is 999, outside \[50, 400\]"):
        weather.indices("2000-06-02")
    weather.indices("2000-06-01")
    history = weather.history()
    days = set(history["dates"].astype(str))
    assert {"2000-05-10", "2000-06-02", "2000-03-01"}.isdisjoint(days)
    assert len(days) == 184 - 3


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda x: [line.replace("F10.7_OBS_CENTER81", "CENTER") for line in x], r"missing columns \['F10.7_OBS_CENTER81'\]"),
        (lambda x: replace_field(x, "2000-04-02", "DATE", "2000-4-2x"), r"DATE = '2000-4-2x' is not a YYYY-MM-DD date"),
        (lambda x: replace_field(x, "2000-04-02", "F10.7_OBS", "abc"), r"F10.7_OBS = 'abc' is not a number"),
        (lambda x: [line for line in x if not line.startswith("2000-04-02")], r"DATE = 2000-04-03 does not follow 2000-04-01"),
        (lambda x: [line + ",1" if line.startswith("2000-04-02") else line for line in x], r"32 fields, the header has 31"),
        (lambda x: [line for line in x if line.startswith("#")], r"no header line"),
    ],
)
def test_malformed_file(tmp_path, edit, match):
    with pytest.raises(ValueError, match=match):
        SpaceWeather.from_csv(write_variant(tmp_path, edit))


def test_nrlmsis_from_file_matches_direct_pymsis(sw):
    date = "2000-04-07T06:00"
    atm = NRLMSIS.from_space_weather(SAMPLE, date, h_min=200e3, h_max=400e3)
    rows = table_rows()
    day = np.flatnonzero(rows["DATE"] == "2000-04-07")[0]
    f107, f107a, ap = rows["F107_OBS"][day - 1], rows["F107_OBS_CENTER81"][day], rows["AP_AVG"][day]
    alts_km = np.array([200.0, 250.5, 333.0, 400.0])  # on the table's knots (exact in float32)
    expected = direct_global_log_rho(date, alts_km, f107, f107a, ap)
    np.testing.assert_allclose(np.log(atm.density(alts_km * 1e3)), expected, rtol=0, atol=1e-12)
    record = atm.describe()
    assert (record["f107_sfu"], record["f107a_sfu"], record["ap"]) == (f107, f107a, ap)
    assert record["space_weather"]["file"] == str(SAMPLE)
    assert record["space_weather"]["day"] == "2000-04-07"
    assert record["space_weather"]["f107"] == "F10.7_OBS of 2000-04-06"
    # A SpaceWeather object gives the same profile as its path.
    same = NRLMSIS.from_space_weather(sw, date, h_min=200e3, h_max=400e3)
    np.testing.assert_array_equal(same.log_rho, atm.log_rho)


# --- the per-sample density table -------------------------------------------------------------


@pytest.mark.parametrize("k", [2, 3, 5])
def test_table_weights_are_the_not_a_knot_spline(k):
    """Along an axis of k nodes the table's weights interpolate any node values y by the
    not-a-knot cubic spline in ln F10.7a (for 3 nodes the parabola, for 2 the straight line)."""
    law = SolarActivity.lognormal(median_f107=140.0, sigma_log=0.25, ap=12.0)
    template = NRLMSIS(100.0, 100.0, 0.0, date="2000-06-21T12:00")
    table = DensityTable(law, template, h_min=300e3, h_max=320e3, nodes=(k, 1, 1))
    nodes = np.log(table.node_values[0])
    y = np.random.default_rng(10 + k).normal(size=k)
    f107 = np.exp(np.linspace(nodes[0], nodes[-1], 41))
    got = np.asarray(_weights(table, f107, f107, np.full(41, 12.0))) @ y  # the other two axes: one node each
    x = np.log(f107)
    expected = np.interp(x, nodes, y) if k == 2 else CubicSpline(nodes, y, bc_type="not-a-knot")(x)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_lognormal_table_default_nodes_vs_direct_pymsis():
    law = SolarActivity.lognormal(median_f107=140.0, sigma_log=0.25, ap=12.0)
    template = NRLMSIS(100.0, 100.0, 0.0, date="2000-06-21T12:00")
    table = DensityTable(law, template, h_min=250e3, h_max=400e3)
    assert [len(v) for v in table.node_values] == [11, 1, 1]
    f107 = np.array([61.3, 97.2, 140.0, 171.9, 255.5, 372.1])
    assert np.all((f107 > law.f107_range[0]) & (f107 < law.f107_range[1]))
    alts_km = np.array([250.0, 320.5, 400.0])
    got = np.log(_density(table, f107, f107, np.full(6, 12.0), alts_km[:, None] * 1e3))
    expected = np.stack([direct_global_log_rho(template.date, alts_km, f, f, 12.0) for f in f107], axis=1)
    # Default spacing 0.2 in ln F10.7a: measured 5.6e-4 here, 9e-4 at worst over the support.
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-3)


@pytest.fixture(scope="module")
def history_table(sw):
    law = SolarActivity.from_history(sw)
    template = NRLMSIS(100.0, 100.0, 0.0, date="2000-07-15")
    return law, DensityTable(law, template, h_min=300e3, h_max=400e3, nodes=(3, 5, 5))


def test_history_table_off_grid_vs_direct_pymsis(history_table):
    law, table = history_table
    support = law.support()
    rng = np.random.default_rng(3)
    f107, f107a, ap = (rng.uniform(*support[k], 8) for k in ("f107", "f107a", "ap"))
    alts_km = np.array([300.0, 350.0, 400.0])
    # A node of the table as a ninth sample and 312 km as a fourth height: one call, one program.
    a, f, p = (v[1] for v in table.node_values)
    rho = np.asarray(_density(table, np.append(f107, f), np.append(f107a, a), np.append(ap, p),
                              np.append(alts_km, 312.0)[:, None] * 1e3))
    expected = np.stack([direct_global_log_rho("2000-07-15", alts_km, *v) for v in zip(f107, f107a, ap)], axis=1)
    # 3 × 5 × 5 nodes over the file's support (F10.7a 173-196 sfu, F10.7 127-315 sfu, Ap 2-164):
    # measured 9e-4 in log ρ at such points (1.5e-3 at the file's own extreme days; with the
    # default 3 × 6 × 7 nodes 1.7e-4 and 2e-4).
    np.testing.assert_allclose(np.log(rho[:3, :8]), expected, rtol=0, atol=1.5e-3)
    # At a node the interpolant is the node's own NRLMSIS profile.
    node = NRLMSIS(f, a, p, "2000-07-15", h_min=300e3, h_max=400e3)
    np.testing.assert_allclose(rho[3, 8], node.density(312e3), rtol=1e-12)


def test_density_gradient_in_indices_vs_central_differences(history_table):
    _, table = history_table
    x0 = np.array([200.0, 185.0, 30.0])
    log_rho = lambda x: jnp.log(table.at(x[0], x[1], x[2]).density(jnp.array([[350e3]]))[0, 0])  # noqa: E731
    # Value and gradient from one compiled program (the differences take its values).
    value_and_grad = jax.jit(jax.value_and_grad(log_rho))
    grad = value_and_grad(x0)[1]
    for j, h in enumerate([0.05, 0.05, 0.01]):
        e = h * np.eye(3)[j]
        fd = (value_and_grad(x0 + e)[0] - value_and_grad(x0 - e)[0]) / (2 * h)
        np.testing.assert_allclose(grad[j], fd, rtol=1e-5, atol=1e-9)


def test_table_rejects_indices_outside(history_table):
    _, table = history_table
    with pytest.raises(ValueError, match=r"outside the table's F10.7a in \[173.5, 196.4\] sfu.*got \(F10.7, F10.7a, Ap\) = \(150.0, 150.0, 10.0\)"):
        table.at(150.0, 150.0, 10.0)
    # Traced (inside a study's compiled block): NaN density and NaN derivative there, the
    # in-range sample untouched.
    H = jnp.asarray(300e3)

    def total(f):
        rho = table.at(f, f, jnp.full(2, 10.0)).density(H)
        return rho.sum(), rho

    # Density and derivative from one compiled program.
    (_, rho), d = jax.jit(jax.value_and_grad(total, has_aux=True))(jnp.asarray([150.0, 180.0]))
    assert np.isnan(np.asarray(rho)[..., 0]).all() and np.isfinite(np.asarray(rho)[..., 1]).all()
    assert np.isnan(np.asarray(d)[0]) and np.isfinite(np.asarray(d)[1])


# --- the random laws --------------------------------------------------------------------------


def test_lognormal_moments_against_truncated_normal():
    median, sigma = 130.0, 0.3
    law = SolarActivity.lognormal(median_f107=median, sigma_log=sigma, ap=20.0, f107_range=(70.0, 300.0))
    n = 40_000
    f107, f107a, ap = (np.asarray(v) for v in law.sample(jax.random.PRNGKey(5), n))
    np.testing.assert_array_equal(f107, f107a)
    np.testing.assert_array_equal(ap, 20.0)
    assert f107.min() >= 70.0 and f107.max() <= 300.0
    lo, hi = (np.log(70.0) - np.log(median)) / sigma, (np.log(300.0) - np.log(median)) / sigma
    z = truncnorm(lo, hi)
    mean_log, sd_log = np.log(median) + sigma * z.mean(), sigma * z.std()
    assert abs(np.log(f107).mean() - mean_log) < 4 * sd_log / np.sqrt(n)
    mean = z.expect(lambda t: median * np.exp(sigma * t))
    sd = np.sqrt(z.expect(lambda t: (median * np.exp(sigma * t) - mean) ** 2))
    assert abs(f107.mean() - mean) < 4 * sd / np.sqrt(n)
    assert abs(np.log(f107).std() - sd_log) < 4 * sd_log / np.sqrt(2 * n)


def test_lognormal_draws_differentiable_in_median_and_sigma():
    # Reparametrized draws: d(mean log-density at 350 km)/d(median, σ) against central differences.
    law = SolarActivity.lognormal(median_f107=140.0, sigma_log=0.25, ap=12.0, f107_range=(60.0, 330.0))
    table = DensityTable(law, NRLMSIS(100.0, 100.0, 0.0, date="2000-06-21T12:00"), h_min=340e3, h_max=360e3)
    key = jax.random.PRNGKey(8)

    def mean_log_rho(theta):
        drawn = eqx.tree_at(lambda m: (m.median_f107, m.sigma_log), law, (theta[0], theta[1]))
        f107, f107a, ap = drawn.sample(key, 64)
        return jnp.mean(jnp.log(table.at(f107, f107a, ap).density(jnp.array([[350e3]]))))

    # Value and gradient from one compiled program (the differences take its values).
    value_and_grad = jax.jit(jax.value_and_grad(mean_log_rho))
    theta = np.array([140.0, 0.25])
    grad = value_and_grad(theta)[1]
    for j, h in enumerate([1e-3, 1e-6]):
        e = h * np.eye(2)[j]
        fd = (value_and_grad(theta + e)[0] - value_and_grad(theta - e)[0]) / (2 * h)
        np.testing.assert_allclose(grad[j], fd, rtol=1e-6)
    assert grad[0] > 0


def test_history_draws_are_rows_resampled_uniformly(sw):
    law = SolarActivity.from_history(sw, start="2000-04-01", end="2000-04-30")
    h = sw.history("2000-04-01", "2000-04-30")
    assert h["dates"].size == 30
    n = 30_000
    f107, f107a, ap = (np.asarray(v) for v in law.sample(jax.random.PRNGKey(2), n))
    rows = {(a, b, c) for a, b, c in zip(h["f107"], h["f107a"], h["ap"])}
    assert set(zip(f107, f107a, ap)) <= rows
    assert abs(ap.mean() - h["ap"].mean()) < 4 * h["ap"].std() / np.sqrt(n)
    counts = np.array([np.sum(f107a == v) for v in np.unique(h["f107a"])])
    assert counts.sum() == n and counts.min() > 0


def test_same_key_same_draws_and_states_unchanged():
    key = jax.random.PRNGKey(11)
    law = SolarActivity.lognormal(150.0, 0.2)
    a, b = law.sample(key, 100), law.sample(key, 100)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], law.sample(jax.random.PRNGKey(12), 100)[0])
    sampler = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)), alpha0=np.deg2rad(1.0))
    drawn = space_weather.WithActivity(sampler, law).sample(key, 100)
    plain = sampler.sample(key, 100)
    for x, y in zip(jax.tree.leaves(drawn.states), jax.tree.leaves(plain)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(drawn.f107, law.sample(jax.random.fold_in(key, space_weather.ACTIVITY_STREAM), 100)[0])


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: SolarActivity.lognormal(median_f107=30.0, sigma_log=0.2), r"median_f107 = 30 is outside \[50, 400\] sfu"),
        (lambda: SolarActivity.lognormal(median_f107=150.0, sigma_log=-0.1), r"sigma_log = -0.1 is outside \[0, 2\]"),
        (lambda: SolarActivity.lognormal(median_f107=150.0, sigma_log=0.2, ap=450.0), r"ap = 450 is outside \[0, 400\]"),
        (lambda: SolarActivity.lognormal(150.0, 0.2, f107_range=(40.0, 200.0)), r"f107_range\[0\] = 40 is outside \[50, 150\] sfu"),
        (lambda: SolarActivity.fixed(f107=420.0, f107a=150.0, ap=10.0), r"f107 = 420 is outside \[50, 400\] sfu"),
        (lambda: SolarActivity.fixed(f107=150.0, f107a=150.0, ap=-1.0), r"ap = -1 is outside \[0, 400\]"),
    ],
)
def test_bad_laws(build, match):
    with pytest.raises(ValueError, match=match):
        build()


# --- the descent study ------------------------------------------------------------------------

SAT = presets.samsat_qb50_like()
SAMPLER = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)), alpha0=np.deg2rad(1.0))
GRID = dict(H0=380e3, H_end=300e3, dH=4e3, report_heights=(380e3, 300e3))


def test_degenerate_law_study_equals_fixed_nrlmsis_study(tmp_path):
    key = jax.random.PRNGKey(4)
    fixed = NRLMSIS(170.0, 160.0, 25.0, date="2000-05-01")
    plain = monte_carlo.descent_study(SAT, SAMPLER, key, 64, atmosphere=fixed, progress=False, **GRID)
    drawn = monte_carlo.descent_study(SAT, SAMPLER, key, 64, atmosphere=NRLMSIS(100.0, 100.0, 0.0, date="2000-05-01"),
                                      progress=False, solar_activity=SolarActivity.fixed(170.0, 160.0, 25.0), **GRID)  # fmt: skip
    for name in ("alpha_max", "beta_bar", "lifetime"):
        np.testing.assert_allclose(drawn.samples[name], plain.samples[name], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(drawn.samples["f107"], 170.0)
    np.testing.assert_array_equal(drawn.samples["f107a"], 160.0)
    np.testing.assert_array_equal(drawn.samples["ap"], 25.0)
    assert drawn.provenance["inputs"]["solar_activity"]["law"] == "fixed"
    assert "solar_activity" not in plain.provenance["inputs"]
    saved = np.load(drawn.save(tmp_path) / "samples.npz")
    assert {"f107", "f107a", "ap"} <= set(saved.files)
    with pytest.raises(ValueError, match=r"solar_activity needs atmosphere=NRLMSIS\(\.\.\.\).*got USSA76"):
        monte_carlo.descent_study(SAT, SAMPLER, key, 64, progress=False, solar_activity=SolarActivity.fixed(170.0, 160.0, 25.0), **GRID)


def test_higher_f107_gives_shorter_lifetime():
    law = SolarActivity.lognormal(median_f107=150.0, sigma_log=0.3, ap=15.0)
    table = DensityTable(law, NRLMSIS(100.0, 100.0, 0.0, date="2000-05-01"), h_min=300e3, h_max=380e3)
    f107 = np.array([75.0, 100.0, 130.0, 170.0, 220.0, 300.0])
    # One separation state for all: the first of 100 draws, the batch test_same_key_same_draws_and_states_unchanged
    # draws too (one compiled sampler for both).
    state = SAMPLER.sample(jax.random.PRNGKey(0), 100)
    states = jax.tree.map(lambda x: np.repeat(np.asarray(x)[:1], f107.size, axis=0), state)
    heights = np.arange(380e3, 299e3, -4e3)
    drawn = space_weather.DrawnStates(states, f107, f107, np.full(6, 15.0))
    # The study's block function with the drawn indices: table.at inside the compiled program.
    out = eqx.filter_jit(space_weather.descent_outputs_drawn)(SAT, drawn, heights, table)
    lifetime = np.asarray(out["time"][:, -1])
    assert np.all(np.diff(lifetime) < 0)
    assert lifetime[0] > 3 * lifetime[-1]


# --- TOML configuration -----------------------------------------------------------------------


def write_toml(tmp_path, text):
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


def test_config_space_weather_and_solar_activity(tmp_path):
    from nanosat_jax import config

    cfg = config.load(write_toml(tmp_path, f"""
[atmosphere]
model = "NRLMSIS"
space_weather = "{SAMPLE}"
date = "2000-07-15T12:00"

[descent]
solar_activity = {{ law = "history", file = "{SAMPLE}", start = "2000-07-01", end = "2000-07-31" }}
"""))
    atm = config.atmosphere(cfg)
    rows = table_rows()
    day = np.flatnonzero(rows["DATE"] == "2000-07-15")[0]
    assert (atm.f107, atm.f107a, atm.ap) == (rows["F107_OBS"][day - 1], rows["F107_OBS_CENTER81"][day], rows["AP_AVG"][day])
    assert atm.describe()["space_weather"]["day"] == "2000-07-15"
    law = config.solar_activity(cfg)
    july = (rows["DATE"] >= "2000-07-01") & (rows["DATE"] <= "2000-07-31")
    np.testing.assert_array_equal(law.ap, rows["AP_AVG"][july])
    np.testing.assert_array_equal(law.f107, rows["F107_OBS"][np.flatnonzero(july) - 1])
    assert config.solar_activity(config.load()) is None
    cfg["descent"]["solar_activity"] = {"law": "lognormal", "median_f107": 120.0, "sigma_log": 0.2, "ap": 9.0}
    law = config.solar_activity(cfg)
    assert (float(law.median_f107), float(law.sigma_log), law.ap) == (120.0, 0.2, 9.0)


@pytest.mark.parametrize(
    "atmosphere, descent, match",
    [
        (f'model = "NRLMSIS"\nspace_weather = "{SAMPLE}"\ndate = "2000-07-15"\nf107 = 150', "", r"needs date and no \['f107'\]"),
        (f'model = "NRLMSIS"\nspace_weather = "{SAMPLE}"', "", r"needs date"),
        (f'model = "NRLMSIS"\nspace_weather = "{SAMPLE}"\ndate = "2001-01-01"', "", r"date 2001-01-01 is outside"),
        ('model = "USSA76"', 'solar_activity = { law = "gamma" }', r"law must be one of \['fixed', 'history', 'lognormal'\], got 'gamma'"),
        ('model = "USSA76"', 'solar_activity = { law = "fixed", f107 = 150 }', r"needs \['ap', 'f107a'\]"),
        ('model = "USSA76"', 'solar_activity = { law = "lognormal", median = 150 }', r"unknown keys \['median'\]"),
        ('model = "USSA76"', 'solar_activity = { law = "lognormal", median_f107 = 500, sigma_log = 0.1 }', r"median_f107 = 500 is outside \[50, 400\] sfu"),
    ],
)
def test_config_bad_space_weather_keys(tmp_path, atmosphere, descent, match):
    from nanosat_jax import config

    cfg = config.load(write_toml(tmp_path, f"[atmosphere]\n{atmosphere}\n\n[descent]\n{descent}\n"))
    with pytest.raises(ValueError, match=match):
        config.atmosphere(cfg)
        config.solar_activity(cfg)
