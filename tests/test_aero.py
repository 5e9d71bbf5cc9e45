"""Panel aerodynamics: box closed forms, symmetry, shadowing, Sentman, gradients, stability flip."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import erf

from nanosat_jax import Satellite, aero, geometry, presets

WIDTH, LENGTH, MASS, DELTA = 0.1, 0.34, 2.0, 0.034
BOX = geometry.box(length=LENGTH, width=WIDTH, mass=MASS, cm_offset=DELTA)
BOX_DIRECTIONS = 51  # flow directions per call on a box: one compiled shape
# Reduced but still converged-enough settings for the shuttlecock tests (runtime).
FAST = aero.FlowModel(shadowing=aero.Shadowing(samples=3), roll=aero.RollQuadrature(8, 4))
SMOOTH = aero.FlowModel(shadowing=aero.Shadowing(samples=3, width=2e-3), roll=aero.RollQuadrature(8, 4))


def shuttlecock(length=0.2, cant=0.35, cm_x=None):
    return geometry.cubesat(
        units=2, deployed_units=1, mass=2.0, deployed_mass=0.1, feather_count=4,
        feather_length=length, feather_cant=cant, feather_mass=0.05, cm_x=cm_x,
    )  # fmt: skip


# --- Box closed forms (docs/physics.md) ------------------------------------------------------------


def test_box_panels_match_projected_area_and_pure_drag():
    rng = np.random.default_rng(0)
    n = BOX_DIRECTIONS - 1
    alpha, phi = rng.uniform(0, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    # Head-on flow rides along as the last direction: one call, one compiled shape.
    alpha, phi = np.append(alpha, 0.0), np.append(phi, 0.3)
    out = aero.coefficients(BOX, alpha, phi)
    s_p = aero.box_projected_area(alpha, phi, WIDTH, LENGTH)
    # Inelastic drag = 2 q × projected area, and the force is along −e_V (no lift).
    np.testing.assert_allclose(out.drag, 2 * s_p / WIDTH**2, rtol=1e-12)
    np.testing.assert_allclose(out.force, -out.drag[:, None] * aero.flow_direction(alpha, phi), atol=1e-13)
    np.testing.assert_allclose(np.asarray(out.drag)[-1], 2.0, rtol=1e-15)


def test_box_roll_average_4_over_pi_and_restoring_moment_exact():
    alpha = np.linspace(0, np.pi, 37)
    drag, pitch = aero.roll_averaged(BOX, alpha)
    np.testing.assert_allclose(drag, 2 * aero.box_mean_projected_area(alpha, WIDTH, LENGTH) / WIDTH**2, rtol=1e-12)
    np.testing.assert_allclose(pitch, aero.box_restoring_moment(alpha, WIDTH, LENGTH, DELTA), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(aero.restoring_slope(BOX), -2 * DELTA / LENGTH, rtol=1e-12)
    np.testing.assert_allclose(aero.centre_of_pressure(BOX), 0.0, atol=1e-13)


def test_box_moment_vanishes_with_cm_at_centre_of_pressure():
    centred = geometry.box(length=LENGTH, width=WIDTH, mass=MASS, cm_offset=0.0)
    rng = np.random.default_rng(1)
    n = BOX_DIRECTIONS  # the compiled shape of the box above
    out = aero.coefficients(centred, rng.uniform(0, np.pi, n), rng.uniform(-np.pi, np.pi, n))
    assert np.max(np.abs(out.moment)) < 1e-14


def test_from_geometry_box_reproduces_from_box_and_preset():
    sat = Satellite.from_geometry(BOX, degree=6, num=721)
    ref = Satellite.from_box(width=WIDTH, length=LENGTH, mass=MASS, cm_offset=DELTA, degree=6)
    for name in ("mass", "Jx", "Jn", "S", "l", "m0"):
        np.testing.assert_allclose(getattr(sat, name), getattr(ref, name), rtol=1e-12)
    np.testing.assert_allclose(sat.ballistic_coeffs, ref.ballistic_coeffs, rtol=1e-9, atol=1e-14)
    preset = Satellite.from_geometry(presets.samsat_qb50_geometry(), num=721)
    np.testing.assert_allclose(preset.m0, presets.samsat_qb50_like().m0, rtol=1e-12)
    summary = aero.summarize(BOX, 6, aero.FlowModel(), 721)  # same call as from_geometry's
    # The eq. (3) series of a box is poor near α = 0, π (|sin α|): the error is reported.
    assert 1e-4 < float(summary.ballistic_fit_error) < 0.2 * float(aero.box_ballistic_coefficient(np.pi / 2, WIDTH, LENGTH, MASS))
    np.testing.assert_allclose(summary.margin, DELTA / LENGTH, rtol=1e-10)
    with pytest.raises(ValueError, match="m0"):
        Satellite.from_geometry(BOX, m0="bad")


# --- Shuttlecock: symmetry, centre of pressure, stability flip, shadowing ----------------------


def test_shuttlecock_forces_follow_body_symmetry():
    geo = shuttlecock(cm_x=0.0)
    rng = np.random.default_rng(2)
    alpha, phi = rng.uniform(0, np.pi, 12), rng.uniform(-np.pi, np.pi, 12)
    base = aero.coefficients(geo, alpha, phi, FAST)
    # Roll by 90°: e_V(α, φ + π/2) = R e_V(α, φ) with R: (x, y, z) → (x, −z, y).
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    rolled = aero.coefficients(geo, alpha, phi + np.pi / 2, FAST)
    np.testing.assert_allclose(rolled.force, base.force @ R.T, atol=1e-13)
    np.testing.assert_allclose(rolled.moment, base.moment @ R.T, atol=1e-13)
    np.testing.assert_allclose(rolled.pitch, base.pitch, atol=1e-13)
    # Mirror y → −y (φ → −φ): the force reflects, the moment (a pseudo-vector) gets −P.
    P = np.diag([1.0, -1.0, 1.0])
    mirrored = aero.coefficients(geo, alpha, -phi, FAST)
    np.testing.assert_allclose(mirrored.force, base.force @ P, atol=1e-13)
    np.testing.assert_allclose(mirrored.moment, -base.moment @ P, atol=1e-13)


def test_shuttlecock_margin_sign_flips_behind_centre_of_pressure():
    x_cp = float(aero.centre_of_pressure(shuttlecock(), FAST))
    assert -0.34 < x_cp < -0.17  # behind the box (rear face at −0.17 m): the feathers dominate
    np.testing.assert_allclose(aero.restoring_slope(shuttlecock(cm_x=x_cp), FAST), 0.0, atol=1e-11)
    ahead = aero.summarize(shuttlecock(cm_x=x_cp + 0.02), 4, FAST, 61)
    behind = aero.summarize(shuttlecock(cm_x=x_cp - 0.02), 4, FAST, 61)
    assert ahead.m0 < 0 < behind.m0
    assert ahead.margin > 0 > behind.margin
    # The φ-averaged m(α) itself changes sign at small α. The margin is a small-α notion: with
    # shadows the body starts to hide the leeward feathers at α ≳ sample spacing × sin δ / L, and
    # at larger α the moment is far from m0 sin α (the fit error reports it).
    alpha = np.array([0.005, 0.01, 0.02])
    bare = aero.FlowModel(shadowing=None, roll=FAST.roll)
    assert np.all(aero.restoring_moment(shuttlecock(cm_x=x_cp + 0.02), alpha, bare) < 0)
    assert np.all(aero.restoring_moment(shuttlecock(cm_x=x_cp - 0.02), alpha, bare) > 0)
    Satellite.from_geometry(shuttlecock(cm_x=x_cp + 0.02), degree=4, flow=FAST, num=61)
    with pytest.raises(ValueError, match="m0"):
        Satellite.from_geometry(shuttlecock(cm_x=x_cp - 0.02), degree=4, flow=FAST, num=61)


def test_unshadowed_roll_tables_match_averaged_direction_loads():
    # The closed-form unshadowed tables against the rule-weighted average of the per-direction
    # loads, for both surface models, a canted shuttlecock and an off-axis centre of mass.
    geo = eqx.tree_at(lambda g: g.cm, shuttlecock(), jnp.array([-0.02, 0.004, -0.003]))
    alpha = np.array([0.0, 1e-5, 0.3, 1.2, 2.0, np.pi])
    for surface in (aero.Inelastic(), aero.Diffuse.from_conditions(accommodation=0.9)):
        flow = aero.FlowModel(surface=surface, shadowing=None, roll=aero.RollQuadrature(4, 3))
        phi, weight = flow.roll.rule()
        out = aero.coefficients(geo, alpha[:, None], phi[None, :], flow)
        slope = (out.force[..., 2] * np.cos(phi) - out.force[..., 1] * np.sin(phi)) / geo.ref_length
        tables = aero.roll_tables(geo, jnp.asarray(alpha), flow)
        for table, direct in zip(tables, (out.drag @ weight, out.pitch @ weight, slope @ weight)):
            np.testing.assert_allclose(table, direct, rtol=1e-13, atol=1e-15)
    # Any shape of α; m is affine in the axial centre of mass, with slope the third table.
    drag, pitch, pitch_cm = aero.roll_tables(geo, alpha.reshape(2, 3), flow)
    assert drag.shape == pitch.shape == pitch_cm.shape == (2, 3)
    moved = eqx.tree_at(lambda g: g.cm, geo, geo.cm + jnp.array([0.01, 0.0, 0.0]))
    np.testing.assert_allclose(aero.roll_averaged(moved, alpha.reshape(2, 3), flow)[1], pitch + 0.01 * pitch_cm, rtol=1e-12, atol=1e-15)


def _box_with_plate(plate_width):
    """The box plus a square-ish plate (normal ±x) 0.05 m behind it, centred on the axis."""
    panels = geometry.box_panels(LENGTH, WIDTH) + geometry.plate_panels(
        jnp.array([-LENGTH / 2 - 0.05, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]), jnp.array([0.0, 0.0, 1.0]),
        jnp.asarray(plate_width), jnp.asarray(WIDTH),
    )  # fmt: skip
    return geometry.Geometry(panels, MASS, jnp.zeros(3), jnp.eye(3), WIDTH**2, LENGTH)


def test_shadowing_hard_and_smooth():
    # At α = 0 a plate of the body's cross-section behind it is fully in its shadow ...
    hidden = _box_with_plate(WIDTH)
    hard = aero.FlowModel(shadowing=aero.Shadowing(samples=4))
    np.testing.assert_allclose(aero.coefficients(hidden, 0.0, 0.0, hard).drag, 2.0, rtol=1e-14)
    off = aero.FlowModel(shadowing=None)
    np.testing.assert_allclose(aero.coefficients(hidden, 0.0, 0.0, off).drag, 4.0, rtol=1e-14)
    # ... a plate twice as wide is half lit (sample rows split evenly at the shadow edge), and the
    # lit half's centre of pressure is off-axis: a moment about z appears.
    wide = aero.coefficients(_box_with_plate(2 * WIDTH), 0.0, 0.0, hard)
    np.testing.assert_allclose(wide.drag, 4.0, rtol=1e-14)
    assert abs(float(wide.moment[2])) < 1e-15  # lit parts at ±y balance
    # Flow from behind: the plate shadows the whole rear face.
    np.testing.assert_allclose(aero.coefficients(hidden, np.pi, 0.0, hard).drag, 2.0, rtol=1e-14)
    # The smoothed indicator tends to the hard one away from edges and is differentiable.
    smooth = aero.FlowModel(shadowing=aero.Shadowing(samples=4, width=1e-5))
    np.testing.assert_allclose(aero.coefficients(hidden, 0.0, 0.0, smooth).drag, 2.0, rtol=1e-6)
    drag_at = lambda w: aero.coefficients(_box_with_plate(w), 0.3, 0.0, smooth).drag  # noqa: E731
    grad = jax.jit(jax.grad(drag_at))(1.5 * WIDTH)  # jit: one program (forward and backward pass)
    assert np.isfinite(grad)


# --- Sentman diffuse reflection ---------------------------------------------------------------


def sentman_one_sided(gamma, s, ratio):
    """Drag and lift of a one-sided plate, coefficients on its area (Sutton 2009, Doornbos 2012
    form of Sentman 1961): γ = cos(flow, inward normal), l = sin, ratio = v_re/v_inc."""
    ell = np.sqrt(1 - gamma**2)
    P, G = np.exp(-(gamma**2) * s**2) / s, 1 / (2 * s**2)
    Q, Z = 1 + G, 1 + erf(gamma * s)
    cd = P / np.sqrt(np.pi) + gamma * Q * Z + gamma / 2 * ratio * (gamma * np.sqrt(np.pi) * Z + P)
    cl = ell * G * Z + ell / 2 * ratio * (gamma * np.sqrt(np.pi) * Z + P)
    return cd, cl


def flat_plate_two_sided(theta, s, tr_over_t):
    """Bird (Molecular Gas Dynamics, 1994) / Sentman flat plate, both sides, diffuse reflection at
    T_r, plate at angle θ to the stream; coefficients on one side's area."""
    sn = np.sin(theta)
    return (
        2 / (np.sqrt(np.pi) * s) * np.exp(-(s**2) * sn**2)
        + 2 * sn / s**2 * (s**2 + 0.5) * erf(s * sn)
        + np.sqrt(np.pi) / s * sn**2 * np.sqrt(tr_over_t)
    )


