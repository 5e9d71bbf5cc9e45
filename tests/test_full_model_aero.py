"""The full model with the panel moment c_M(e_V) (`aero.MomentField`) against independent references.

- the fit against `aero.coefficients` at random directions off its nodes, within the error it
  reports; no moment about the flow for inelastic impact (every panel force is along e_V);
- the φ-dependent pitch of a box has no potential: the work of the panel moment around a
  closed path of e_V equals the closed form −(2Δ/(S l)) ∮ S_p(α, φ) sin α dα ≠ 0;
- an exact m0 sin α field reproduces the axisymmetric full model to rounding, and the panel
  moment of a faceted sphere (axisymmetric up to its facets) reproduces it to a stated tolerance;
- twisted feathers: ωx grows at the rate Euler's equation gives from the roll moment, and the
  state follows scipy's DOP853 on a separately written vector field (attitude matrix in inertial
  axes, `aero.coefficients` called directly at every evaluation);
- the Jacobi integral: with the box's swirl it changes by the work of the non-conservative
  torque, integrated alongside by scipy; plates centred on their normals through the centre of
  mass have a moment with a closed-form potential, and the Jacobi integral keeps to the fit's
  residual swirl (exactly so with the fit's potential part).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.integrate import solve_ivp

import nanosat_jax as nj
from nanosat_jax import aero, geometry, mesh, monte_carlo, presets, rigid_body
from nanosat_jax import full_model as fm
from nanosat_jax.orbit import dynamic_pressure, orbital_rate

ATM = nj.USSA76()
H = 320e3
NO_SHADOW = aero.FlowModel(shadowing=None)


def _rotate(v, axis, angle):
    """Rodrigues: v (…, 3) turned by ``angle`` about the unit ``axis`` (…, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, -1, keepdims=True) * (1 - c)


def _twisted_feathers(twist=np.deg2rad(10.0)):
    """A 3U with four shuttlecock feathers each turned by ``twist`` about its own long axis (the
    same sense for all four, like the vanes of a windmill): a roll moment at every α."""
    g = presets.shuttlecock_3u_geometry()
    p = g.panels
    n_box = 6
    normals, axis_u, axis_v = (np.array(x) for x in (p.normals, p.axis_u, p.axis_v))
    for j in range(n_box, len(p.component), 2):
        along = axis_u[j]  # the plate's first panel has axis_u along the feather
        for k in (j, j + 1):
            normals[k], axis_u[k], axis_v[k] = (_rotate(v, along, twist) for v in (normals[k], axis_u[k], axis_v[k]))
    panels = geometry.Panels(p.centres, normals, axis_u, axis_v, p.size_u, p.size_v, p.component)
    return geometry.Geometry(panels, g.mass, g.cm, g.inertia, g.ref_area, g.ref_length)


def _random_directions(n, seed):
    rng = np.random.default_rng(seed)
    return np.arccos(rng.uniform(-1, 1, n)), rng.uniform(0, 2 * np.pi, n)


