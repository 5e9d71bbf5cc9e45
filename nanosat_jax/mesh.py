"""A user's own satellite: triangle meshes (STL, OBJ, PLY) as panel bodies, and coefficient tables.

**Import.** `from_file` reads a mesh with trimesh, `from_trimesh` takes one in memory. The
vertices are scaled to metres (``units``) and rotated into the body axes of
`nanosat_jax.geometry`: +x is the longitudinal axis pointing forward, into the flow at α = 0
(``axis`` names the mesh axis that points forward, or ``rotation`` is an explicit proper
rotation, body = R · mesh). Every triangle becomes one flat panel (`geometry.Panels` with
``vertices``), so `aero.coefficients`, shadowing, `aero.summarize` and
`Satellite.from_geometry` take the result unchanged.

* A **closed** (watertight) mesh is a solid surface: its winding is made consistent and
  outward (trimesh's ``fix_normals``; the enclosed volume must come out positive) and each
  triangle is one-sided. A convex mesh is one convex component (no shadow test needed); any other
  closed mesh gives each triangle its own component and the triangle ray test of `aero`
  finds where the body hides itself.
* An **open** mesh is a thin sheet wetted on both sides: each triangle becomes two panels back
  to back (the pair one component), like the feathers of `geometry`. It has no volume, so it
  needs ``mass_model="shell"``.

**Mass properties** (SI: kg, m, kg m², body axes, about the centre of mass). ``mass`` is always
given. The centre of mass and inertia are computed from ``mass_model`` unless given:
``"solid"`` — uniform density mass / volume inside a closed mesh (trimesh's exact polyhedral
integrals); ``"shell"`` — uniform area density mass / area on the triangles (exact thin-triangle
second moments, A/12 (Σ vᵢvᵢᵀ + (Σ vᵢ)(Σ vᵢ)ᵀ)). A given ``center_of_mass`` alone keeps the
computed inertia about the centre of mass (as `geometry.cubesat`'s ``cm_x``: a small internal
mass shift).

**Reference quantities.** ``ref_length`` (m) defaults to the axial extent x_max − x_min,
``ref_area`` (m²) to the frontal area Σ A max(n_x, 0) over the panels: the front view's area
when no forward-facing face hides another (any convex body); pass it for other shapes.

**Tables.** `export_coefficients` writes the force and moment coefficients on an (α, φ) grid as
CSV or JSON with a header of the reference quantities, mass, centre of mass and flow model;
`load_coefficients` reads either back.

**Cost.** Without shadowing (or for a convex mesh) a triangle costs what a rectangle does. The
shadow test of a concave mesh holds (triangles² × samples²) arrays per flow direction, and the
φ-averages of `aero.summarize` take 64 directions per α: keep such meshes to a few hundred
triangles (decimate the CAD export; flat faces need only two triangles each).

**Gradients.** `triangle_panels` is pure JAX: coefficients are differentiable in the vertex
positions (hence in a mesh's scale), with shadow edges as described in `aero` (``Shadowing.width``
> 0 for smooth ones). The mass properties of `from_trimesh` are computed once in numpy and are
constants to JAX.
"""

import json
import os
import tempfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import trimesh
from jaxtyping import ArrayLike, Float

from . import aero
from .geometry import Geometry, Panels

__all__ = [
    "UNITS",
    "AXES",
    "COLUMNS",
    "triangle_panels",
    "from_trimesh",
    "from_file",
    "export_coefficients",
    "load_coefficients",
]

UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "in": 0.0254}
"""Length units of mesh files, metres per unit (the inch is exactly 25.4 mm)."""

AXES = ("x", "-x", "y", "-y", "z", "-z")
"""Mesh axes that ``axis`` may name as the forward longitudinal axis."""

COLUMNS = ("alpha_deg", "phi_deg", "CF_x", "CF_y", "CF_z", "CM_x", "CM_y", "CM_z", "C_xa", "m")
"""Columns of the coefficient tables (see `export_coefficients`)."""

_AXES_TEXT = (
    "body axes: x forward (into the flow at alpha = 0), y and z right-handed; flow direction "
    "e_V = (cos a, -sin a sin phi, sin a cos phi); CF = F/(q S), CM = M/(q S l) about the centre "
    "of mass, q = rho V^2/2; C_xa = -CF.e_V (drag); m = CM.(0, cos phi, sin phi) (< 0 restores)"
)