def _plate_geometry():
    panels = geometry.plate_panels(jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]), jnp.array([0.0, 0.0, 1.0]), jnp.asarray(0.2), jnp.asarray(0.1))
    return geometry.Geometry(panels, 1.0, jnp.zeros(3), jnp.eye(3), 0.02, 0.2)


def test_sentman_plate_against_published_forms():
    surface = aero.Diffuse.from_conditions(speed=7.5e3, gas_temperature=900.0, wall_temperature=300.0, accommodation=0.9)
    s, r = float(surface.speed_ratio), float(surface.reemission_ratio)
    kT_m = aero.BOLTZMANN * 900.0 / aero.DEFAULT_MOLECULAR_MASS
    np.testing.assert_allclose(s, 7.5e3 / np.sqrt(2 * kT_m), rtol=1e-14)
    # One-sided plate (normal +x, flow at α, φ = 0): drag and lift for γ = cos α of both signs.
    plate = geometry.box_panels(1.0, 1.0)  # face 0: normal +x, area 1
    one_sided = geometry.Geometry(
        geometry.Panels(plate.centres[:1], plate.normals[:1], plate.axis_u[:1], plate.axis_v[:1], plate.size_u[:1], plate.size_v[:1], (0,)),
        1.0, jnp.zeros(3), jnp.eye(3), 1.0, 1.0,
    )  # fmt: skip
    flow = aero.FlowModel(surface=surface, shadowing=None)
    alpha = np.linspace(0.0, np.pi, 13)
    out = aero.coefficients(one_sided, alpha, 0.0, flow)
    cd, cl = sentman_one_sided(np.cos(alpha), s, r)
    np.testing.assert_allclose(out.drag, cd, rtol=1e-13, atol=1e-16)
    # Lift: the force component normal to e_V, in the plane of flow and normal.
    lift = np.linalg.norm(out.force + out.drag[:, None] * aero.flow_direction(alpha, 0.0), axis=1)
    np.testing.assert_allclose(lift, cl, rtol=1e-12, atol=1e-15)
    # Two-sided plate of area 0.02 against Bird's/Sentman's flat-plate formula; T_r from α_acc.
    t_i = aero.DEFAULT_MOLECULAR_MASS * 7.5e3**2 / (4 * aero.BOLTZMANN)
    t_r = t_i + 0.9 * (300.0 - t_i)
    two = aero.coefficients(_plate_geometry(), alpha, 0.0, flow)
    np.testing.assert_allclose(two.drag, flat_plate_two_sided(np.pi / 2 - alpha, s, t_r / 900.0), rtol=1e-13)


