"""Rigid-body reference: the orbital-frame kinematics, the gravity-gradient torque it can add and the
Jacobi integral with a moment model (conserved only by a moment with a potential)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nanosat_jax import integrate, rigid_body
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.orbit import orbital_rate
from nanosat_jax.presets import samsat_qb50_like


def _rotate_y(v, theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]])


def test_gravity_gradient_pitch_libration_frequency():
    """x (least inertia) along the local vertical: pitch frequency n √(3 (Jn − Jx)/Jn)."""
    n, iota, theta0 = 1.1e-3, 0.3, 1e-3
    e_R = _rotate_y(np.array([1.0, 0.0, 0.0]), theta0)
    e_V = _rotate_y(np.array([0.0, 0.0, 1.0]), theta0)
    omega = np.array([0.0, -n, 0.0])  # co-rotating with the orbital frame (e_N = e_R × e_V = −y)
    model = rigid_body.RigidBodyModel(0.0, iota, n, gravity_gradient=True)
    expected = 2 * np.pi / (n * np.sqrt(3 * (1 - iota)))
    ts = np.linspace(0.0, 3 * expected, 3001)
    y = integrate.simulate_rigid_body(model, jnp.asarray(omega), jnp.asarray(e_V), jnp.asarray(e_R), ts[-1], save=integrate.SaveSeries(ts), rtol=1e-12, atol=1e-15)
    e_R_t = np.asarray(y[2])  # test-side arithmetic in numpy
    pitch = np.arctan2(e_R_t[:, 2], e_R_t[:, 0])
    assert np.max(np.abs(pitch)) < 1.01 * theta0  # bounded libration: the vertical is stable
    crossings = ts[:-1][np.sign(pitch[:-1]) != np.sign(pitch[1:])]
    period = 2 * np.mean(np.diff(crossings))
    np.testing.assert_allclose(period, expected, rtol=1e-3)
    # Without gravity gradient the co-rotating body spins freely about its principal y axis, in
    # step with the orbital frame: the pitch stays θ0 (the libration above is the torque's doing).
    free = rigid_body.RigidBodyModel(0.0, iota, n, gravity_gradient=False)
    y = integrate.simulate_rigid_body(free, jnp.asarray(omega), jnp.asarray(e_V), jnp.asarray(e_R), ts[-1], save=integrate.SaveSeries(ts), rtol=1e-12, atol=1e-15)
    e_R_t = np.asarray(y[2])
    assert np.max(np.abs(np.arctan2(e_R_t[:, 2], e_R_t[:, 0]))) < 1.0000001 * theta0
    assert np.min(np.abs(np.arctan2(e_R_t[:, 2], e_R_t[:, 0]))) > 0.9999999 * theta0
    y = integrate.simulate_rigid_body(free, jnp.zeros(3), jnp.asarray(e_V), jnp.asarray(e_R), ts[-1], save=integrate.SaveSeries(ts), rtol=1e-12, atol=1e-15)
    # A body at inertial rest sees the orbital frame turn at n: e_V turns towards −e_R ≈ −x, so
    # α grows from π/2 − θ0 at the rate n.
    alpha = np.asarray(rigid_body.angle_of_attack(y[1]))
    np.testing.assert_allclose(alpha[:200], np.pi / 2 - theta0 + n * ts[:200], atol=1e-9)


def test_orbit_effects_vanish_in_the_article_limit():
    sat = samsat_qb50_like()
    atm = USSA76()
    plain = rigid_body.RigidBodyModel.from_satellite(sat, 380e3, atm)
    orbit = rigid_body.RigidBodyModel.from_satellite(sat, 380e3, atm, orbit=True)
    assert plain.orbital_rate == 0.0 and not plain.gravity_gradient
    np.testing.assert_allclose(orbit.orbital_rate, orbital_rate(380e3), rtol=1e-15)
    np.testing.assert_allclose(orbit.a, sat.restoring_coefficient(380e3, atm), rtol=1e-15)
    # With orbit effects R, G, E drift; without them they are conserved (test_integrate checks
    # that to 1e-9). Here: the aerodynamic frequency of the preset is within a factor ~3 of n,
    # so the orbital terms matter (docs/physics.md "Model validity").
    assert 0.3 < np.sqrt(-float(orbit.a)) / float(orbit.orbital_rate) < 3.0


def _random_state(rng, n):
    e_V = rng.normal(size=3)
    e_V /= np.linalg.norm(e_V)
    e_R = np.cross(e_V, rng.normal(size=3))
    e_R /= np.linalg.norm(e_R)
    return jnp.asarray(rng.normal(scale=3 * n, size=3)), jnp.asarray(e_V), jnp.asarray(e_R)


@eqx.filter_jit
def _jacobi_rate(model, y):
    """dC/dt at the state y along ``model``'s vector field (forward derivative of `jacobi_integral`)."""
    return jax.jvp(lambda y: rigid_body.jacobi_integral(model, y), (y,), (model.vector_field(0.0, y),))[1]


