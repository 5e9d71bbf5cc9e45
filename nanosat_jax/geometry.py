"""Flat-plate panel geometry and mass properties of CubeSat-like bodies (SI units).

Body axes: x is the longitudinal axis pointing forward (into the flow when the satellite is
stable), y and z complete a right-handed frame. Builders place the geometric centre of the
CubeSat box at the origin, so its front face is at x = +L/2.

A body is a set of one-sided rectangular panels (centre, outward unit normal, two unit edge
directions and the edge lengths). A thin plate (a stabilizer feather) is two panels back to back. Panels carry
a static ``component`` index: the panels of one convex component (a box, one plate) never shadow
each other, which is what lets the shadow test skip those pairs.

Panels may instead be triangles (``vertices`` given, as `nanosat_jax.mesh` builds from a CAD
mesh): the same centre, normal and area, sampled and ray-tested as triangles.

Every field is a float64 array, so builders are differentiable in their design parameters (box
length, stabilizer size and cant, ballast position) and vmap over batches of designs.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _checks

__all__ = [
    "box",
    "box_panels",
    "cubesat",
    "cubesat_length",
    "feather_panels",
    "Geometry",
    "Panels",
    "plate_panels",
    "SIX_U",
    "UNIT_LENGTH",
    "UNIT_WIDTH",
]

UNIT_LENGTH = 0.1135
"""Length of one CubeSat unit along the axis, m (CubeSat Design Specification: 1U is 113.5 mm;
2U 227 mm, 3U 340.5 mm)."""

UNIT_WIDTH = 0.1
"""Side of the 1U–3U square cross-section, m."""

SIX_U = (0.366, 0.2263, 0.1)
"""6U envelope (length, width, height), m (CubeSat Design Specification)."""


def _f64(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


def _optional_f64(x) -> Array | None:
    return None if x is None else _f64(x)


class Panels(eqx.Module):
    """N one-sided rectangular (or, with ``vertices``, triangular) plates, body axes.

    Attributes:
        centres: (N, 3) panel centres, m.
        normals: (N, 3) outward unit normals: the gas hits a panel when n·e_V > 0.
        axis_u, axis_v: (N, 3) unit in-plane edge directions, axis_u × axis_v = normal.
        size_u, size_v: (N,) full edge lengths along axis_u, axis_v, m (zero is allowed: a
            collapsed panel has no area and shadows nothing, with finite gradients).
        component: static index of the convex component each panel belongs to.
        vertices: None for rectangles; for triangles (N, 3, 3) corners (m), counter-clockwise
            about the normal. Then centres are the centroids, axis_u the first edge's direction,
            size_u its length and size_v = area / size_u (so size_u × size_v is the area).
        neighbours: with ``vertices``, the static index of the panel across the edge opposite
            each corner (−1 for none): the shadow test closes the seams between faces that the
            ray enters side by side and leaves the silhouette edges open (grazing rays pass).
    """

    centres: Float[Array, "n 3"] = eqx.field(converter=_f64)
    normals: Float[Array, "n 3"] = eqx.field(converter=_f64)
    axis_u: Float[Array, "n 3"] = eqx.field(converter=_f64)
    axis_v: Float[Array, "n 3"] = eqx.field(converter=_f64)
    size_u: Float[Array, " n"] = eqx.field(converter=_f64)
    size_v: Float[Array, " n"] = eqx.field(converter=_f64)
    component: tuple[int, ...] = eqx.field(static=True)
    vertices: Float[Array, "n 3 3"] | None = eqx.field(default=None, converter=_optional_f64)
    neighbours: tuple[tuple[int, int, int], ...] | None = eqx.field(default=None, static=True)

    @property
    def areas(self) -> Float[Array, " n"]:
        """Panel areas, m²."""
        return self.size_u * self.size_v

    def __add__(self, other: "Panels") -> "Panels":
        shift = max(self.component, default=-1) + 1
        fields = ("centres", "normals", "axis_u", "axis_v", "size_u", "size_v")
        joined = [jnp.concatenate([getattr(self, f), getattr(other, f)]) for f in fields]
        if (self.vertices is None) != (other.vertices is None):
            raise ValueError("cannot join triangle panels (vertices given) with rectangular panels")
        if self.vertices is None:
            return Panels(*joined, self.component + tuple(c + shift for c in other.component))
        count = len(self.component)
        moved = tuple(tuple(j + count if j >= 0 else j for j in row) for row in other.neighbours)
        return Panels(
            *joined,
            self.component + tuple(c + shift for c in other.component),
            jnp.concatenate([self.vertices, other.vertices]),
            self.neighbours + moved,
        )

    def sample_points(self, per_side: int) -> tuple[Float[Array, "n k 3"], Float[Array, "n k"]]:
        """Cell-centred per_side × per_side grid of points on each panel and their areas, m, m².

        The cell centres average exactly to the panel centre, so an unshadowed panel gives the
        same moment from its samples as from its centre. A triangle is cut into per_side²
        congruent triangles (per_side parts on each edge) whose centroids are the points.
        """
        if self.vertices is not None:
            points = _triangle_sample_points(self.vertices, per_side)
            return points, jnp.broadcast_to(self.areas[:, None] / per_side**2, points.shape[:2])
        s = (np.arange(per_side) + 0.5) / per_side - 0.5
        su, sv = (a.ravel() for a in np.meshgrid(s, s, indexing="ij"))
        points = (
            self.centres[:, None, :]
            + (su[None, :] * self.size_u[:, None])[..., None] * self.axis_u[:, None, :]
            + (sv[None, :] * self.size_v[:, None])[..., None] * self.axis_v[:, None, :]
        )
        weights = jnp.broadcast_to(self.areas[:, None] / per_side**2, points.shape[:2])
        return points, weights


def _triangle_sample_points(vertices, per_side: int) -> Array:
    # Barycentric (λ1, λ2) of the centroids of the per_side² sub-triangles: per_side(per_side+1)/2
    # pointing like the triangle, per_side(per_side−1)/2 inverted, all of area A / per_side².
    n = per_side
    up = [((3 * i + 1) / (3 * n), (3 * j + 1) / (3 * n)) for i in range(n) for j in range(n - i)]
    down = [((3 * i + 2) / (3 * n), (3 * j + 2) / (3 * n)) for i in range(n) for j in range(n - 1 - i)]
    lam = np.array(up + down)
    v0, e1, e2 = vertices[:, 0], vertices[:, 1] - vertices[:, 0], vertices[:, 2] - vertices[:, 0]
    return v0[:, None, :] + lam[None, :, 0, None] * e1[:, None, :] + lam[None, :, 1, None] * e2[:, None, :]


class Geometry(eqx.Module):
    """Panels plus mass properties and the reference quantities of the coefficients.

    Attributes:
        panels: the wetted surface.
        mass: total mass, kg.
        cm: centre of mass (3,), body axes, m.
        inertia: (3, 3) inertia tensor about the centre of mass, kg m².
        ref_area: reference area S of C_xa and m (the box cross-section), m².
        ref_length: reference length l of m (the box length), m.
    """

    panels: Panels
    mass: Float[Array, ""] = eqx.field(converter=_f64)
    cm: Float[Array, " 3"] = eqx.field(converter=_f64)
    inertia: Float[Array, "3 3"] = eqx.field(converter=_f64)
    ref_area: Float[Array, ""] = eqx.field(converter=_f64)
    ref_length: Float[Array, ""] = eqx.field(converter=_f64)


def box_panels(length: ArrayLike, width: ArrayLike, height: ArrayLike | None = None, centre_x: ArrayLike = 0.0) -> Panels:
    """The six outward faces of a box length × width × height (x, y, z), one convex component.

    Face order: +x (front), −x (rear), +y, −y, +z, −z. ``height`` defaults to ``width``.
    """
    height = width if height is None else height
    L, W, H, x0 = (_f64(v) for v in (length, width, height, centre_x))
    ex, ey, ez = np.eye(3)
    normals = np.array([ex, -ex, ey, -ey, ez, -ez])
    half = jnp.stack([L, L, W, W, H, H]) / 2
    centres = normals * half[:, None] + x0 * ex
    # Axes chosen so that axis_u × axis_v is the outward normal.
    axis_u = np.array([ey, ez, ez, ex, ex, ey])
    axis_v = np.array([ez, ey, ex, ez, ey, ex])
    size_u = jnp.stack([W, H, H, L, L, W])
    size_v = jnp.stack([H, W, L, H, W, L])
    return Panels(centres, normals, axis_u, axis_v, size_u, size_v, (0,) * 6)


def plate_panels(
    centre: Float[ArrayLike, " 3"],
    u_dir: Float[ArrayLike, " 3"],
    v_dir: Float[ArrayLike, " 3"],
    u_len: Float[ArrayLike, ""],
    v_len: Float[ArrayLike, ""],
) -> Panels:
    """A thin flat plate u_len × v_len (m) centred at ``centre`` (m, body axes), as two back-to-back
    panels, one convex component.

    ``u_dir`` and ``v_dir`` are orthogonal unit edge directions; the two panels face ±u_dir × v_dir
    and share the centre, so the plate is wetted from either side. Add it to other panels with
    ``+`` (e.g. ``box_panels(L, W) + plate_panels(...)``); `feather_panels` builds its feathers so.
    """
    centre, u_dir, v_dir, u_len, v_len = (_f64(v) for v in (centre, u_dir, v_dir, u_len, v_len))
    n = jnp.cross(u_dir, v_dir)
    return Panels(
        jnp.stack([centre, centre]),
        jnp.stack([n, -n]),
        jnp.stack([u_dir, v_dir]),
        jnp.stack([v_dir, u_dir]),
        jnp.stack([u_len, v_len]),
        jnp.stack([v_len, u_len]),
        (0, 0),
    )


def feather_panels(
    count: int,
    length: ArrayLike,
    width: ArrayLike,
    cant: ArrayLike,
    hinge_x: ArrayLike,
    hinge_radius: ArrayLike,
    roll: ArrayLike = 0.0,
) -> Panels:
    """``count`` flat feathers (shuttlecock stabilizer), each a two-sided plate.

    Feather i is hinged at x = ``hinge_x`` at distance ``hinge_radius`` from the axis, roll angle
    ψ_i = roll + 2πi/count (ψ = 0 is the +z direction, ψ = π/2 the −y direction, matching the
    roll angle φ of e_V), and extends rearward by ``length`` at the cant angle δ = ``cant`` (rad)
    from the axis: δ = 0 lies along the body, δ = π/2 is a flat disc. Width ``width`` is tangential.
    """
    length, width, cant = _f64(length), _f64(width), _f64(cant)
    out = None
    for i in range(count):
        psi = roll + 2 * jnp.pi * i / count
        radial = jnp.stack([jnp.zeros_like(psi), -jnp.sin(psi), jnp.cos(psi)])
        tangential = jnp.stack([jnp.zeros_like(psi), -jnp.cos(psi), -jnp.sin(psi)])
        along = jnp.array([-1.0, 0.0, 0.0]) * jnp.cos(cant) + radial * jnp.sin(cant)
        hinge = jnp.array([1.0, 0.0, 0.0]) * hinge_x + radial * hinge_radius
        plate = plate_panels(hinge + 0.5 * length * along, along, tangential, length, width)
        out = plate if out is None else out + plate
    return out


def _box_inertia(mass, dims) -> Array:
    """Inertia tensor of a homogeneous box (or plate, one dim 0) about its centre, axis-aligned."""
    d2 = jnp.asarray(dims) ** 2
    return mass / 12 * jnp.diag(jnp.stack([d2[1] + d2[2], d2[0] + d2[2], d2[0] + d2[1]]))


def _combine(parts) -> tuple[Array, Array, Array]:
    """Total mass, centre of mass and inertia about it of parts (mass, centre, inertia at centre)."""
    mass = sum(m for m, _, _ in parts)
    cm = sum(m * c for m, c, _ in parts) / mass
    inertia = 0
    for m, c, J in parts:
        r = c - cm
        inertia = inertia + J + m * (jnp.dot(r, r) * jnp.eye(3) - jnp.outer(r, r))
    return mass, cm, inertia


def box(
    length: ArrayLike,
    width: ArrayLike,
    mass: ArrayLike,
    cm_offset: ArrayLike = 0.0,
    height: ArrayLike | None = None,
    inertia: ArrayLike | None = None,
) -> Geometry:
    """A homogeneous box length × width × height (m, height defaults to width) of ``mass`` (kg),
    centred at the origin, with the centre of mass ``cm_offset`` (m) ahead of the centre.

    Inertia (about the centre of mass) defaults to the homogeneous box's, unchanged by the
    offset (as in `Satellite.from_box`). S = width × height, l = length.
    """
    height = width if height is None else height
    for name, value in (("length", length), ("width", width), ("height", height), ("mass", mass)):
        if _checks.is_concrete(value):
            _checks.check_real(f"geometry.box: {name}", value, 0.0, lo_open=True)
    if _checks.is_concrete((cm_offset, length)):
        half = float(length) / 2
        _checks.check_real("geometry.box: cm_offset", cm_offset, -half, half, lo_open=True, hi_open=True,
                           unit="m (inside the body: |cm_offset| < length/2)")
    dims = jnp.stack([_f64(length), _f64(width), _f64(height)])
    J = _box_inertia(_f64(mass), dims) if inertia is None else inertia
    cm = jnp.array([1.0, 0.0, 0.0]) * _f64(cm_offset)
    return Geometry(box_panels(length, width, height), mass, cm, J, dims[1] * dims[2], dims[0])


def cubesat_length(units: int) -> float:
    """Axial length of a 1U, 2U, 3U (or 6U) CubeSat, m."""
    if isinstance(units, bool) or units == 6:
        if units is True:
            raise ValueError(f"units must be 1, 2, 3 or 6, got {units!r}")
        return SIX_U[0]
    if units not in (1, 2, 3):
        raise ValueError(f"units must be 1, 2, 3 or 6, got {units}")
    return units * UNIT_LENGTH


def cubesat(
    units: int = 3,
    *,
    deployed_units: float = 0.0,
    mass: ArrayLike = 2.0,
    deployed_mass: ArrayLike = 0.0,
    feather_count: int = 0,
    feather_length: ArrayLike = 0.0,
    feather_width: ArrayLike | None = None,
    feather_cant: ArrayLike = 0.0,
    feather_mass: ArrayLike = 0.0,
    feather_roll: float = 0.0,
    skirt: bool = False,
    ballast_mass: ArrayLike = 0.0,
    ballast_x: ArrayLike = 0.0,
    cm_x: ArrayLike | None = None,
    inertia: ArrayLike | None = None,
) -> Geometry:
    """A CubeSat box with optional deployable extension and aerodynamic stabilizer.

    Args:
        units: 1, 2, 3 (0.1 × 0.1 m cross-section, 113.5 mm per unit) or 6 (0.366 × 0.2263 × 0.1 m).
        deployed_units: extra length (in units of 113.5 mm, may be fractional) that deploys at
            the rear, e.g. 1 for a 2U that deploys to a 3U shape. The stowed part keeps ``mass``
            (homogeneous), the extension has ``deployed_mass``.
        feather_count, feather_length, feather_width, feather_cant, feather_mass, feather_roll:
            shuttlecock feathers hinged on the rear edge of the (deployed) box at its side-face
            centre lines (hinge radius = half the box width), each of mass ``feather_mass``
            (homogeneous plate); width defaults to the box width. See `feather_panels`.
        skirt: if True the stabilizer is a conical skirt approximated by ``feather_count``
            (≥ 8 advised) petals; each petal's width is the mean circumference of the frustum
            over the count, so the petals' total area equals the frustum's (small gaps at the
            root, overlaps at the tip).
        ballast_mass, ballast_x: a point mass on the axis at x (m), to move the centre of mass.
        cm_x: if given, overrides the computed centre of mass: it is put on the axis at x = cm_x
            and the computed inertia about the centre of mass is kept.
        inertia: if given, the (3, 3) inertia tensor about the centre of mass, kg m².

    Reference area S = box cross-section, reference length l = deployed box length; the
    geometric centre of the deployed box is the origin.
    """
    _checks.check_count("cubesat: feather_count", feather_count, 0, 64)
    for name, value, positive in (
        ("mass", mass, True), ("deployed_units", deployed_units, False), ("deployed_mass", deployed_mass, False),
        ("feather_length", feather_length, False), ("feather_mass", feather_mass, False), ("ballast_mass", ballast_mass, False),
    ):  # fmt: skip
        if _checks.is_concrete(value):
            _checks.check_real(f"cubesat: {name}", value, 0.0, lo_open=positive)
    if feather_count and feather_width is not None and _checks.is_concrete(feather_width):
        _checks.check_real("cubesat: feather_width", feather_width, 0.0, lo_open=True, unit="m")
    if units == 6:
        stowed, width, height = SIX_U
    else:
        stowed, width, height = cubesat_length(units), UNIT_WIDTH, UNIT_WIDTH
    extension = _f64(deployed_units) * UNIT_LENGTH
    length = stowed + extension
    panels = box_panels(length, width, height)
    front = length / 2
    ex = jnp.array([1.0, 0.0, 0.0])
    section = (_f64(width), _f64(height))
    parts = [
        (_f64(mass), ex * (front - stowed / 2), _box_inertia(mass, jnp.stack([_f64(stowed), *section]))),
        (_f64(deployed_mass), ex * (front - stowed - extension / 2), _box_inertia(deployed_mass, jnp.stack([extension, *section]))),
        (_f64(ballast_mass), ex * _f64(ballast_x), jnp.zeros((3, 3))),
    ]
    if feather_count:
        if units == 6:
            raise ValueError("feathers are defined for the square 1U-3U cross-section only")
        hinge_radius = width / 2
        f_width = _f64(width if feather_width is None else feather_width)
        f_length = _f64(feather_length)
        if skirt:
            tip_radius = hinge_radius + f_length * jnp.sin(feather_cant)
            f_width = jnp.pi * (hinge_radius + tip_radius) / feather_count
        feathers = feather_panels(
            feather_count, f_length, f_width, feather_cant, -length / 2, hinge_radius, feather_roll
        )
        panels = panels + feathers
        for i in range(feather_count):
            # Each feather's two panels share centre and frame; inertia of a thin plate rotated
            # into (along, tangential, normal).
            j = 2 * i
            frame = jnp.stack([feathers.axis_u[j], feathers.axis_v[j], feathers.normals[j]], axis=1)
            local = _box_inertia(feather_mass, jnp.stack([f_length, f_width, 0.0 * f_length]))
            parts.append((_f64(feather_mass), feathers.centres[j], frame @ local @ frame.T))
    total, cm, J = _combine(parts)
    if cm_x is not None:
        # As in Satellite.from_box: an imposed centre of mass stands for a small internal mass
        # shift that leaves the inertia about the centre of mass unchanged.
        cm = ex * _f64(cm_x)
    if inertia is not None:
        J = _f64(inertia)
    return Geometry(panels, total, cm, J, width * height, length)