def test_sentman_high_speed_ratio_limit_is_inelastic_plus_reemission():
    c = np.array([0.2, 0.6, 1.0])
    for s in (1e2, 1e3):
        p, tau = aero.Diffuse(s, 0.0).pressure_shear(jnp.asarray(c))
        drag = c * p + (1 - c**2) * tau  # drag of the one-sided traction, per q A
        # α_acc = 1, T_w → 0: C_D = 2c + c/s² (+ exponentially small terms).
        np.testing.assert_allclose(s**2 * (drag - 2 * c), c, rtol=1e-9)
    p, tau = aero.Diffuse(1e6, 0.3).pressure_shear(jnp.asarray(c))
    np.testing.assert_allclose(c * p + (1 - c**2) * tau, 2 * c + np.sqrt(np.pi) * 0.3 * c**2, rtol=1e-11)
    # The box with the diffuse model tends to the inelastic one as O(1/s) (grazing faces).
    alpha = np.array([0.0, 0.4, 1.3])
    # The flow passed as restoring_slope passes it (filter_jit keys on the arguments given): the
    # call compiled for the box's slope above serves it.
    inelastic = aero.roll_averaged(BOX, alpha, aero.FlowModel())[0]
    errors = [
        np.max(np.abs(aero.roll_averaged(BOX, alpha, aero.FlowModel(surface=aero.Diffuse(s, 0.0)))[0] - inelastic))
        for s in (1e2, 1e3)
    ]
    assert errors[1] < errors[0] / 8 and errors[1] < 2e-2


