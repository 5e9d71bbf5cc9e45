"""Tests of the atmosphere models: table values, interpolation accuracy, gradients, range errors."""

import json
import socket

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pymsis
import pytest
from scipy.interpolate import CubicSpline

import nanosat_jax  # noqa: F401  (enables float64)
from nanosat_jax import atmosphere
from nanosat_jax.atmosphere import NRLMSIS, USSA76

# Curtis's table, typed in again here rather than imported, so a transcription slip would show.
BASE_KM = [0, 25, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120, 130, 140,
           150, 180, 200, 250, 300, 350, 400, 450, 500, 600, 700, 800, 900, 1000]  # fmt: skip
RHO = [1.225, 4.008e-2, 1.841e-2, 3.996e-3, 1.027e-3, 3.097e-4, 8.283e-5, 1.846e-5, 3.416e-6,
       5.606e-7, 9.708e-8, 2.222e-8, 8.152e-9, 3.831e-9, 2.076e-9, 5.194e-10, 2.541e-10,
       6.073e-11, 1.916e-11, 7.014e-12, 2.803e-12, 1.184e-12, 5.215e-13, 1.137e-13, 3.070e-14,
       1.136e-14, 5.759e-15, 3.561e-15]  # fmt: skip
SCALE_KM = [7.310, 6.427, 6.546, 7.360, 8.342, 7.583, 6.661, 5.927, 5.533, 5.703, 6.782, 9.973,
            13.243, 16.322, 21.652, 27.974, 34.934, 43.342, 49.755, 54.513, 58.019, 60.980,
            65.654, 76.377, 100.587, 147.203, 208.020]  # fmt: skip

DATE = "2021-06-01T06:00:00"
LATS = np.arange(-85.0, 90.0, 10.0)
LONS = np.arange(0.0, 360.0, 15.0)


@pytest.fixture(scope="module")
def msis_global():
    return NRLMSIS(f107=180.0, f107a=160.0, ap=12.0, date=DATE)


@pytest.fixture(scope="module")
def msis_point():
    return NRLMSIS(f107=70.0, f107a=75.0, ap=4.0, date=DATE, lat=45.0, lon=10.0)


def direct_msis(alts_km, f107, f107a, ap, lats, lons):
    """Cos(lat)-weighted mean of pymsis mass density over the lat/lon grid, kg/m³."""
    out = pymsis.calculate(
        np.datetime64(DATE), lons, lats, alts_km, f107s=[f107], f107as=[f107a], aps=[[ap] * 7]
    )
    rho = out[0, ..., pymsis.Variable.MASS_DENSITY].astype(float)
    w = np.cos(np.radians(lats))
    return (rho * w[None, :, None]).sum(axis=(0, 1)) / (w.sum() * len(lons))


def off_grid_km(lo, hi, n, seed):
    """Altitudes (km) exactly representable in float32, as pymsis rounds its inputs to it."""
    alts = np.random.default_rng(seed).uniform(lo, hi, n).astype(np.float32).astype(float)
    assert np.all(np.abs(alts * 2 - np.round(alts * 2)) > 1e-3)  # not on the 0.5 km grid
    return alts


# --- USSA76 -----------------------------------------------------------------------------------


@pytest.mark.parametrize("smooth", [True, False])
def test_ussa76_table_values_at_bases(smooth):
    *rho, top = np.asarray(USSA76(smooth=smooth).density(1e3 * np.array(BASE_KM)))  # one compiled call
    np.testing.assert_allclose(rho, RHO[:-1], rtol=1e-14)
    # 1000 km: the table law continues the 900 km band; the smooth profile takes the entry.
    expected = RHO[-1] if smooth else RHO[-2] * np.exp(-100 / SCALE_KM[-1])
    np.testing.assert_allclose(top, expected, rtol=1e-14)


def test_ussa76_named_values():
    atm = USSA76(smooth=False)
    np.testing.assert_allclose(atm.density(300e3), 1.916e-11, rtol=1e-14)
    np.testing.assert_allclose(atm.density(400e3), 2.803e-12, rtol=1e-14)
    np.testing.assert_allclose(atm.scale_height(320e3), 49.755e3, rtol=1e-12)
    np.testing.assert_allclose(atm.scale_height(420e3), 58.019e3, rtol=1e-12)