def _panel_moment(g, alpha, phi, flow):
    """`aero.coefficients`' moment at the 1-D (α, φ), shape (n, 3): evaluated padded (with repeats
    of the same directions) to whole blocks of `aero.panel_moment_field`, whose compilation it reuses."""
    size = -(-len(alpha) // aero._DIRECTION_BLOCK) * aero._DIRECTION_BLOCK
    padded = (np.resize(np.asarray(x, float), size) for x in (alpha, phi))
    return np.asarray(aero.coefficients(g, *padded, flow).moment)[: len(alpha)]


@jax.jit(static_argnames="step")
def _final(model, y0, t1, step):
    """The final state (ω, e_V, e_R) of `full_model.integrate` with β = 0, model, state and horizon traced."""
    return fm.integrate(model, y0, t1, lambda e_V: jnp.zeros(()), step).final


def test_fit_matches_the_panel_model_off_the_nodes():
    """Shadowed shuttlecock (hard shadow edges: the data jump, the fit is continuous) and the
    unshadowed twisted body: at 300 random directions the error stays within the reported max
    (sampled on the nodes and 4× as many check directions between them) and its rms is the
    reported one (a quadrature on the nodes; 30 % for the jumps of hard shadows)."""
    alpha, phi = _random_directions(300, 7)
    for g, flow, degree in ((presets.shuttlecock_3u_geometry(), aero.FlowModel(), 12), (_twisted_feathers(), NO_SHADOW, 12)):
        field = aero.panel_moment_field(g, flow, degree)
        panel = _panel_moment(g, alpha, phi, flow)
        fit = np.asarray(field(aero.flow_direction(alpha, phi)))
        err = np.linalg.norm(fit - panel, axis=-1)
        scale = np.sqrt(np.mean(np.sum(panel**2, -1)))
        assert err.max() <= float(field.fit_error)
        np.testing.assert_allclose(np.sqrt(np.mean(err**2)), float(field.fit_rms), rtol=0.3)
        assert float(field.fit_rms) < 0.05 * scale
        # Inelastic impact: every panel force is along e_V, so M·e_V = 0 and the fit has no
        # axial part; the fit of the components agrees (c_M·e_V at rounding).
        assert float(field.axial_rms) < 1e-12 * scale
        assert np.max(np.abs(np.sum(fit * aero.flow_direction(alpha, phi), -1))) < 1e-10 * scale
        # Continuity at the poles: every φ gives one c_M at α = 0 and at α = π.
        for pole in (0.0, np.pi):
            at_pole = np.asarray(field(aero.flow_direction(pole, np.linspace(0, 2 * np.pi, 7))))
            np.testing.assert_allclose(at_pole, at_pole[:1].repeat(7, 0), rtol=0, atol=1e-12 * scale)


def test_box_pitch_moment_has_no_potential():
    """The work of the box's panel moment as e_V runs once around a loop (φ = 10° → 45° at
    α = 40°, α → 80°, back at α = 80°, down at φ = 10°) is M·(e × de) integrated: the closed form
    of M = (2Δ/(S l)) S_p(e) (e × e_x) gives −(2Δ/(S l)) L W [s(φ1) − s(φ2)] ∫ sin²α dα with
    s = |cos φ| + |sin φ| (the |cos α| part and the α = const edges cancel). It is not zero, so
    no potential U gives this moment; the fit's swirl part is what carries it."""
    g = presets.samsat_qb50_geometry()  # box 0.1 × 0.1 × 0.34 m, Δ = 0.034 m
    width, length, delta = 0.1, 0.34, 0.034
    a0, a1, p0, p1 = np.deg2rad([40.0, 80.0, 10.0, 45.0])
    x, w = np.polynomial.legendre.leggauss(40)

    def edge(alpha, phi, d_alpha, d_phi):
        m = _panel_moment(g, alpha, phi, aero.FlowModel())
        e = np.asarray(aero.flow_direction(alpha, phi))
        de = np.stack([-np.sin(alpha) * d_alpha + 0 * phi,
                       -np.cos(alpha) * np.sin(phi) * d_alpha - np.sin(alpha) * np.cos(phi) * d_phi,
                       np.cos(alpha) * np.cos(phi) * d_alpha - np.sin(alpha) * np.sin(phi) * d_phi], -1)  # fmt: skip
        return np.sum(np.sum(m * np.cross(e, de), -1) * w) / 2

    t = (x + 1) / 2
    work = (edge(a0 + 0 * t, p0 + (p1 - p0) * t, 0.0, p1 - p0)
            + edge(a0 + (a1 - a0) * t, p1 + 0 * t, a1 - a0, 0.0)
            + edge(a1 + 0 * t, p1 + (p0 - p1) * t, 0.0, p0 - p1)
            + edge(a1 + (a0 - a1) * t, p0 + 0 * t, a0 - a1, 0.0))  # fmt: skip
    s = lambda p: abs(np.cos(p)) + abs(np.sin(p))  # noqa: E731
    sin2 = (a1 - a0) / 2 - (np.sin(2 * a1) - np.sin(2 * a0)) / 4
    expected = -(2 * delta / (width**2 * length)) * length * width * (s(p0) - s(p1)) * sin2
    assert abs(expected) > 0.05
    np.testing.assert_allclose(work, expected, rtol=1e-10)
    field = aero.panel_moment_field(g, degree=10)  # the keel plates' degree (same panels, same checks): one compiled fit
    assert float(field.swirl_rms) > 0.05 * float(field.potential_rms)


def _states(n, sigma_deg=0.1, key=3):
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(sigma_deg)))
    return monte_carlo.sample_block(sampler, jax.random.key(key), 0, n)