def _neighbours(faces: np.ndarray, component: tuple[int, ...]) -> tuple[tuple[int, int, int], ...]:
    """Per face and corner j, the face across the edge opposite j: the one holding that edge in
    the opposite direction (a consistently wound surface), outside its own component; −1 if none
    or several (a non-manifold edge)."""
    owners: dict[tuple[int, int], list[int]] = {}
    for f, (a, b, c) in enumerate(faces.tolist()):
        for edge in ((a, b), (b, c), (c, a)):
            owners.setdefault(edge, []).append(f)
    out = []
    for f, corners in enumerate(faces.tolist()):
        row = []
        for j in range(3):
            a, b = corners[(j + 1) % 3], corners[(j + 2) % 3]
            across = [g for g in owners.get((b, a), []) if component[g] != component[f]]
            row.append(across[0] if len(across) == 1 else -1)
        out.append(tuple(row))
    return tuple(out)


def triangle_panels(
    points: Float[ArrayLike, "v 3"], faces: np.ndarray, component: tuple[int, ...] | None = None
) -> Panels:
    """One-sided triangle panels of the mesh ``points`` (m) and ``faces`` (integer (n, 3), corners
    counter-clockwise about the outward normal, consistently wound).

    ``component`` defaults to one per triangle (every pair ray-tested). Pure JAX in ``points``:
    coefficients are differentiable in the vertex positions. Degenerate (zero-area) triangles
    have no normal: remove them first.
    """
    faces = np.asarray(faces, dtype=int)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be an integer array of shape (n, 3), got shape {faces.shape}")
    component = tuple(range(len(faces))) if component is None else tuple(component)
    if len(component) != len(faces):
        raise ValueError(f"component must have one entry per triangle ({len(faces)}), got {len(component)}")
    v = jnp.asarray(points, dtype=jnp.float64)[faces]
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    cross = jnp.cross(e1, e2)
    twice_area = jnp.linalg.norm(cross, axis=-1)
    normals = cross / twice_area[:, None]
    edge = jnp.linalg.norm(e1, axis=-1)
    axis_u = e1 / edge[:, None]
    return Panels(
        v.mean(axis=1),
        normals,
        axis_u,
        jnp.cross(normals, axis_u),
        edge,
        0.5 * twice_area / edge,
        component,
        v,
        _neighbours(faces, component),
    )


def _rotation(axis: str, rotation) -> np.ndarray:
    if rotation is not None:
        R = np.asarray(rotation, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise ValueError(f"rotation must be a finite (3, 3) matrix, got shape {R.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) <= 0:
            det = np.linalg.det(R)
            raise ValueError(f"rotation must be a proper rotation (R Rᵀ = I, det R = +1), got det {det:.6g}")
        return R
    if axis not in AXES:
        raise ValueError(f"axis must be one of {AXES}, got {axis!r}")
    i, sign = "xyz".index(axis[-1]), -1.0 if axis.startswith("-") else 1.0
    # Rows are the body axes in mesh coordinates: x = ±e_i, y = ±e_(i+1), z = e_(i+2) (det +1).
    eye = np.eye(3)
    return np.stack([sign * eye[i], sign * eye[(i + 1) % 3], eye[(i + 2) % 3]])


def _open_edges(mesh: trimesh.Trimesh) -> int:
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))