def test_ussa76_exact_law_between_bases():
    rng = np.random.default_rng(1)
    for i in range(len(SCALE_KM)):
        z_km = rng.uniform(BASE_KM[i], BASE_KM[i + 1], 5)
        expected = RHO[i] * np.exp(-(z_km - BASE_KM[i]) / SCALE_KM[i])
        np.testing.assert_allclose(USSA76(smooth=False).density(1e3 * z_km), expected, rtol=1e-13)


def test_ussa76_smooth_deviation_bound_and_monotone():
    H = np.linspace(0.0, 1e6, 200_001)
    smooth, exact = USSA76().density(H), USSA76(smooth=False).density(H)
    deviation = np.max(np.abs(np.asarray(smooth / exact) - 1))
    assert deviation <= atmosphere.USSA76_SMOOTH_MAX_DEVIATION
    assert deviation > 0.5 * atmosphere.USSA76_SMOOTH_MAX_DEVIATION  # the bound is not slack
    for rho in (smooth, exact):
        assert np.all(np.diff(np.asarray(rho)) < 0)
    assert np.all(np.asarray(jax.jit(jax.vmap(jax.grad(USSA76().density)))(H)) < 0)


def test_ussa76_smooth_has_continuous_derivative_at_bases():
    d = jax.jit(jax.vmap(jax.grad(USSA76().density)))
    bases = 1e3 * np.array(BASE_KM[1:-1], dtype=float)
    np.testing.assert_allclose(d(np.nextafter(bases, -np.inf)), d(bases), rtol=1e-9)
    # The table law's derivative jumps (at 150 km by the ratio of the adjacent scale heights).
    exact = jax.grad(USSA76(smooth=False).density)
    ratio = exact(np.nextafter(150e3, -np.inf)) / exact(150e3)
    np.testing.assert_allclose(ratio, 21.652 / 16.322, rtol=1e-3)


# --- NRLMSIS ----------------------------------------------------------------------------------


def test_msis_global_matches_direct_pymsis(msis_global):
    alts_km = np.concatenate([off_grid_km(80, 130, 30, 2), off_grid_km(130, 1000, 50, 3)])
    grid_km = np.array([80.0, 100.0, 250.5, 1000.0])
    rho = np.asarray(msis_global.density(1e3 * np.concatenate([alts_km, grid_km])))  # one compiled call
    expected = direct_msis(alts_km, 180.0, 160.0, 12.0, LATS, LONS)
    np.testing.assert_allclose(rho[: alts_km.size], expected, rtol=1e-6)
    # On the grid it is the tabulated value itself.
    np.testing.assert_allclose(
        rho[alts_km.size :],
        direct_msis(grid_km, 180.0, 160.0, 12.0, LATS, LONS),
        rtol=1e-13,
    )


def test_msis_point_matches_direct_pymsis(msis_point):
    # A single NRLMSIS column carries ~1e-6 (at most ~5e-6) relative single-precision noise,
    # which no smooth profile can follow; 1e-5 is that noise floor, not interpolation error.
    alts_km = off_grid_km(80, 1000, 60, 4)
    expected = direct_msis(alts_km, 70.0, 75.0, 4.0, np.array([45.0]), np.array([10.0]))
    np.testing.assert_allclose(msis_point.density(1e3 * alts_km), expected, rtol=1e-5)


def test_msis_solar_activity_raises_density(msis_point):
    quiet = msis_point.density(400e3)
    active = NRLMSIS(f107=250.0, f107a=250.0, ap=4.0, date=DATE, lat=45.0, lon=10.0)
    assert active.density(400e3) > 3 * quiet


def test_msis_spline_is_scipy_not_a_knot(msis_global):
    knots, log_rho = np.asarray(msis_global.knots), np.asarray(msis_global.log_rho)
    spline = CubicSpline(knots, log_rho, bc_type="not-a-knot")
    np.testing.assert_allclose(msis_global.slopes, spline(knots, 1), rtol=1e-9, atol=1e-15)
    H = np.linspace(80e3, 1000e3, 10_007)
    np.testing.assert_allclose(np.log(msis_global.density(H)), spline(H), rtol=1e-12)