@eqx.filter_jit
def _outputs(sat, model, states):
    """`full_model.separation_outputs` at H, the satellite and the model's moment field traced:
    one compilation per model structure serves every satellite and field of the same degree."""
    return fm.separation_outputs(sat, states, H, ATM, None, model)


def test_exact_axisymmetric_field_reproduces_the_default_model():
    """c_M = m0 (e_V × e_x) through the panels path is the m0 sin α model: same α_max, final
    state and Jacobi integral to rounding over two orbits with flow rotation and gravity gradient."""
    sat = presets.samsat_qb50_like()
    st = _states(12)
    # Exact at any degree; the faceted sphere's degree, so that both tests run one compiled model.
    field = aero.axisymmetric_moment_field(sat.m0, sat.S, sat.l, degree=6)
    base = _outputs(sat, fm.FullModel(orbits=2.0), st)
    panels = _outputs(sat, fm.FullModel(orbits=2.0, aerodynamics="panels", moment=field), st)
    np.testing.assert_allclose(panels["alpha_max"], base["alpha_max"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(panels["R"], base["R"], rtol=1e-10, atol=1e-16)
    assert np.max(np.abs(panels["jacobi_drift"])) < 1e-11
    rb = fm.FullModel(aerodynamics="panels", moment=field).rigid_body(sat, H, ATM)
    np.testing.assert_allclose(rb.moment_scale * sat.m0 * sat.S * sat.l, sat.S * sat.l, rtol=1e-14)


def test_faceted_sphere_reproduces_the_m0_sin_alpha_model():
    """A sphere (icosphere, 1280 facets) with its centre of mass ahead of the centre: inelastic
    impact gives the drag π R² q through the centre, so the panel moment is m0 sin α about
    k exactly in the limit of fine facets. Measured: the fit departs from m0 (e_V × e_x) by
    < 1.5e-3 |m0|; over two orbits at 320 km α_max agrees with the m0 sin α full model to 2e-3
    rad (0.11°) for σ = 0.1°/s and α_max up to ~1.5 rad."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    g = mesh.from_trimesh(sphere, mass=2.0, center_of_mass=(0.03, 0.0, 0.0), inertia=np.diag([3e-3, 2e-2, 2e-2]))
    sat = nj.Satellite.from_geometry(g, flow=NO_SHADOW)
    field = aero.panel_moment_field(g, NO_SHADOW, degree=6)
    alpha, phi = _random_directions(200, 3)
    e = aero.flow_direction(alpha, phi)
    exact = float(sat.m0) * np.cross(np.asarray(e), [1.0, 0.0, 0.0])
    assert np.max(np.linalg.norm(np.asarray(field(e)) - exact, axis=-1)) < 1.5e-3 * abs(float(sat.m0))
    st = _states(12)
    base = _outputs(sat, fm.FullModel(orbits=2.0), st)
    panels = _outputs(sat, fm.FullModel(orbits=2.0, aerodynamics="panels", moment=field), st)
    np.testing.assert_allclose(panels["alpha_max"], base["alpha_max"], rtol=0, atol=2e-3)
    assert float(np.max(base["alpha_max"])) > 0.3


def _reference_vector_field(g, flow, sat, q):
    """d(ω, R)/dt with R the body-to-inertial attitude matrix, flow fixed in inertial axes along
    +X: e_V = Rᵀ X, Euler's equations diag(Jx, Jn, Jn) ω̇ = (Jω) × ω + q S l c_M(α, φ) with c_M
    from `aero.coefficients` itself, Ṙ = R [ω]×."""
    moment = jax.jit(lambda a, p: aero.coefficients(g, a, p, flow).moment)
    J = np.array([float(sat.Jx), float(sat.Jn), float(sat.Jn)])
    qSl = q * float(g.ref_area) * float(g.ref_length)

    def f(t, y):
        w, R = y[:3], y[3:].reshape(3, 3)
        e = R.T @ np.array([1.0, 0.0, 0.0])
        alpha = np.arctan2(np.hypot(e[1], e[2]), e[0])
        phi = np.arctan2(-e[1], e[2])
        torque = qSl * np.asarray(moment(alpha, phi))
        w_dot = (np.cross(J * w, w) + torque) / J
        R_dot = R @ np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate([w_dot, R_dot.ravel()])

    return f


def _attitude(alpha0, phi0):
    """A body-to-inertial matrix with e_V = Rᵀ X = flow_direction(α0, φ0)."""
    e = np.asarray(aero.flow_direction(alpha0, phi0))
    u = np.cross(e, [0.0, 0.0, 1.0]) if abs(e[2]) < 0.9 else np.cross(e, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    R = np.stack([e, u, np.cross(e, u)])  # rows: the inertial axes in body components
    np.testing.assert_allclose(R.T @ [1.0, 0.0, 0.0], e, atol=1e-15)
    return R


def test_twisted_feathers_spin_up_at_the_euler_rate():
    """From rest at α0 = 25°: ωx(t) = (q S l c_Mx(e_V0) / Jx) t + O(t³) (the body turns by
    O(t²)). Over 2 s, ωx/t is that Euler rate to 1e-3: for scipy's DOP853 on a separately
    written formulation (attitude matrix in inertial axes, `aero.coefficients` called at every
    evaluation) with the panel model's roll moment, and for the library (Dopri8, degree-12 fit)
    with the fit's. Over 200 s (ωx grows ~40-fold, α swings) the library's rates follow scipy's
    to within the fit error's effect |Δω| ≤ q S l fit_error t / Jx."""
    g = _twisted_feathers()
    sat = nj.Satellite.from_geometry(g, flow=NO_SHADOW)
    field = aero.panel_moment_field(g, NO_SHADOW, degree=12)
    q = float(dynamic_pressure(H, ATM))
    qSl_Jx = q * float(g.ref_area * g.ref_length) / float(sat.Jx)
    alpha0, phi0 = 0.436, 0.3
    e0 = aero.flow_direction(alpha0, phi0)
    roll = float(aero.coefficients(g, alpha0, phi0, NO_SHADOW).moment[0])
    assert abs(roll) > 0.02  # the twist gives a roll moment
    reference = _reference_vector_field(g, NO_SHADOW, sat, q)
    R0 = _attitude(alpha0, phi0)
    y0_ref = np.concatenate([np.zeros(3), R0.ravel()])
    short_ref = solve_ivp(reference, (0, 2.0), y0_ref, method="DOP853", rtol=1e-10, atol=1e-13).y[0, -1]
    assert abs(short_ref / 2.0 / (qSl_Jx * roll) - 1) < 1e-3
    rb = rigid_body.RigidBodyModel.from_satellite(sat, H, ATM, moment=field)
    y0 = (jnp.zeros(3), e0, jnp.array([1.0, 0.0, 0.0]))
    short = float(_final(rb, y0, 2.0, 0.05)[0][0])
    assert abs(short / 2.0 / (qSl_Jx * float(field(e0)[0])) - 1) < 1e-3
    ref = solve_ivp(reference, (0, 200.0), y0_ref, method="DOP853", rtol=1e-10, atol=1e-13)
    w_ref = ref.y[:3, -1]
    e_ref = ref.y[3:, -1].reshape(3, 3).T @ np.array([1.0, 0.0, 0.0])  # e_V = Rᵀ X
    final = _final(rb, y0, 200.0, 0.05)
    assert abs(w_ref[0]) > 20 * abs(short_ref)
    np.testing.assert_allclose(np.asarray(final[0]), w_ref, rtol=0, atol=qSl_Jx * float(field.fit_error) * 200.0)
    assert np.linalg.norm(np.asarray(final[1]) - e_ref) < 0.05


# The field an argument: fields of one degree share the compilation.
_c_M = jax.jit(lambda field, e: field(e))
_grad_U = jax.jit(jax.grad(lambda e, field: field.potential_at(e)))


def _jacobi_reference(sat, field, n, y0, t1):
    """scipy DOP853 of a separately written vector field (vectors, body axes) for the state and
    W = ∫ a k (c_M − e_V × ∇U)·(ω − n e_N) dt, the work of the non-conservative torque."""
    a = float(sat.restoring_coefficient(H, ATM))
    k = float(rigid_body.moment_scale_of(field, sat))
    J = np.array([float(sat.Jx / sat.Jn), 1.0, 1.0])

    def f(t, y):
        w, e, r = y[:3], y[3:6], y[6:9]
        e_N = np.cross(r, e)
        m = np.asarray(_c_M(field, e))
        torque = a * k * m + 3 * n**2 * np.cross(r, J * r)
        w_dot = (np.cross(J * w, w) + torque) / J
        frame = n * e_N - w
        power = a * k * np.dot(m - np.cross(e, np.asarray(_grad_U(e, field))), w - n * e_N)
        return np.concatenate([w_dot, np.cross(frame, e), np.cross(frame, r), [power]])

    y = np.concatenate([np.asarray(v) for v in y0] + [np.zeros(1)])
    return solve_ivp(f, (0, t1), y, method="DOP853", rtol=1e-11, atol=1e-15).y[:, -1]


def test_jacobi_integral_of_a_box_with_its_panel_moment():
    """The box (four-fold, not axisymmetric, no twist) on its orbit with gravity gradient: its
    panel moment has a swirl part, so the Jacobi integral is not conserved. What is true:
    C(t1) − C(0) equals the work of the non-conservative torque (scipy, alongside the state),
    that change is far above the integration error, and with the potential part alone C is
    conserved to 1e-11 of the energy scale."""
    g = presets.samsat_qb50_geometry()
    sat = nj.Satellite.from_geometry(g)
    field = aero.panel_moment_field(g, degree=10)  # the keel plates' degree: their compiled fit and `_final`
    n = float(orbital_rate(H))
    rb = rigid_body.RigidBodyModel.from_satellite(sat, H, ATM, orbit=True, moment=field)
    y0 = rigid_body.initial_state(jnp.array([0.004, 0.003, -0.002]), 0.9, 0.6, 0.4)
    y0 = (rigid_body.absolute_rates(y0[0], y0[1], y0[2], n), y0[1], y0[2])
    t1 = float(fm.horizon(H, 0.5))
    scale = abs(float(rb.a)) + float(jnp.sum(rb.inertia * y0[0] ** 2))
    y1 = _final(rb, y0, t1, 0.1)
    drift = float(rigid_body.jacobi_integral(rb, y1) - rigid_body.jacobi_integral(rb, y0))
    ref = _jacobi_reference(sat, field, n, y0, t1)
    np.testing.assert_allclose(np.concatenate([np.asarray(v) for v in y1]), ref[:9], rtol=0, atol=1e-8)
    assert abs(drift) > 1e-4 * scale
    np.testing.assert_allclose(drift, ref[9], rtol=1e-6)
    conservative = rigid_body.RigidBodyModel.from_satellite(sat, H, ATM, orbit=True, moment=field.potential_part())
    y1 = _final(conservative, y0, t1, 0.1)
    assert abs(float(rigid_body.jacobi_integral(conservative, y1) - rigid_body.jacobi_integral(conservative, y0))) < 1e-11 * scale


def _keel_plates():
    """Three thin plates, each centred on its own normal through the centre of mass (a rear disc
    behind it, a keel above, a fin beside: not axisymmetric, no twist). With inelastic impact
    a plate's load −2 q A |n·e| e acts at d n, so c_M = (2 A d / (S l)) |n·e| (e × n) =
    e × ∇U with U = Σ (A d / (S l)) (n·e)|n·e|: a moment with a potential."""
    ex, ey, ez = np.eye(3)
    plates = [(ex, ey, -0.2, 0.04), (ez, ex, 0.05, 0.02), (ey, ez, -0.03, 0.01)]  # normal, edge, d (m), A (m²)
    panels = None
    for n, u, d, area in plates:
        v = np.cross(n, u)
        side = np.sqrt(area)
        plate = geometry.Panels(np.stack([d * n, d * n]), np.stack([n, -n]), np.stack([u, v]), np.stack([v, u]),
                                np.full(2, side), np.full(2, side), (0, 0))  # fmt: skip
        panels = plate if panels is None else panels + plate
    g = geometry.Geometry(panels, 2.0, np.zeros(3), np.diag([4e-3, 2e-2, 2e-2]), 0.01, 0.34)

    def potential(e):
        return sum(area * d * (e @ n) * jnp.abs(e @ n) for n, _, d, area in plates) / (0.01 * 0.34)

    return g, potential


def test_keel_plates_moment_has_a_potential_and_keeps_the_jacobi_integral():
    """The panel moment of `_keel_plates` is e × ∇U of its closed-form U (from `aero.coefficients`,
    to rounding). The fit finds it: U within the fit error, swirl < 1e-3 of the potential part,
    what remains being the projection's error on the kinks |n·e| = 0. On the orbit with gravity
    gradient the Jacobi integral then changes by exactly the work of that residual swirl
    (scipy, alongside; measured 1.7e-4 of the energy scale over half an orbit at degree 10,
    8e-5 at 14), and not at all (1e-11) with the fit's potential part alone."""
    g, potential = _keel_plates()
    alpha, phi = _random_directions(50, 11)
    e = np.asarray(aero.flow_direction(alpha, phi))
    grad = jax.vmap(jax.grad(potential))(jnp.asarray(e))
    panel = _panel_moment(g, alpha, phi, NO_SHADOW)
    np.testing.assert_allclose(panel, np.cross(e, np.asarray(grad)), rtol=0, atol=1e-13)
    field = aero.panel_moment_field(g, NO_SHADOW, degree=10)
    assert float(field.swirl_rms) < 1e-3 * float(field.potential_rms)
    U = np.asarray(field.potential_at(e))
    exact = np.asarray(potential(jnp.asarray(e)))
    np.testing.assert_allclose(U - U.mean(), exact - exact.mean(), rtol=0, atol=float(field.fit_error))
    sat = nj.Satellite.from_geometry(g, flow=NO_SHADOW)
    n = float(orbital_rate(H))
    y0 = rigid_body.initial_state(jnp.array([0.004, 0.003, -0.002]), 0.9, 0.6, 0.4)
    y0 = (rigid_body.absolute_rates(y0[0], y0[1], y0[2], n), y0[1], y0[2])
    t1 = float(fm.horizon(H, 0.5))
    for moment in (field, field.potential_part()):
        rb = rigid_body.RigidBodyModel.from_satellite(sat, H, ATM, orbit=True, moment=moment)
        scale = abs(float(rb.a)) + float(jnp.sum(rb.inertia * y0[0] ** 2))
        drift = float(rigid_body.jacobi_integral(rb, _final(rb, y0, t1, 0.1)) - rigid_body.jacobi_integral(rb, y0))
        if moment is field:
            assert 1e-6 * scale < abs(drift) < 3e-4 * scale
            np.testing.assert_allclose(drift, _jacobi_reference(sat, field, n, y0, t1)[9], rtol=1e-6)
        else:
            assert abs(drift) < 1e-11 * scale


def test_full_model_options_and_record():
    g = presets.samsat_qb50_geometry()
    model = fm.FullModel.with_panels(g, degree=10, orbits=1.0)  # the degree of the box's other fits: one compilation
    record = model.describe()
    assert record["aerodynamic_moment"].startswith("panels")
    assert record["moment_fit"]["degree"] == 10 and record["moment_fit"]["fit_error"] > 0
    assert fm.FullModel().describe()["aerodynamic_moment"] == "m0 sin α (roll-averaged)"
    with pytest.raises(ValueError, match="aerodynamics"):
        fm.FullModel(aerodynamics="panel")
    with pytest.raises(ValueError, match="moment"):
        fm.FullModel(aerodynamics="panels")
    with pytest.raises(ValueError, match="moment"):
        fm.FullModel(moment=model.moment)
    with pytest.raises(ValueError, match="degree"):
        aero.panel_moment_field(g, degree=0)