def test_jacobi_integral_rate_with_a_moment_model():
    """dC/dt along the vector field (forward-mode derivative of `jacobi_integral`) against the
    power balance written out: 0 for a moment with a potential, a k (c_M − e_V × ∇U)·(ω − n e_N)
    otherwise. Fields of closed form: U = e·D e (a φ-dependent pitch and yaw with a potential),
    and that plus the swirl −∇_s(e_y e_z) of no potential (fitted exactly at degree 2)."""
    from nanosat_jax import aero

    D = np.diag([0.3, -0.5, 0.2])
    conservative = lambda e: jnp.cross(e, 2 * jnp.asarray(D) @ e)  # noqa: E731
    swirl = lambda e: -(jnp.stack([0 * e[0], e[2], e[1]]) - 2 * e[1] * e[2] * e)  # noqa: E731
    rng = np.random.default_rng(5)
    n = 1.15e-3
    for fn, has_potential in ((conservative, True), (lambda e: conservative(e) + swirl(e), False)):
        field = aero.fit_moment_field(lambda a, p: jax.vmap(fn)(aero.flow_direction(a, p)), degree=2)
        assert float(field.fit_error) < 1e-13
        model = rigid_body.RigidBodyModel(-2e-5, 0.3, n, True, 0.2, moment=field, moment_scale=-1.7)
        for _ in range(3):
            y = _random_state(rng, n)
            rate = _jacobi_rate(model, y)
            omega, e_V, e_R = y
            power = model.a * model.moment_scale * jnp.dot(fn(e_V) - conservative(e_V), omega - n * jnp.cross(e_R, e_V))
            assert abs(float(power)) > 1e-12 or has_potential
            np.testing.assert_allclose(float(rate), 0.0 if has_potential else float(power), rtol=1e-9, atol=1e-20)


def test_frame_rates_round_every_product_in_any_batch_size():
    """ω_rel ± n e_N, e_N = e_R × e_V, has NumPy's bits (each product rounded, no FMA) in a batch
    of any size: XLA:CPU contracts a sum of products into an FMA in some loop shapes and not in
    others, which made a state's last bit depend on its batch (`full_model.run`). Bodies nearly
    at rest inertially (ω_rel ≈ −n e_N): the sum cancels, and shows the rounding of n e_N."""
    rng = np.random.default_rng(3)
    n = 1.1e-3
    absolute, relative = jax.jit(rigid_body.absolute_rates), jax.jit(rigid_body.relative_rates)
    for size in (1, 2, 3, 8, 24):
        e_V, e_R = rng.standard_normal((2, size, 3))
        e_N = np.cross(e_R, e_V)
        w = -n * e_N * (1.0 + 1e-3 * rng.standard_normal((size, 3)))
        np.testing.assert_array_equal(absolute(w, e_V, e_R, np.full(size, n)), w + n * e_N, err_msg=str(size))
        np.testing.assert_array_equal(relative(-w, e_V, e_R, np.full(size, n)), -w - n * e_N, err_msg=str(size))
