"""Eq. (1), energy (4) and the motion constants: algebra checked against the printed forms."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings, strategies as st

from nanosat_jax import motion
from nanosat_jax.presets import samsat_qb50_like


def printed_acceleration(alpha, R, G, a):
    return a * np.sin(alpha) - (G - R * np.cos(alpha)) * (R - G * np.cos(alpha)) / np.sin(alpha) ** 3


def printed_potential(alpha, R, G, a):
    return (R**2 + G**2 - 2 * R * G * np.cos(alpha)) / (2 * np.sin(alpha) ** 2) + a * np.cos(alpha)


@settings(max_examples=200, deadline=None)
@given(
    alpha=st.floats(0.05, np.pi - 0.05),
    R=st.floats(-3, 3),
    G=st.floats(-3, 3),
    a=st.floats(-5, -1e-3),
)
def test_nonsingular_forms_equal_printed_eq1_and_eq4(alpha, R, G, a):
    np.testing.assert_allclose(
        motion.angular_acceleration(alpha, R, G, a), printed_acceleration(alpha, R, G, a),
        rtol=1e-9, atol=1e-9 * (R**2 + G**2 + abs(a)) / np.sin(alpha) ** 3,
    )
    np.testing.assert_allclose(
        motion.effective_potential(alpha, R, G, a), printed_potential(alpha, R, G, a),
        rtol=1e-10, atol=1e-10 * (R**2 + G**2 + abs(a)) / np.sin(alpha) ** 2,
    )


def test_planar_through_zero_is_finite_odd_and_smooth():
    R = G = 0.7
    alpha = jnp.array([-1e-3, -1e-9, 0.0, 1e-9, 1e-3])
    acc = motion.angular_acceleration(alpha, R, G, -1.0)
    assert np.all(np.isfinite(acc))
    np.testing.assert_allclose(acc[::-1], -acc, rtol=1e-14, atol=1e-300)
    # Small-α limit of RG sin(α/2)/(2cos³(α/2)) + a sin α: (RG/4 − |a|... ) α, derivative finite.
    slope = jax.grad(lambda x: motion.angular_acceleration(x, R, G, -1.0))(0.0)
    np.testing.assert_allclose(slope, -1.0 - R * G / 4, rtol=1e-12)
    pot = motion.effective_potential(alpha, R, G, -1.0)
    assert np.all(np.isfinite(pot))
    np.testing.assert_allclose(pot[2], R**2 / 2 - 1.0, rtol=1e-14)


def test_tumbling_through_pi_is_finite_when_G_equals_minus_R():
    R, G = 0.4, -0.4
    alpha = jnp.array([np.pi - 1e-6, np.pi, np.pi + 1e-6])
    assert np.all(np.isfinite(motion.angular_acceleration(alpha, R, G, -1.0)))
    assert np.all(np.isfinite(motion.effective_potential(alpha, R, G, -1.0)))


def test_motion_constants_match_definitions():
    sat = samsat_qb50_like()
    omega = jnp.array([[0.01, 0.002, -0.003], [0.0, 0.004, 0.001]])
    alpha0 = jnp.array([0.3, 2.9])
    phi0 = jnp.array([0.4, -1.2])
    R, G, a, E = motion.motion_constants(omega, alpha0, phi0, sat, 380e3)
    assert R.shape == G.shape == E.shape == (2,)
    # G is the angular momentum projected on e_V, over Jn.
    e_V = np.stack([np.cos(alpha0), -np.sin(alpha0) * np.sin(phi0), np.sin(alpha0) * np.cos(phi0)], -1)
    L_over_Jn = np.asarray(omega) * np.array([float(sat.Jx / sat.Jn), 1.0, 1.0])
    np.testing.assert_allclose(G, np.sum(L_over_Jn * e_V, -1), rtol=1e-13)
    np.testing.assert_allclose(R, float(sat.Jx / sat.Jn) * np.asarray(omega[:, 0]), rtol=1e-14)
    alpha_dot0, _ = motion.initial_rates(omega, phi0)
    np.testing.assert_allclose(E, motion.energy(alpha0, alpha_dot0, R, G, a), rtol=1e-12)
    assert np.all(a < 0)


def test_restoring_coefficient_units():
    from nanosat_jax.atmosphere import USSA76
    from nanosat_jax.orbit import circular_velocity

    sat = samsat_qb50_like()
    H = 380e3
    rho = float(USSA76().density(H))
    q = 0.5 * rho * float(circular_velocity(H)) ** 2
    expected = float(sat.m0) * q * float(sat.S) * float(sat.l) / float(sat.Jn)
    np.testing.assert_allclose(sat.restoring_coefficient(H, USSA76()), expected, rtol=1e-13)
    # SamSat-like at 380 km: aerodynamic frequency comparable to the orbital rate (docs/physics.md).
    assert 1e-4 < np.sqrt(-expected) < 1e-2


def test_rates_of_the_wrong_shape_are_refused():
    import pytest

    from nanosat_jax.motion import initial_rates, motion_constants
    from nanosat_jax.presets import samsat_qb50_like

    with pytest.raises(ValueError, match=r"omega must have shape \(\.\.\., 3\)"):
        motion_constants(np.zeros((4, 2)), 0.1, 0.2, samsat_qb50_like(), 300e3)
    with pytest.raises(ValueError, match="omega"):
        initial_rates(np.zeros(2), 0.0)