def _shell_mass_properties(triangles: np.ndarray, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia about it of a uniform-area-density shell of triangles."""
    area = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=-1)
    sigma = mass / area.sum()
    cm = np.einsum("n,ni->i", area, triangles.mean(axis=1)) / area.sum()
    r = triangles - cm
    s = r.sum(axis=1)
    second = sigma * np.einsum("n,nij->ij", area / 12, np.einsum("nvi,nvj->nij", r, r) + np.einsum("ni,nj->nij", s, s))
    return cm, np.trace(second) * np.eye(3) - second


def _check_vector(name: str, value, shape) -> np.ndarray:
    out = np.asarray(value, dtype=float)
    if out.shape != shape or not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be a finite array of shape {shape}, got {value!r}")
    return out


def from_trimesh(
    mesh: trimesh.Trimesh,
    *,
    mass: float,
    units: str = "m",
    axis: str = "x",
    rotation: ArrayLike | None = None,
    center_of_mass: ArrayLike | None = None,
    inertia: ArrayLike | None = None,
    mass_model: str = "solid",
    ref_area: float | None = None,
    ref_length: float | None = None,
    name: str = "mesh",
) -> Geometry:
    """A `geometry.Geometry` from a triangle mesh (see the module docstring for the conventions).

    Args:
        mesh: a ``trimesh.Trimesh`` (copied, not modified).
        mass: total mass, kg (> 0).
        units: length unit of the vertices, a key of `UNITS`.
        axis: the mesh axis that points forward (body +x), one of `AXES`; ignored if
            ``rotation`` is given.
        rotation: proper rotation matrix R, body = R · mesh (applied after the unit scaling).
        center_of_mass: (3,) body axes, m; default from ``mass_model``.
        inertia: (3, 3) about the centre of mass, body axes, kg m², symmetric positive definite;
            default from ``mass_model``.
        mass_model: "solid" (uniform density, needs a closed mesh) or "shell" (uniform area
            density).
        ref_area, ref_length: reference area S (m²) and length l (m); defaults in the module
            docstring.
        name: how errors name the mesh (the file name in `from_file`).
    """
    if units not in UNITS:
        raise ValueError(f"units must be one of {tuple(UNITS)}, got {units!r}")
    if mass_model not in ("solid", "shell"):
        raise ValueError(f"mass_model must be 'solid' or 'shell', got {mass_model!r}")
    if np.ndim(mass) != 0 or not np.isfinite(mass) or mass <= 0:
        raise ValueError(f"mass must be a positive finite number of kg, got {mass!r}")
    R = _rotation(axis, rotation)
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{name}: mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    mesh = mesh.copy()
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise ValueError(f"{name}: the mesh has no triangles of non-zero area")
    transform = np.eye(4)
    transform[:3, :3] = UNITS[units] * R
    mesh.apply_transform(transform)
    closed = mesh.is_watertight
    if mass_model == "solid" and not closed:
        raise ValueError(
            f"{name}: mass_model='solid' needs a closed (watertight) mesh, but {_open_edges(mesh)} "
            "edges bound only one triangle; repair the mesh, or use mass_model='shell'"
        )
    mesh.fix_normals()
    points, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if closed:
        if not mesh.is_winding_consistent or mesh.volume <= 0:
            raise ValueError(
                f"{name}: the closed mesh has no consistent outward orientation (volume {mesh.volume:.6g} m³)"
            )
        panels = triangle_panels(points, faces, (0,) * len(faces) if mesh.is_convex else None)
    else:
        panels = triangle_panels(points, np.concatenate([faces, faces[:, ::-1]]), tuple(range(len(faces))) * 2)
    triangles = np.asarray(mesh.triangles)

    if mass_model == "solid":
        props = trimesh.triangles.mass_properties(triangles, density=mass / mesh.volume)
        cm, J = np.asarray(props.center_mass), np.asarray(props.inertia)
    else:
        cm, J = _shell_mass_properties(triangles, mass)
    if center_of_mass is not None:
        cm = _check_vector("center_of_mass", center_of_mass, (3,))
    if inertia is not None:
        J = _check_vector("inertia", inertia, (3, 3))
        if not np.allclose(J, J.T, rtol=1e-9, atol=0) or np.linalg.eigvalsh(J).min() <= 0:
            raise ValueError(f"inertia must be symmetric positive definite, got {J.tolist()}")

    normals, areas = np.asarray(panels.normals), np.asarray(panels.areas)
    if ref_length is None:
        ref_length = float(np.ptp(triangles[..., 0]))
    if ref_area is None:
        ref_area = float(np.sum(areas * np.maximum(normals[:, 0], 0.0)))
    for field, value in (("ref_area", ref_area), ("ref_length", ref_length)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name}: {field} must be positive, got {value!r} (pass it explicitly)")
    return Geometry(panels, mass, cm, J, ref_area, ref_length)


def from_file(path: str | os.PathLike, *, mass: float, **kwargs) -> Geometry:
    """`from_trimesh` of the mesh in an STL (ASCII or binary), OBJ or PLY file; the same
    keyword arguments (``units``, ``axis`` or ``rotation``, ``mass``, ``center_of_mass``,
    ``inertia``, ``mass_model``, ``ref_area``, ``ref_length``). A file of several objects is
    joined into one mesh."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: no mesh file at {str(path)!r}")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as error:  # trimesh raises various types for unreadable files
        raise ValueError(f"path: cannot read {str(path)!r} as a mesh ({error})") from error
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"path: {str(path)!r} holds no triangles")
    return from_trimesh(mesh, mass=mass, name=str(path), **kwargs)


