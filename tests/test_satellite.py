"""Satellite pytree: validation, gradients reaching every field, the box constructor, presets."""

import jax
import numpy as np
import pytest

from nanosat_jax import Satellite, aero
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.presets import samsat_qb50_like

GOOD = dict(mass=2.0, Jx=3e-3, Jn=2e-2, S=0.01, l=0.34, m0=-0.2, ballistic_coeffs=[0.03, -0.01])


@pytest.mark.parametrize(
    "field, value",
    [
        ("mass", 0.0), ("mass", -1.0), ("Jx", 0.0), ("Jn", -2e-2), ("S", 0.0), ("l", -0.1),
        ("m0", 0.0), ("m0", 0.1), ("Jx", 5e-2), ("mass", np.nan), ("m0", np.inf),
        ("ballistic_coeffs", [0.03, np.nan]), ("ballistic_coeffs", []), ("mass", [1.0, 2.0]),
    ],
)
def test_invalid_fields_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        Satellite(**{**GOOD, field: value})


def test_valid_satellite_and_grad_reaches_every_field():
    sat = Satellite(**GOOD)
    atm = USSA76()

    def loss(s):
        # a(H) β(α) m + ι: every field enters (ι = Jx/Jn is the rigid-body inertia ratio).
        return s.restoring_coefficient(350e3, atm) * s.ballistic_coefficient(0.3) * s.mass * 1e6 + s.Jx / s.Jn

    grads = jax.grad(loss)(sat)
    assert grads.ballistic_coeffs.shape == (2,)
    for i in range(2):
        step = np.zeros(2)
        step[i] = 1e-6
        c = np.array(GOOD["ballistic_coeffs"])
        fd = (loss(Satellite(**{**GOOD, "ballistic_coeffs": c + step})) - loss(Satellite(**{**GOOD, "ballistic_coeffs": c - step}))) / 2e-6
        np.testing.assert_allclose(grads.ballistic_coeffs[i], fd, rtol=1e-6)
    eps = 1e-7
    for name in ("mass", "Jx", "Jn", "S", "l", "m0"):
        up = Satellite(**{**GOOD, name: GOOD[name] * (1 + eps)})
        dn = Satellite(**{**GOOD, name: GOOD[name] * (1 - eps)})
        fd = (loss(up) - loss(dn)) / (2 * eps * GOOD[name])
        np.testing.assert_allclose(getattr(grads, name), fd, rtol=1e-6)


def test_satellite_fields_can_be_traced_inside_jit():
    @jax.jit
    def f(m0):
        return Satellite(**{**GOOD, "m0": m0}).restoring_coefficient(300e3, USSA76())

    assert f(-0.1) < 0


def test_from_box_closed_forms_and_preset():
    sat = Satellite.from_box(width=0.1, length=0.3, mass=1.5, cm_offset=0.03, degree=8)
    np.testing.assert_allclose(sat.m0, -0.2, rtol=1e-14)
    np.testing.assert_allclose(sat.Jx, 1.5 * 0.01 / 6, rtol=1e-14)
    np.testing.assert_allclose(sat.Jn, 1.5 * (0.01 + 0.09) / 12, rtol=1e-14)
    # C_xa(0) = 2 on S = a²: β(0) = 2 a² / m exactly for the box law; the fit is reported.
    np.testing.assert_allclose(aero.box_ballistic_coefficient(0.0, 0.1, 0.3, 1.5), 2 * 0.01 / 1.5, rtol=1e-14)
    coeffs, err = aero.fit_cos_series(lambda x: aero.box_ballistic_coefficient(x, 0.1, 0.3, 1.5), 8)
    np.testing.assert_allclose(sat.ballistic_coeffs, coeffs, rtol=1e-12)
    alpha = np.linspace(0, np.pi, 101)
    assert np.max(np.abs(sat.ballistic_coefficient(alpha) - aero.box_ballistic_coefficient(alpha, 0.1, 0.3, 1.5))) <= err * (1 + 1e-9) + 1e-15
    # The fitted error is a real, sizable number for a box (|sin α| and |cos α| kinks).
    assert 1e-4 < float(err) < 0.2 * float(aero.box_ballistic_coefficient(np.pi / 2, 0.1, 0.3, 1.5))
    preset = samsat_qb50_like()
    assert float(preset.mass) == 2.0 and float(preset.l) == 0.34 and float(preset.m0) < 0


@pytest.mark.parametrize("kwargs", [dict(cm_offset=0.0), dict(cm_offset=-0.01), dict(width=0.0), dict(mass=np.nan)])
def test_from_box_rejects_bad_geometry(kwargs):
    base = dict(width=0.1, length=0.3, mass=1.5, cm_offset=0.03)
    with pytest.raises(ValueError):
        Satellite.from_box(**{**base, **kwargs})


def test_box_roll_average_is_4_over_pi():
    from scipy.integrate import quad

    for alpha in (0.2, 1.0, 2.5):
        mean, _ = quad(lambda p: float(aero.box_projected_area(alpha, p, 0.1, 0.34)), 0, 2 * np.pi, epsabs=1e-15)
        np.testing.assert_allclose(mean / (2 * np.pi), aero.box_mean_projected_area(alpha, 0.1, 0.34), rtol=1e-10)