def test_msis_never_fetches_space_weather(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("network or space-weather lookup attempted")

    monkeypatch.setattr(pymsis.msis, "get_f107_ap", refuse)
    monkeypatch.setattr(socket.socket, "connect", refuse)
    atm = NRLMSIS(f107=100.0, f107a=100.0, ap=5.0, h_min=300e3, h_max=320e3)
    assert np.isfinite(atm.density(310e3))


def test_msis_rejects_bad_inputs():
    with pytest.raises(ValueError, match="lat and lon"):
        NRLMSIS(100.0, 100.0, 4.0, lat=10.0)
    with pytest.raises(ValueError, match="f107"):
        NRLMSIS(float("nan"), 100.0, 4.0)
    with pytest.raises(ValueError, match="h_min"):
        NRLMSIS(100.0, 100.0, 4.0, h_min=500e3, h_max=400e3)


# --- Both models: gradients, range errors, provenance -----------------------------------------


@pytest.fixture(params=["ussa76", "ussa76_exact", "msis"])
def model(request, msis_global):
    return {"ussa76": USSA76(), "ussa76_exact": USSA76(smooth=False), "msis": msis_global}[
        request.param
    ]


def test_grad_matches_central_differences(model):
    # Off every knot by more than the 1 m step, so the difference never straddles a knot.
    H = np.array([95_123.4, 151_234.5, 287_654.3, 433_210.9, 777_777.7, 912_345.6])
    step = 1.0
    fd = (np.asarray(model.density(H + step)) - np.asarray(model.density(H - step))) / (2 * step)
    grad = jax.vmap(jax.grad(model.density))(H)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)
    # jax.jit needs a closure: a module holding arrays is not hashable as a jitted callable.
    jitted = jax.jit(jax.vmap(jax.grad(lambda h: model.density(h))))(H)
    filtered = eqx.filter_jit(lambda atm, h: jax.vmap(jax.grad(atm.density))(h))(model, H)
    for g in (jitted, filtered):
        np.testing.assert_allclose(g, fd, rtol=1e-6)
        np.testing.assert_allclose(g, grad, rtol=1e-12)  # only XLA's reassociation differs
    np.testing.assert_allclose(model.scale_height(H), -np.asarray(model.density(H)) / np.asarray(grad), rtol=1e-12)


def test_density_broadcasts(model):
    H = np.linspace(100e3, 900e3, 12).reshape(3, 4)
    rho = model.density(H)
    assert rho.shape == (3, 4) and rho.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(rho)[1, 2], model.density(H[1, 2]), rtol=1e-15)
    assert model.scale_height(H).shape == (3, 4)


def test_out_of_range_raises_or_is_nan_under_jit(model):
    name = type(model).__name__
    jitted = jax.jit(lambda h: model.density(h))
    filtered = eqx.filter_jit(lambda atm, h: atm.density(h))
    jitted_grad = jax.jit(jax.vmap(jax.grad(lambda h: model.density(h))))
    for bad in (model.h_min - 1.0, -1.0, model.h_max + 1.0, np.nan):
        with pytest.raises(ValueError, match=f"{name}.*altitude"):
            model.density(bad)
        with pytest.raises(ValueError, match=name):
            model.scale_height(bad)
        H = jnp.array([300e3, bad])
        with pytest.raises(ValueError, match=name):
            model.density(H)
        # Traced: NaN where out of range (never a plausible density), the valid element intact.
        for out in (jitted(H), filtered(model, H), jitted_grad(H)):
            out = np.asarray(out)
            assert np.isnan(out[1]) and np.isfinite(out[0])
        np.testing.assert_allclose(np.asarray(jitted(H))[0], float(model.density(300e3)), rtol=1e-14)
    # The range ends themselves are valid.
    ends = jnp.array([model.h_min, model.h_max])
    assert np.all(np.isfinite(np.asarray(jitted(ends))))
    assert np.all(np.isfinite(np.asarray(jitted_grad(ends))))


def test_describe_round_trips_json(model):
    info = model.describe()
    assert json.loads(json.dumps(info)) == info
    assert info["h_min_m"] == model.h_min and info["h_max_m"] == model.h_max


def test_describe_names_inputs(msis_point):
    info = msis_point.describe()
    assert info["model"] == "NRLMSIS 2.1"
    assert (info["f107_sfu"], info["f107a_sfu"], info["ap"]) == (70.0, 75.0, 4.0)
    assert info["date_utc"] == DATE
    assert info["location"] == {"lat_deg": 45.0, "lon_deg": 10.0}
    assert USSA76(smooth=False).describe()["smooth"] is False