def test_diffuse_at_altitude_uses_circular_speed():
    from nanosat_jax.orbit import circular_velocity

    a = aero.Diffuse.at_altitude(350e3)
    b = aero.Diffuse.from_conditions(speed=circular_velocity(350e3))
    np.testing.assert_allclose(a.speed_ratio, b.speed_ratio, rtol=1e-15)
    assert 7.0 < float(a.speed_ratio) < 8.5  # O at 1000 K


# --- Gradients --------------------------------------------------------------------------------


def test_gradients_through_geometry_match_finite_differences():
    def outputs(p):
        geo = geometry.cubesat(
            units=2, deployed_units=p[3], mass=2.0, deployed_mass=0.1, feather_count=4,
            feather_length=p[0], feather_cant=p[1], feather_mass=0.05, cm_x=p[2],
        )  # fmt: skip
        summary = aero.summarize(geo, 3, SMOOTH, 41)
        return jnp.concatenate([summary.ballistic_coeffs, jnp.stack([summary.m0, summary.S, summary.l])])

    p0 = jnp.array([0.18, 0.4, 0.0, 0.8])
    jac = jax.jit(jax.jacrev(outputs))(p0)
    f = jax.jit(outputs)
    for i, h in enumerate((1e-6, 1e-6, 1e-6, 1e-6)):
        e = jnp.zeros(4).at[i].set(h)
        fd = (f(p0 + e) - f(p0 - e)) / (2 * h)
        np.testing.assert_allclose(jac[:, i], fd, rtol=2e-5, atol=1e-7 * float(jnp.max(jnp.abs(fd))) + 1e-12)
    np.testing.assert_allclose(jac[-1, 3], geometry.UNIT_LENGTH, rtol=1e-14)  # dl / d(deployed units)
    assert float(jac[4, 2]) < 0  # moving the centre of mass forward makes m0 more negative