def _flow_record(flow: aero.FlowModel) -> dict:
    surface = flow.surface
    if isinstance(surface, aero.Diffuse):
        surface_record = {
            "model": "diffuse (Sentman)",
            "speed_ratio": float(surface.speed_ratio),
            "reemission_ratio": float(surface.reemission_ratio),
        }
    else:
        surface_record = {"model": "inelastic"}
    shadow = flow.shadowing
    shadow_record = None if shadow is None else {"samples": shadow.samples, "width_m": shadow.width}
    return {"surface": surface_record, "shadowing": shadow_record}


def _refuse_existing(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"path: {str(path)!r} exists; pass overwrite=True to replace it")


def _write_atomic(path: Path, text: str, overwrite: bool) -> None:
    _refuse_existing(path, overwrite)  # again: the file may have appeared while the table was computed
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def export_coefficients(
    geometry: Geometry,
    path: str | os.PathLike,
    *,
    alpha_deg: Float[ArrayLike, " a"],
    phi_deg: Float[ArrayLike, " p"],
    flow: aero.FlowModel = aero.FlowModel(),
    overwrite: bool = False,
) -> dict:
    """Write the coefficients on the grid α × φ (degrees; α varies slowest) to ``path``.

    The format follows the suffix: ``.csv`` (``#`` header lines of ``key: JSON value``, the last
    one ``columns``, then one row per direction: ``numpy.loadtxt(path, delimiter=",")`` reads the
    table) or ``.json`` (the header's keys plus ``"columns"``: name → list). Columns: α and φ in
    degrees; CF_x, CF_y, CF_z = F/(q S) and CM_x, CM_y, CM_z = M/(q S l) about the centre of
    mass, body axes; C_xa (drag) and m (restoring moment) as `aero.Coefficients`. The header
    records S (m²), l (m), mass (kg), the centre of mass (m), the axes and the flow model. The file is written to a temporary file
    beside it and moved into place (os.replace), so a reader never sees half a table; an
    existing file is refused (FileExistsError) unless ``overwrite``. Returns the header.
    """
    path = Path(path)
    kind = path.suffix.lower()
    if kind not in (".csv", ".json"):
        raise ValueError(f"path: the suffix must be .csv or .json, got {path.suffix!r}")
    if not path.parent.is_dir():
        raise ValueError(f"path: no directory {str(path.parent)!r}")
    _refuse_existing(path, overwrite)  # before the table is computed
    grids = []
    for field, value in (("alpha_deg", alpha_deg), ("phi_deg", phi_deg)):
        grid = np.atleast_1d(np.asarray(value, dtype=float))
        if grid.ndim != 1 or grid.size == 0 or not np.all(np.isfinite(grid)):
            raise ValueError(f"{field} must be a non-empty 1-D array of finite degrees, got {value!r}")
        grids.append(grid)
    alpha, phi = (g.ravel() for g in np.meshgrid(*grids, indexing="ij"))
    out = aero.coefficients(geometry, np.radians(alpha), np.radians(phi), flow)
    table = np.column_stack(
        [alpha, phi, np.asarray(out.force), np.asarray(out.moment), np.asarray(out.drag), np.asarray(out.pitch)]
    )
    header = {
        "reference_area_m2": float(geometry.ref_area),
        "reference_length_m": float(geometry.ref_length),
        "mass_kg": float(geometry.mass),
        "center_of_mass_m": np.asarray(geometry.cm).tolist(),
        "axes": _AXES_TEXT,
        "flow": _flow_record(flow),
    }
    if kind == ".csv":
        lines = [f"# {key}: {json.dumps(value)}" for key, value in {**header, "columns": list(COLUMNS)}.items()]
        lines += [",".join(f"{x:.17g}" for x in row) for row in table]
        text = "\n".join(lines) + "\n"
    else:
        text = json.dumps({**header, "columns": dict(zip(COLUMNS, table.T.tolist()))}, indent=1) + "\n"
    _write_atomic(path, text, overwrite)
    return header


def load_coefficients(path: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a table of `export_coefficients`: (header, column name → array)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: no coefficient table at {str(path)!r}")
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        data = json.loads(text)
        columns = data.pop("columns")
        return data, {name: np.asarray(values, dtype=float) for name, values in columns.items()}
    header, rows = {}, []
    for line in text.splitlines():
        if line.startswith("# "):
            key, _, value = line[2:].partition(": ")
            header[key] = json.loads(value)
        elif line:
            rows.append([float(x) for x in line.split(",")])
    names = header.pop("columns")
    table = np.asarray(rows, dtype=float).reshape(-1, len(names))
    return header, dict(zip(names, table.T))
