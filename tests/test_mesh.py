"""CAD meshes as panel bodies (nanosat_jax.mesh): against primitives, closed forms and hand geometry."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest
import trimesh
from scipy.special import erf

from nanosat_jax import aero, geometry, mesh
from nanosat_jax.satellite import Satellite

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "meshes"

BOLTZMANN = 1.380649e-23
AMU = 1.66053906660e-27

L, W, H = 0.34, 0.1, 0.12
CM_OFFSET = 0.03
ALPHA = np.radians([0.0, 20.0, 75.0, 130.0, 180.0])
PHI = np.radians([0.0, 33.0, 100.0, 250.0, 10.0])

INELASTIC = aero.FlowModel(surface=aero.Inelastic())
DIFFUSE = aero.FlowModel(surface=aero.Diffuse.at_altitude(300e3))


def _max_diff(a: aero.Coefficients, b: aero.Coefficients) -> float:
    pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b))
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in pairs)


# Finned block (examples/meshes/finned_block.stl, in m): a slab x ∈ [−0.15, 0.15], z ∈ [0, 0.05]
# with a fin x ∈ [−0.15, −0.10], z ∈ [0.05, 0.15] on its rear, extruded over y ∈ [−0.05, 0.05].
# The profile is counter-clockwise in (x, z); the fin's front face is split at z = 0.10.
PROFILE = np.array([(0.15, 0), (0.15, 0.05), (-0.10, 0.05), (-0.10, 0.10), (-0.10, 0.15), (-0.15, 0.15), (-0.15, 0)])
HALF_DEPTH = 0.05


FINNED_DIRECTIONS = 6  # directions per coefficients call on the finned block: export_coefficients' 3 × 2 grid


def _finned_loads(geo, alpha, phi, flow) -> aero.Coefficients:
    """`aero.coefficients` of the finned block at directions (α, φ) (rad, scalars or 1-D), as
    numpy arrays: the call is padded to FINNED_DIRECTIONS with repeats of the first direction, so
    each flow compiles once however many directions a test needs."""
    scalar = np.ndim(alpha) == np.ndim(phi) == 0
    alpha, phi = np.broadcast_arrays(np.atleast_1d(alpha), np.atleast_1d(phi))
    n = alpha.size
    pad = lambda x: np.concatenate([x, np.full(FINNED_DIRECTIONS - n, x[0])])  # noqa: E731
    out = aero.coefficients(geo, pad(alpha), pad(phi), flow)
    return jax.tree.map(lambda x: np.asarray(x)[0] if scalar else np.asarray(x)[:n], out)


def _finned_block() -> trimesh.Trimesh:
    n = len(PROFILE)
    ring = lambda y: np.column_stack([PROFILE[:, 0], np.full(n, y), PROFILE[:, 1]])  # noqa: E731
    cap = [(0, 1, 2), (0, 2, 6), (2, 3, 6), (3, 5, 6), (3, 4, 5)]
    faces = cap + [(a + n, c + n, b + n) for a, b, c in cap]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j + n, j), (i, i + n, j + n)]
    out = trimesh.Trimesh(np.concatenate([ring(-HALF_DEPTH), ring(HALF_DEPTH)]), np.array(faces), process=False)
    assert out.is_watertight and out.volume > 0
    return out


def _box_inertia(mass, a, b, c):
    return mass / 12 * np.diag([b**2 + c**2, a**2 + c**2, a**2 + b**2])


def _parallel_axis(mass, r):
    r = np.asarray(r, float)
    return mass * (r @ r * np.eye(3) - np.outer(r, r))


# --- the box -------------------------------------------------------------------------------------


def test_box_mesh_equals_box_primitive():
    """12 triangles of trimesh's box give the box primitive's coefficients (Inelastic, Diffuse,
    with and without shadowing), reference quantities and homogeneous inertia."""
    primitive = geometry.box(L, W, 2.0, cm_offset=CM_OFFSET, height=H)
    meshed = mesh.from_trimesh(trimesh.creation.box(extents=(L, W, H)), mass=2.0, center_of_mass=[CM_OFFSET, 0, 0])
    assert len(meshed.panels.component) == 12 and set(meshed.panels.component) == {0}
    np.testing.assert_allclose([meshed.ref_area, meshed.ref_length], [W * H, L], rtol=1e-15)
    np.testing.assert_allclose(meshed.inertia, _box_inertia(2.0, L, W, H), rtol=1e-12, atol=1e-18)
    # Every triangle its own component: the triangle ray test runs on every pair and, the box being
    # convex, must hide nothing (the rays from leeward faces cross the body and leave it).
    box = trimesh.creation.box(extents=(L, W, H))
    split = geometry.Geometry(mesh.triangle_panels(box.vertices, box.faces), 2.0, meshed.cm, meshed.inertia, W * H, L)
    for flow in (INELASTIC, DIFFUSE):
        ref = aero.coefficients(primitive, ALPHA, PHI, flow)
        assert _max_diff(aero.coefficients(meshed, ALPHA, PHI, flow), ref) < 5e-15
        assert _max_diff(aero.coefficients(split, ALPHA, PHI, flow), ref) < 5e-15


def test_obj_box_satellite_matches_from_box():
    """The shipped 3U OBJ (mm, long axis z) becomes the satellite `Satellite.from_box` gives:
    m0 = −2Δ/l and the eq. (3) fit (on the same 181 angles) of the closed-form β(α)."""
    delta, mass = 0.02, 4.0
    geo = mesh.from_file(EXAMPLES / "cubesat_3u.obj", units="mm", axis="z", mass=mass, center_of_mass=[delta, 0, 0])
    sat = Satellite.from_geometry(geo, flow=INELASTIC, num=181)
    ref = Satellite.from_box(0.1, 0.3405, mass, delta)
    fit, _ = aero.fit_cos_series(lambda a: aero.box_ballistic_coefficient(a, 0.1, 0.3405, mass), 6, num=181)
    np.testing.assert_allclose(sat.m0, -2 * delta / 0.3405, rtol=1e-9)
    np.testing.assert_allclose(sat.ballistic_coeffs, fit, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose([sat.Jx, sat.Jn], [ref.Jx, ref.Jn], rtol=1e-12)
    np.testing.assert_allclose([sat.S, sat.l], [0.01, 0.3405], rtol=1e-12)


# --- the sphere: Sentman's closed form -------------------------------------------------------------


def _sphere_drag(s, wall_over_gas):
    """Free-molecular drag coefficient (on πr²) of a diffusely re-emitting sphere at molecular
    speed ratio s, full accommodation to the wall temperature T_w (Schaaf & Chambré 1958; Bird,
    Molecular Gas Dynamics, 1994, eq. 7.67): e^{−s²}(2s² + 1)/(√π s³) + (4s⁴ + 4s² − 1) erf(s)/(2s⁴)
    + (2√π / 3s) √(T_w/T)."""
    return (
        np.exp(-(s**2)) * (2 * s**2 + 1) / (np.sqrt(np.pi) * s**3)
        + (4 * s**4 + 4 * s**2 - 1) * erf(s) / (2 * s**4)
        + 2 * np.sqrt(np.pi) / (3 * s) * np.sqrt(wall_over_gas)
    )


@pytest.mark.parametrize("speed", [7.7e3, 1.5e3])
def test_icosphere_diffuse_drag_converges_to_sentman_sphere(speed):
    """Inscribed icospheres: the error falls ×4 per subdivision (the O(h²) area deficit of flat
    triangles) below 1.5e-3 at 5120 triangles, and the Richardson extrapolation of the last two
    agrees with the closed form to 2e-5. Errors by subdivision 1–4 (80–5120 triangles): 7.1e-2,
    1.9e-2, 4.8e-3, 1.2e-3 at both s = 7.55 and s = 1.47; Richardson −4e-6 and −5e-6."""
    gas, wall, molecule = 1000.0, 300.0, 16 * AMU
    s = speed / np.sqrt(2 * BOLTZMANN * gas / molecule)
    exact = _sphere_drag(s, wall / gas)
    surface = aero.Diffuse.from_conditions(speed, gas, molecule, wall, accommodation=1.0)
    flow = aero.FlowModel(surface=surface, shadowing=None)
    radius, drags = 0.2, []
    for subdivisions in range(1, 5):
        sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
        geo = mesh.from_trimesh(sphere, mass=1.0, ref_area=np.pi * radius**2, ref_length=2 * radius)
        drags.append(float(aero.coefficients(geo, np.radians(37.0), np.radians(71.0), flow).drag))
    errors = np.abs(np.array(drags) / exact - 1)
    assert np.all(np.diff(errors) < 0) and np.all(errors[1:] / errors[:-1] < 0.3)
    assert errors[-1] < 1.5e-3
    assert abs((4 * drags[-1] - drags[-2]) / 3 / exact - 1) < 2e-5


# --- shadowing on a concave mesh -----------------------------------------------------------------


def test_concave_mesh_shadow_against_hand_geometry():
    """Finned block, flow from ahead and below at tan α = 0.2 (φ = π): the slab hides the fin's
    front face below z = 0.05 + 0.25 tan α = 0.10 (a triangle edge, so the sampled shadow is exact).
    Inelastic: F = −2 q S_sil e_V with S_sil the silhouette (vertex projections of the profile),
    the moment from the visible faces, and unshadowed − shadowed = the hidden rectangle as a
    rectangular panel of `geometry`."""
    geo = mesh.from_trimesh(_finned_block(), mass=1.0)
    assert len(set(geo.panels.component)) == 24
    alpha, phi = np.arctan(0.2), np.pi
    e_v = np.asarray(aero.flow_direction(alpha, phi))
    S, l, cm = float(geo.ref_area), float(geo.ref_length), np.asarray(geo.cm)
    shadowed = _finned_loads(geo, alpha, phi, aero.FlowModel(surface=aero.Inelastic(), shadowing=aero.Shadowing(3)))
    unshadowed = _finned_loads(geo, alpha, phi, aero.FlowModel(surface=aero.Inelastic(), shadowing=None))
    # The silhouette across the flow: the extent of the profile along (sin α, cos α) times the depth.
    across = PROFILE @ np.array([np.sin(alpha), np.cos(alpha)])
    silhouette = 2 * HALF_DEPTH * (across.max() - across.min())
    np.testing.assert_allclose(shadowed.force, -2 * silhouette * e_v / S, rtol=1e-13, atol=1e-15)
    c, s = np.cos(alpha), np.sin(alpha)
    visible = [  # (centroid, area × cos θ) of the wetted faces the slab does not hide
        ((0.15, 0, 0.025), 0.005 * c),  # slab front
        ((-0.10, 0, 0.125), 0.005 * c),  # upper half of the fin front
        ((0.0, 0, 0.0), 0.03 * s),  # slab bottom
    ]
    moment = sum(np.cross(np.array(r) - cm, -2 * a * e_v) for r, a in visible) / (S * l)
    np.testing.assert_allclose(shadowed.moment, moment, rtol=1e-12, atol=1e-15)
    assert abs(float(unshadowed.drag - shadowed.drag) - 2 * 0.005 * c / S) < 1e-13

    hidden = geometry.Geometry(
        geometry.Panels([[-0.10, 0, 0.075]], [[1.0, 0, 0]], [[0, 1.0, 0]], [[0, 0, 1.0]], [0.1], [0.05], (0,)),
        1.0, cm, geo.inertia, S, l,
    )
    lost = aero.coefficients(hidden, alpha, phi, aero.FlowModel(surface=aero.Inelastic(), shadowing=None))
    np.testing.assert_allclose(np.asarray(unshadowed.force) - np.asarray(shadowed.force), lost.force, atol=1e-14)
    np.testing.assert_allclose(np.asarray(unshadowed.moment) - np.asarray(shadowed.moment), lost.moment, atol=1e-14)
    # Diffuse: the hidden windward rectangle's loss dominates (the leeward rear face, whose rays
    # leave the fin and re-enter the slab top, loses thermal flux too).
    on = _finned_loads(geo, alpha, phi, aero.FlowModel(surface=DIFFUSE.surface, shadowing=aero.Shadowing(3)))
    diffuse_off = aero.FlowModel(surface=DIFFUSE.surface, shadowing=None)
    off = _finned_loads(geo, alpha, phi, diffuse_off)
    assert float(off.drag - on.drag) > 0.9 * float(aero.coefficients(hidden, alpha, phi, diffuse_off).drag) > 0.1

    # Nothing is hidden in flow from ahead (α = 0), from above (φ = 0) or from the side (φ = ±π/2,
    # the fin lying behind the slab): shadowed equals unshadowed, leeward faces included (Diffuse).
    alphas, phis = np.radians([0.0, 15.0, 60.0, 40.0, 40.0]), np.radians([0.0, 0.0, 0.0, 90.0, 270.0])
    for surface in (aero.Inelastic(), DIFFUSE.surface):
        on = _finned_loads(geo, alphas, phis, aero.FlowModel(surface=surface, shadowing=aero.Shadowing(3)))
        off = _finned_loads(geo, alphas, phis, aero.FlowModel(surface=surface, shadowing=None))
        assert _max_diff(on, off) < 5e-15


def test_concave_mesh_shadow_against_rasterised_silhouette():
    """An oblique flow (shadow edges cross the triangles): the Inelastic drag S_p = C_xa S / 2 is the
    silhouette area, counted on a 600 × 600 grid of lines along e_V that hit the slab or the fin
    (slab test of each box); the sampled shadow converges to it (8 → 24 samples per edge)."""
    geo = mesh.from_trimesh(_finned_block(), mass=1.0)
    alpha, phi = np.radians(25.0), np.radians(200.0)
    e_v = np.asarray(aero.flow_direction(alpha, phi))
    boxes = [((-0.15, -HALF_DEPTH, 0.0), (0.15, HALF_DEPTH, 0.05)), ((-0.15, -HALF_DEPTH, 0.05), (-0.10, HALF_DEPTH, 0.15))]
    u = np.cross(e_v, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(e_v, u)
    half, count = 0.2, 600
    grid = (np.arange(count) + 0.5) / count * 2 * half - half
    points = grid[:, None, None] * u + grid[None, :, None] * v  # lines p + t e_V through the body centre
    dark = np.zeros((count, count), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t0, t1 = (np.array(lo) - points) / e_v, (np.array(hi) - points) / e_v
            enter, leave = np.minimum(t0, t1).max(-1), np.maximum(t0, t1).min(-1)
            dark |= enter <= leave
    raster = dark.sum() * (2 * half / count) ** 2
    assert not dark[0].any() and not dark[-1].any() and not dark[:, 0].any() and not dark[:, -1].any()
    errors = []
    for samples in (8, 24):
        flow = aero.FlowModel(surface=aero.Inelastic(), shadowing=aero.Shadowing(samples))
        projected = float(_finned_loads(geo, alpha, phi, flow).drag) * float(geo.ref_area) / 2
        errors.append(abs(projected / raster - 1))
    off = aero.FlowModel(surface=aero.Inelastic(), shadowing=None)
    unshadowed = float(_finned_loads(geo, alpha, phi, off).drag) * float(geo.ref_area) / 2
    assert unshadowed / raster - 1 > 0.05  # the fin's front face is partly hidden
    assert errors[1] < errors[0] and errors[1] < 2e-3


# --- mass properties, units, axes, orientation ---------------------------------------------------


def test_solid_and_shell_mass_properties_against_formulas():
    """Solid: the homogeneous box m(b² + c²)/12 and the finned block as two boxes (parallel axes);
    shell: the box as six plates of uniform area density, a flat sheet as one plate."""
    box = mesh.from_trimesh(trimesh.creation.box(extents=(L, W, H)), mass=3.0)
    np.testing.assert_allclose(box.inertia, _box_inertia(3.0, L, W, H), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(box.cm, 0.0, atol=1e-16)

    block = mesh.from_trimesh(_finned_block(), mass=2.0)
    parts = [(2.0 * 0.75, (0.0, 0, 0.025), (0.3, 0.1, 0.05)), (2.0 * 0.25, (-0.125, 0, 0.10), (0.05, 0.1, 0.10))]
    cm = sum(m * np.array(c) for m, c, _ in parts) / 2.0
    inertia = sum(_box_inertia(m, *d) + _parallel_axis(m, np.array(c) - cm) for m, c, d in parts)
    np.testing.assert_allclose(block.cm, cm, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(block.inertia, inertia, rtol=1e-12, atol=1e-16)

    shell = mesh.from_trimesh(trimesh.creation.box(extents=(L, W, H)), mass=3.0, mass_model="shell")
    sigma = 3.0 / (2 * (L * W + L * H + W * H))
    plates = []  # (mass, centre, in-plane sizes along the axes, normal axis)
    for axis, (a, b) in enumerate([(W, H), (L, H), (L, W)]):
        size = np.array([L, W, H])
        dims = size.copy()
        dims[axis] = 0.0
        for sign in (1, -1):
            centre = np.zeros(3)
            centre[axis] = sign * size[axis] / 2
            plates.append((sigma * a * b, centre, dims))
    expected = sum(_box_inertia(m, *d) + _parallel_axis(m, c) for m, c, d in plates)
    np.testing.assert_allclose(shell.inertia, expected, rtol=1e-12, atol=1e-18)

    sheet = trimesh.Trimesh([[-0.1, -0.05, 0], [0.1, -0.05, 0], [0.1, 0.05, 0], [-0.1, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    plate = mesh.from_trimesh(sheet, mass=0.5, mass_model="shell", ref_area=0.02, ref_length=0.2)
    np.testing.assert_allclose(plate.inertia, _box_inertia(0.5, 0.2, 0.1, 0.0), rtol=1e-12, atol=1e-18)


def test_open_sheet_is_a_two_sided_plate():
    """An open mesh (one rectangle as two triangles) gives the two-panel plate of `geometry`
    (Diffuse), and the inelastic force −2 A |n·e_V| e_V / S."""
    sheet = trimesh.Trimesh([[-0.1, -0.05, 0], [0.1, -0.05, 0], [0.1, 0.05, 0], [-0.1, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    geo = mesh.from_trimesh(
        sheet, mass=0.5, mass_model="shell", center_of_mass=[0.03, 0, 0.01], ref_area=0.01, ref_length=0.3
    )
    assert len(geo.panels.component) == 4
    z, x, y = np.eye(3)[2], np.eye(3)[0], np.eye(3)[1]
    plate = geometry.Panels([[0.0, 0, 0]] * 2, [z, -z], [x, y], [y, x], [0.2, 0.1], [0.1, 0.2], (0, 0))
    ref = geometry.Geometry(plate, 0.5, geo.cm, geo.inertia, 0.01, 0.3)
    assert _max_diff(aero.coefficients(geo, ALPHA, PHI, DIFFUSE), aero.coefficients(ref, ALPHA, PHI, DIFFUSE)) < 5e-15
    e_v = np.asarray(aero.flow_direction(ALPHA, PHI))
    force = -2 * 0.02 * np.abs(e_v[:, 2:]) * e_v / 0.01
    np.testing.assert_allclose(aero.coefficients(geo, ALPHA, PHI, INELASTIC).force, force, rtol=1e-13, atol=1e-15)


def test_units_axes_rotation_and_orientation():
    """mm, cm and inches equal metres; a mesh whose forward axis is +z or −y (axis=...) equals
    the box primitive; an explicit rotation undoes a rotated finned block (shadows included);
    inverted and mixed windings are repaired."""
    block = _finned_block()
    ref = mesh.from_trimesh(block, mass=1.0)
    alpha, phi = ALPHA[1:4], PHI[1:4]
    flow = aero.FlowModel(surface=DIFFUSE.surface, shadowing=aero.Shadowing(3))
    expected = _finned_loads(ref, alpha, phi, flow)

    def same(geo):
        assert _max_diff(_finned_loads(geo, alpha, phi, flow), expected) < 1e-12
        np.testing.assert_allclose(geo.inertia, ref.inertia, rtol=1e-10, atol=1e-16)
        np.testing.assert_allclose([geo.ref_area, geo.ref_length], [ref.ref_area, ref.ref_length], rtol=1e-12)

    for units, per_metre in (("mm", 1000.0), ("cm", 100.0), ("in", 1 / 0.0254)):
        same(mesh.from_trimesh(trimesh.Trimesh(block.vertices * per_metre, block.faces), mass=1.0, units=units))
    rotation = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))[:3, :3]
    # mesh = Rᵀ body, so body = R mesh.
    same(mesh.from_trimesh(trimesh.Trimesh(block.vertices @ rotation, block.faces), mass=1.0, rotation=rotation))
    faces = block.faces.copy()
    same(mesh.from_trimesh(trimesh.Trimesh(block.vertices, faces[:, ::-1]), mass=1.0))
    faces[::3] = faces[::3, ::-1]
    same(mesh.from_trimesh(trimesh.Trimesh(block.vertices, faces), mass=1.0))

    primitive = geometry.box(L, W, 2.0, cm_offset=CM_OFFSET, height=H)
    box_ref = aero.coefficients(primitive, ALPHA, PHI, DIFFUSE)
    # Forward +z: body (x, y, z) = mesh (z, x, y); forward −y: body (x, y, z) = mesh (−y, −z, x).
    # The box's centre lies Δ behind the centre of mass (the body origin).
    for axis, extents, centre in (("z", (W, H, L), (0, 0, -CM_OFFSET)), ("-y", (H, L, W), (0, CM_OFFSET, 0))):
        box = trimesh.creation.box(extents=extents)
        box.apply_translation(centre)
        geo = mesh.from_trimesh(box, mass=2.0, axis=axis, center_of_mass=[0, 0, 0])
        assert _max_diff(aero.coefficients(geo, ALPHA, PHI, DIFFUSE), box_ref) < 5e-15
        np.testing.assert_allclose(geo.inertia, _box_inertia(2.0, L, W, H), rtol=1e-12, atol=1e-18)


# --- files ---------------------------------------------------------------------------------------


def test_shipped_files_and_stl_obj_round_trip(tmp_path):
    """The shipped STL is the finned block in mm; the OBJ box and its binary and ASCII STL exports
    give the same coefficients."""
    shipped = mesh.from_file(EXAMPLES / "finned_block.stl", units="mm", mass=1.0)
    ref = mesh.from_trimesh(_finned_block(), mass=1.0)
    flow = aero.FlowModel(surface=aero.Inelastic(), shadowing=aero.Shadowing(3))
    assert _max_diff(_finned_loads(shipped, ALPHA, PHI, flow), _finned_loads(ref, ALPHA, PHI, flow)) < 1e-12
    np.testing.assert_allclose(shipped.cm, ref.cm, atol=1e-15)

    obj = EXAMPLES / "cubesat_3u.obj"
    loaded = trimesh.load(obj, force="mesh")
    loaded.export(tmp_path / "binary.stl")
    loaded.export(tmp_path / "ascii.stl", file_type="stl_ascii")
    assert (tmp_path / "binary.stl").read_bytes()[80:84] == (12).to_bytes(4, "little")  # binary STL: triangle count
    assert (tmp_path / "ascii.stl").read_text().startswith("solid")
    kwargs = dict(units="mm", axis="z", mass=4.0, center_of_mass=[0.02, 0, 0])
    expected = aero.coefficients(mesh.from_file(obj, **kwargs), ALPHA, PHI, DIFFUSE)
    for name in ("binary.stl", "ascii.stl"):
        assert _max_diff(aero.coefficients(mesh.from_file(tmp_path / name, **kwargs), ALPHA, PHI, DIFFUSE), expected) < 1e-14


def test_export_csv_json_round_trip_and_overwrite(tmp_path, compilations):
    """Both tables reload (numpy.loadtxt, json) to the coefficients on the grid; the header
    records S, l and the flow; an existing file is refused and left as it was."""
    geo = mesh.from_file(EXAMPLES / "finned_block.stl", units="mm", mass=1.0)
    alpha_deg, phi_deg = np.array([0.0, 30.0, 90.0]), np.array([0.0, 180.0])
    flow = aero.FlowModel(surface=DIFFUSE.surface, shadowing=aero.Shadowing(3))
    grid_a, grid_p = np.meshgrid(alpha_deg, phi_deg, indexing="ij")
    ref = _finned_loads(geo, np.radians(grid_a.ravel()), np.radians(grid_p.ravel()), flow)
    expected = np.column_stack([grid_a.ravel(), grid_p.ravel(), ref.force, ref.moment, ref.drag, ref.pitch])

    csv_path, json_path = tmp_path / "table.csv", tmp_path / "table.json"
    mesh.export_coefficients(geo, csv_path, alpha_deg=alpha_deg, phi_deg=phi_deg, flow=flow)
    mesh.export_coefficients(geo, json_path, alpha_deg=alpha_deg, phi_deg=phi_deg, flow=flow)
    np.testing.assert_array_equal(np.loadtxt(csv_path, delimiter=","), expected)
    data = json.loads(json_path.read_text())
    np.testing.assert_array_equal(np.column_stack([data["columns"][c] for c in mesh.COLUMNS]), expected)
    assert data["reference_area_m2"] == float(geo.ref_area) and data["reference_length_m"] == float(geo.ref_length)
    assert data["flow"]["surface"]["speed_ratio"] == float(flow.surface.speed_ratio)
    assert data["flow"]["shadowing"] == {"samples": 3, "width_m": 0.0}
    for path in (csv_path, json_path):
        header, columns = mesh.load_coefficients(path)
        assert header["reference_area_m2"] == float(geo.ref_area) and header["flow"] == data["flow"]
        np.testing.assert_array_equal(np.column_stack([columns[c] for c in mesh.COLUMNS]), expected)

    # A new table is refused before anything is computed (a grid of another size compiles
    # nothing), then, at other angles of the same grid size, replaces the old one.
    before = csv_path.read_bytes()
    with compilations() as compiled, pytest.raises(FileExistsError, match="overwrite=True"):
        mesh.export_coefficients(geo, csv_path, alpha_deg=np.linspace(0.0, 170.0, 7), phi_deg=phi_deg, flow=flow)
    assert compiled == []
    assert csv_path.read_bytes() == before
    mesh.export_coefficients(geo, csv_path, alpha_deg=alpha_deg + 10.0, phi_deg=phi_deg, flow=flow, overwrite=True)
    replaced = np.loadtxt(csv_path, delimiter=",", ndmin=2)
    assert replaced.shape == expected.shape
    np.testing.assert_array_equal(replaced[:, :2], expected[:, :2] + [10.0, 0.0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv", "table.json"]  # no temporary files left


def test_bad_input_raises_value_error(tmp_path):
    box = trimesh.creation.box(extents=(L, W, H))
    with pytest.raises(ValueError, match="path: no mesh file"):
        mesh.from_file(tmp_path / "missing.stl", mass=1.0)
    (tmp_path / "junk.stl").write_text("not a mesh")
    with pytest.raises(ValueError, match="path"):
        mesh.from_file(tmp_path / "junk.stl", mass=1.0)
    with pytest.raises(ValueError, match="units must be one of .* got 'furlong'"):
        mesh.from_trimesh(box, mass=1.0, units="furlong")
    for mass in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="mass must be a positive"):
            mesh.from_trimesh(box, mass=mass)
    with pytest.raises(ValueError, match="mass_model must be"):
        mesh.from_trimesh(box, mass=1.0, mass_model="hollow")
    with pytest.raises(ValueError, match="axis must be one of"):
        mesh.from_trimesh(box, mass=1.0, axis="w")
    with pytest.raises(ValueError, match="proper rotation"):
        mesh.from_trimesh(box, mass=1.0, rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="inertia must be symmetric positive definite"):
        mesh.from_trimesh(box, mass=1.0, inertia=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="center_of_mass must be"):
        mesh.from_trimesh(box, mass=1.0, center_of_mass=[0.0, 0.0])
    opened = trimesh.Trimesh(box.vertices, box.faces[:-1])
    opened.export(tmp_path / "open.stl")
    with pytest.raises(ValueError, match=r"open\.stl: mass_model='solid' needs a closed \(watertight\) mesh, but 3 edges"):
        mesh.from_file(tmp_path / "open.stl", mass=1.0)
    sheet = trimesh.Trimesh([[0, -0.05, -0.05], [0, 0.05, -0.05], [0, 0.05, 0.05]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="ref_length must be positive"):
        mesh.from_trimesh(sheet, mass=1.0, mass_model="shell")
    geo = mesh.from_trimesh(box, mass=1.0)
    with pytest.raises(ValueError, match="suffix must be .csv or .json"):
        mesh.export_coefficients(geo, tmp_path / "t.txt", alpha_deg=[0.0], phi_deg=[0.0])
    with pytest.raises(ValueError, match="alpha_deg must be"):
        mesh.export_coefficients(geo, tmp_path / "t.csv", alpha_deg=[], phi_deg=[0.0])


# --- gradients -----------------------------------------------------------------------------------


def test_gradient_in_mesh_scale_matches_finite_differences():
    """d/dλ of C_xa + m for the finned block scaled by λ (smooth shadows, width 2 mm, in a
    direction where the slab hides part of the fin), against central differences."""
    block = _finned_block()
    base = mesh.from_trimesh(block, mass=1.0)
    flow = aero.FlowModel(surface=DIFFUSE.surface, shadowing=aero.Shadowing(samples=3, width=2e-3))
    alpha, phi = np.radians(14.0), np.radians(170.0)

    def f(scale):
        panels = mesh.triangle_panels(scale * block.vertices, block.faces)
        geo = geometry.Geometry(panels, 1.0, scale * base.cm, base.inertia, base.ref_area, base.ref_length)
        out = aero.coefficients(geo, alpha, phi, flow)
        return out.drag + out.pitch

    grad = float(jax.jit(jax.grad(f))(1.0))  # jit: one program (forward and backward pass)
    h = 1e-5
    fd = float((f(1.0 + h) - f(1.0 - h)) / (2 * h))
    built = aero.coefficients(base, alpha, phi, flow)
    assert abs(float(f(1.0) - built.drag - built.pitch)) < 1e-13  # the same body as from_trimesh
    assert abs(grad - fd) < 1e-6 * max(1.0, abs(fd)) and abs(grad) > 1e-3