def test_presets_built_from_geometry():
    sat = presets.shuttlecock_3u()
    assert float(sat.m0) < 0 and float(sat.mass) == pytest.approx(2.8)
    np.testing.assert_allclose(sat.l, 3 * geometry.UNIT_LENGTH, rtol=1e-15)


def test_builders_units_deployment_skirt_and_mass_properties():
    assert [geometry.cubesat_length(u) for u in (1, 2, 3)] == pytest.approx([0.1135, 0.227, 0.3405])
    six = geometry.cubesat(units=6, mass=8.0)
    np.testing.assert_allclose([six.ref_length, six.ref_area], [0.366, 0.2263 * 0.1], rtol=1e-15)
    with pytest.raises(ValueError):
        geometry.cubesat_length(4)
    # A 2U that deploys to a 3U shape: heavy stowed part in front, so the centre of mass is ahead.
    deployed = geometry.cubesat(units=2, deployed_units=1, mass=2.0, deployed_mass=0.2)
    np.testing.assert_allclose(deployed.ref_length, 3 * geometry.UNIT_LENGTH, rtol=1e-15)
    expected_cm = (2.0 * geometry.UNIT_LENGTH / 2 + 0.2 * -geometry.UNIT_LENGTH) / 2.2
    np.testing.assert_allclose(deployed.cm, [expected_cm, 0, 0], atol=1e-15)
    homogeneous = geometry.cubesat(units=3, mass=3.0)
    np.testing.assert_allclose(np.diag(homogeneous.inertia), 3.0 / 12 * np.array([0.02, 0.01 + 0.3405**2, 0.01 + 0.3405**2]), rtol=1e-14)
    # Skirt: petals' total area equals the frustum's lateral area.
    cant, length = 0.5, 0.15
    skirt = geometry.cubesat(units=3, feather_count=12, feather_length=length, feather_cant=cant, skirt=True)
    frustum = np.pi * (0.05 + 0.05 + length * np.sin(cant)) * length
    np.testing.assert_allclose(np.sum(skirt.panels.areas[6:]) / 2, frustum, rtol=1e-14)
    # Panels: unit normals, axis_u × axis_v = normal.
    p = skirt.panels
    np.testing.assert_allclose(np.cross(p.axis_u, p.axis_v), p.normals, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(p.normals, axis=1), 1.0, rtol=1e-15)
