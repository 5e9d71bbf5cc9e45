"""Free-molecular aerodynamics: box closed forms and a differentiable flat-panel model.

Conventions (docs/physics.md). Body axis x points forward. The flow direction e_V — the direction in
which the centre of mass moves relative to the gas — is e_V = (cos α, −sin α sin φ, sin α cos φ)
in body axes; the gas hits a panel whose outward normal n has c = n·e_V > 0. Forces are
referred to q S (q = ρV²/2), moments about the centre of mass to q S l. The restoring-moment
coefficient m(α, φ) = M·k / (q S l) is the component along k = (e_V × x)/sin α = (0, cos φ,
sin φ), the axis about which a positive rotation increases α, so that J_n α̈ = q S l m and
m < 0 restores (the Satellite's m0 < 0).

**Box closed forms.** Body a × a × L with absolutely inelastic impact: every wetted face takes the
momentum flux ρV² (n·e_V) A along the flow, so the force is pure drag on the projected area S_p
and the centre of pressure is the geometric centre.

**Panel model.** `coefficients` sums flat-plate loads over the `geometry.Panels` of a
`geometry.Geometry`, for either gas–surface model:

* `Inelastic` (the article's, default): per unit area p = 2c₊², τ = 2c₊ sin θ, i.e. the force
  −2 q A c₊ e_V, drag C_xa = 2 S_p / S.
* `Diffuse`: Sentman's (1961) closed forms for a drifting Maxwellian with diffuse re-emission
  at temperature T_r = T_i + α_acc (T_w − T_i) (Schamberg's accommodation), T_i = m_g V²/(4k)
  the temperature of the incident kinetic energy, mean re-emission speed ratio
  v_r/v_i = √(T_r / (2 T_i)) (the form of Sutton 2009 and Doornbos 2012; Moe's √(2/3) factor
  is not used). With s the molecular speed ratio, e = exp(−c²s²), Z = 1 + erf(cs):
  p = [c s e/√π + (½ + c²s²) Z]/s² + ½ (v_r/v_i)(√π c Z + e/s) and τ/sin θ = e/(s√π) + c Z,
  valid on both sides of a panel (the thermal flux reaches faces with c < 0 too).

The load on a panel is q A [−p n − (τ/sin θ)(e_V − c n)] (pressure into the face, shear along
the incident tangential direction).

**Shadowing** (`Shadowing`): each panel is sampled on a cell-centred grid; a sample is dark if
the ray from it upstream (along +e_V) hits any panel of another convex component (panels of one
convex component cannot shadow each other). It is a hyperthermal approximation (the thermal part of the flux at finite s is not
shadowed differently) and ignores multiple reflections. The hard indicator makes the loads
piecewise constant in the geometry at the shadow edges (gradients miss the motion of shadow
edges and finite differences jump); ``width > 0`` replaces the step by logistic ramps of that
width (m) for gradient-based design. Cost ∝ panels² × samples per direction. Triangle panels
(`geometry.Panels` with ``vertices``, from `nanosat_jax.mesh`) are hit-tested as triangles, and
only by faces that the upstream ray enters (n·e_V < 0): the ray from a leeward face of a closed
surface first crosses the body and leaves it through a windward face, which hides nothing, so
the faces of one closed mesh need no convex components (each triangle is its own). The seams
between entered faces are closed and only the silhouette edges take the ``width`` ramps.

**Roll averaging** (`RollQuadrature`): Gauss–Legendre on equal φ sectors starting at φ = 0. For
panels whose normals are along x or transverse at roll angles that are multiples of the sector
width, the integrand is smooth on every sector and the average is exact to rounding (the box
test: 4/π to 1e-12); kinks inside a sector (canted feathers, shadow edges) converge
algebraically (error ~1e-5 relative at the defaults).

**Fits and tables** (`summarize`): eq. (3) β(α) ≈ Σ a_σi cosⁱα by `fit_cos_series`, m(α) ≈
m0 sin α by `fit_sin`, both with their max errors; the small-α slope `restoring_slope`; the
small-α centre of pressure and static margin. `ballistic_coefficient(geometry, α)` is the exact
φ-averaged β(α) at any α, for the closed form's quadrature; `roll_tables` gives the φ-averaged
C_xa, m and ∂m/∂x_cm that all of them are built on. Everything is pure JAX: `jax.grad`
reaches the builder parameters of `geometry` (panel sizes, cant, centre-of-mass position).

**The moment as a field** (`MomentField`, `panel_moment_field`): the full body-axes moment
coefficient c_M(e_V), all three components, as a smooth function of the flow direction for the
full model's integrator. It is fitted by least squares on Gauss–Legendre × uniform-φ nodes in
the Helmholtz–Hodge form c_M = e × ∇U − ∇_sΨ + μ e with U, Ψ, μ polynomials on the sphere
(spherical harmonics of degree ≤ ``degree``), so it is smooth at α = 0, π and periodic in φ, and
it says how much of the moment has a potential U (what the Jacobi integral of the full model
needs) and how much does not: the swirl Ψ (the roll moment of twisted feathers; the
φ-dependent pitch of a box, whose magnitude S_p(α, φ) sin α varies with φ while it stays in
the pitch plane) and, for diffuse re-emission, the moment μ about the flow. Inelastic loads
act along e_V, so μ = 0 there. The panel data kink where faces turn edge-on (and jump at hard
shadow edges): the fit's error is measured on the nodes, 4× as many lattice directions between
them and along those edge-on circles, and reported (``fit_error``, ``fit_rms``).
"""

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erf
from jaxtyping import Array, ArrayLike, Float

from .geometry import Geometry, Panels

__all__ = [
    "AeroSummary",
    "ATOMIC_MASS",
    "axisymmetric_moment_field",
    "ballistic_coefficient",
    "BOLTZMANN",
    "box_ballistic_coefficient",
    "box_mean_projected_area",
    "box_projected_area",
    "box_restoring_moment",
    "centre_of_pressure",
    "check_directions",
    "Coefficients",
    "coefficients",
    "DEFAULT_GAS_TEMPERATURE",
    "DEFAULT_MOLECULAR_MASS",
    "DEFAULT_WALL_TEMPERATURE",
    "Diffuse",
    "edge_on_directions",
    "fit_cos_series",
    "fit_moment_field",
    "fit_sin",
    "flow_direction",
    "FlowModel",
    "Inelastic",
    "lit_fraction",
    "MomentField",
    "panel_moment_field",
    "restoring_moment",
    "restoring_slope",
    "roll_averaged",
    "roll_tables",
    "RollQuadrature",
    "Shadowing",
    "sphere_nodes",
    "summarize",
]

BOLTZMANN = 1.380649e-23
"""Boltzmann constant, J/K (exact, SI 2019)."""

ATOMIC_MASS = 1.66053906660e-27
"""Atomic mass constant, kg (CODATA 2018)."""


def box_projected_area(
    alpha: Float[ArrayLike, "..."], phi: Float[ArrayLike, "..."],
    width: Float[ArrayLike, ""], length: Float[ArrayLike, ""]
) -> Float[Array, "..."]:
    """Projected area S_p(α, φ) = a²|cos α| + a L sin α (|cos φ| + |sin φ|), m²."""
    alpha, phi = jnp.asarray(alpha), jnp.asarray(phi)
    return width**2 * jnp.abs(jnp.cos(alpha)) + width * length * jnp.abs(jnp.sin(alpha)) * (
        jnp.abs(jnp.cos(phi)) + jnp.abs(jnp.sin(phi))
    )


def box_mean_projected_area(
    alpha: Float[ArrayLike, "..."], width: Float[ArrayLike, ""], length: Float[ArrayLike, ""]
) -> Float[Array, "..."]:
    """Roll-averaged projected area ⟨S_p⟩_φ = a²|cos α| + (4/π) a L sin α, m²."""
    alpha = jnp.asarray(alpha)
    return width**2 * jnp.abs(jnp.cos(alpha)) + (4.0 / jnp.pi) * width * length * jnp.abs(
        jnp.sin(alpha)
    )


def box_ballistic_coefficient(
    alpha: Float[ArrayLike, "..."], width: Float[ArrayLike, ""], length: Float[ArrayLike, ""], mass: Float[ArrayLike, ""]
) -> Float[Array, "..."]:
    """Roll-averaged ballistic coefficient β(α) = C_xa S / m = 2⟨S_p⟩/m, m²/kg (eq. 3's left side)."""
    return 2.0 * box_mean_projected_area(alpha, width, length) / mass


def box_restoring_moment(
    alpha: Float[ArrayLike, "..."], width: Float[ArrayLike, ""], length: Float[ArrayLike, ""], cm_offset: Float[ArrayLike, ""]
) -> Float[Array, "..."]:
    """Roll-averaged moment coefficient m(α) = −(2Δ/l)(⟨S_p⟩/S) sin α, with S = a², l = L.

    ``cm_offset`` Δ (m) is how far the centre of mass lies ahead of the geometric centre (towards
    the flow); Δ > 0 is statically stable. Small-α slope: m0 = −2Δ/l.
    """
    alpha = jnp.asarray(alpha)
    return (
        -(2.0 * cm_offset / length)
        * box_mean_projected_area(alpha, width, length)
        / width**2
        * jnp.sin(alpha)
    )


def fit_cos_series(
    beta_fn: Callable[[Array], ArrayLike], degree: int, num: int = 721
) -> tuple[Float[Array, " n"], Float[Array, ""]]:
    """Least-squares fit β(α) ≈ Σ_{i≤degree} a_σi cos^i α on a uniform grid of α ∈ [0, π] (eq. 3).

    Returns ``(coeffs, max_abs_error)`` with coeffs = (a_σ0, …, a_σn) in the units of β. The fit
    is a QR solve, so gradients flow from geometry inside ``beta_fn`` to the coefficients. A box's
    β(α) contains |sin α|, which a power series in cos α fits poorly near α = 0 and π: always look
    at the returned error (docs/physics.md), or use the exact quadrature average instead.
    """
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    alpha = jnp.linspace(0.0, jnp.pi, num)
    values = jnp.asarray(beta_fn(alpha))
    # Chebyshev-like conditioning is unnecessary up to degree ~10 in float64; plain powers keep
    # the coefficients in the article's form.
    basis = jnp.cos(alpha)[:, None] ** jnp.arange(degree + 1)[None, :]
    q, r = jnp.linalg.qr(basis)
    coeffs = jax.scipy.linalg.solve_triangular(r, q.T @ values)
    return coeffs, jnp.max(jnp.abs(basis @ coeffs - values))


# --- Gas-surface interaction ------------------------------------------------------------------


class Inelastic(eqx.Module):
    """Absolutely inelastic impact (the article's model): molecules stick, no re-emission."""

    def pressure_shear(self, c: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        """Pressure p/q and shear (τ/sin θ)/q on a face with c = n·e_V = cos θ."""
        c_plus = jnp.maximum(c, 0.0)
        return 2.0 * c_plus**2, 2.0 * c_plus


DEFAULT_GAS_TEMPERATURE = 1000.0
"""Default free-stream temperature, K (a mid-activity thermosphere; the density models carry
no temperature)."""

DEFAULT_MOLECULAR_MASS = 16.0 * ATOMIC_MASS
"""Default molecular mass, kg: atomic oxygen, the main constituent at 200-500 km."""

DEFAULT_WALL_TEMPERATURE = 300.0
"""Default wall temperature, K."""


class Diffuse(eqx.Module):
    """Diffuse re-emission, Sentman's closed forms (see the module docstring).

    Attributes:
        speed_ratio: molecular speed ratio s = V / √(2 k T / m_g).
        reemission_ratio: v_r / v_i = √(½ [1 + α_acc (T_w / T_i − 1)]), T_i = m_g V² / (4k).
    """

    speed_ratio: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    reemission_ratio: Float[Array, ""] = eqx.field(converter=jnp.asarray)

    @classmethod
    def from_conditions(
        cls,
        speed: Float[ArrayLike, ""] = 7.7e3,
        gas_temperature: Float[ArrayLike, ""] = DEFAULT_GAS_TEMPERATURE,
        molecular_mass: Float[ArrayLike, ""] = DEFAULT_MOLECULAR_MASS,
        wall_temperature: Float[ArrayLike, ""] = DEFAULT_WALL_TEMPERATURE,
        accommodation: Float[ArrayLike, ""] = 1.0,
    ) -> "Diffuse":
        """From the speed V (m/s), gas temperature (K), molecular mass (kg), wall temperature (K)
        and energy accommodation coefficient α_acc ∈ [0, 1]."""
        kt_over_m = BOLTZMANN * jnp.asarray(gas_temperature) / molecular_mass
        s = speed / jnp.sqrt(2.0 * kt_over_m)
        incident_temperature = molecular_mass * jnp.asarray(speed) ** 2 / (4.0 * BOLTZMANN)
        ratio = jnp.sqrt(0.5 * (1.0 + accommodation * (wall_temperature / incident_temperature - 1.0)))
        return cls(s, ratio)

    @classmethod
    def at_altitude(cls, H: Float[ArrayLike, ""], **kwargs: Float[ArrayLike, ""]) -> "Diffuse":
        """At the circular orbital speed of altitude H (m); other arguments as `from_conditions`."""
        from .orbit import circular_velocity

        return cls.from_conditions(speed=circular_velocity(H), **kwargs)

    def pressure_shear(self, c: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        """Pressure p/q and shear (τ/sin θ)/q on a face with c = n·e_V = cos θ."""
        s = self.speed_ratio
        e = jnp.exp(-((c * s) ** 2))
        z = 1.0 + erf(c * s)
        incident = (c * s * e / jnp.sqrt(jnp.pi) + (0.5 + (c * s) ** 2) * z) / s**2
        reemitted = 0.5 * self.reemission_ratio * (jnp.sqrt(jnp.pi) * c * z + e / s)
        return incident + reemitted, e / (s * jnp.sqrt(jnp.pi)) + c * z


class Shadowing(eqx.Module):
    """Ray-test shadowing between components: ``samples`` × ``samples`` points per panel;
    ``width`` (m) = 0 is the hard indicator, > 0 logistic ramps of that width."""

    samples: int = eqx.field(default=4, static=True)
    width: float = eqx.field(default=0.0, static=True)


class RollQuadrature(eqx.Module):
    """Gauss–Legendre rule for the φ-average: ``nodes`` points on each of ``sectors`` equal
    sectors of [0, 2π) starting at φ = 0."""

    sectors: int = eqx.field(default=8, static=True)
    nodes: int = eqx.field(default=8, static=True)

    def rule(self) -> tuple[np.ndarray, np.ndarray]:
        """Nodes φ (rad) and weights summing to 1."""
        x, w = np.polynomial.legendre.leggauss(self.nodes)
        width = 2 * np.pi / self.sectors
        start = width * np.arange(self.sectors)[:, None]
        phi = (start + width * (x[None, :] + 1) / 2).ravel()
        return phi, np.tile(w / 2, self.sectors) / self.sectors


class FlowModel(eqx.Module):
    """How loads are computed: gas–surface ``surface`` model, ``shadowing`` (None: off) and the
    ``roll`` quadrature of φ-averages."""

    surface: Inelastic | Diffuse = Inelastic()
    shadowing: Shadowing | None = Shadowing()
    roll: RollQuadrature = RollQuadrature()


# --- Loads ------------------------------------------------------------------------------------


def flow_direction(alpha: Float[ArrayLike, "..."], phi: Float[ArrayLike, "..."]) -> Float[Array, "... 3"]:
    """e_V = (cos α, −sin α sin φ, sin α cos φ) in body axes."""
    alpha, phi = jnp.asarray(alpha), jnp.asarray(phi)
    return jnp.stack(
        [jnp.cos(alpha) + 0 * phi, -jnp.sin(alpha) * jnp.sin(phi), jnp.sin(alpha) * jnp.cos(phi)], -1
    )


def _occluder_mask(panels: Panels) -> np.ndarray:
    comp = np.asarray(panels.component)
    return comp[:, None] != comp[None, :]


def lit_fraction(
    panels: Panels, points: Float[Array, "n k 3"], e_v: Float[Array, " 3"], shadowing: Shadowing
) -> Float[Array, "n k"]:
    """1 for a sample point whose upstream ray (+e_V) hits no panel of another component, else 0
    (or a logistic-smoothed value if ``shadowing.width > 0``)."""
    mask = _occluder_mask(panels)  # (n, n): [receiver, occluder]
    den = panels.normals @ e_v  # (n_occ,)
    den = jnp.where(jnp.abs(den) > 1e-12, den, 1e-12)
    # Distance t along the ray to each occluder plane and in-plane offsets of the hit point.
    rel = panels.centres[None, None, :, :] - points[:, :, None, :]  # (n, k, n_occ, 3)
    t = jnp.einsum("nkoi,oi->nko", rel, panels.normals) / den
    hit = -rel + t[..., None] * e_v
    du = jnp.abs(jnp.einsum("nkoi,oi->nko", hit, panels.axis_u))
    dv = jnp.abs(jnp.einsum("nkoi,oi->nko", hit, panels.axis_v))
    if panels.vertices is not None:
        return jnp.prod(1.0 - _triangle_blocked(panels, points, e_v, shadowing) * mask[:, None, :], axis=-1)
    half_u, half_v = panels.size_u / 2, panels.size_v / 2
    if shadowing.width > 0:
        w = shadowing.width
        blocked = jax.nn.sigmoid(t / w) * jax.nn.sigmoid((half_u - du) / w) * jax.nn.sigmoid((half_v - dv) / w)
    else:
        blocked = ((t > 0) & (du <= half_u) & (dv <= half_v)).astype(points.dtype)
    return jnp.prod(1.0 - blocked * mask[:, None, :], axis=-1)


_GRAZING = 1e-9
"""Tolerance of the triangle ray test: faces within this of edge-on (|n·e_V|) hide nothing, a
seam counts hits up to this barycentric distance outside, a silhouette edge only hits this far
inside, so that rounding decides neither a ray through a seam (it enters the body) nor one that
grazes the body along a face parallel to the flow (it does not)."""


def _triangle_blocked(
    panels: Panels, points: Float[Array, "n k 3"], e_v: Float[Array, " 3"], shadowing: Shadowing
) -> Float[Array, "n k n"]:
    """[receiver, sample, occluder]: 1 where the upstream ray from the sample enters the
    occluder triangle (t > 0, inside all three edges), smoothed as `lit_fraction`."""
    v0 = panels.vertices[:, 0]
    e1, e2 = panels.vertices[:, 1] - v0, panels.vertices[:, 2] - v0
    den = panels.normals @ e_v
    entering = den < -_GRAZING
    den = jnp.where(entering, den, -1.0)
    twice_area = 2.0 * panels.areas
    # Dual basis of (e1, e2) in the plane: λ1 = (h − v0)·d1, λ2 = (h − v0)·d2 at the hit point h.
    d1 = jnp.cross(e2, panels.normals) / twice_area[:, None]
    d2 = jnp.cross(panels.normals, e1) / twice_area[:, None]
    t = (jnp.sum(v0 * panels.normals, -1) - points @ panels.normals.T) / den  # (n, k, n_occ)
    lam1 = points @ d1.T - jnp.sum(v0 * d1, -1) + t * (d1 @ e_v)
    lam2 = points @ d2.T - jnp.sum(v0 * d2, -1) + t * (d2 @ e_v)
    lam0 = 1.0 - lam1 - lam2
    # A seam (the neighbour across the edge is entered too) is closed, a silhouette edge open.
    neighbours = np.asarray(panels.neighbours).T  # (3, n_occ), −1: none
    seam = jnp.where(neighbours >= 0, jnp.append(entering, False)[neighbours], False)
    if shadowing.width > 0:
        # Distance (m) of the hit point inside each edge: λ_i × twice the area / opposite edge.
        edges = jnp.linalg.norm(jnp.stack([e2 - e1, e2, e1]), axis=-1)
        w = shadowing.width
        inside = [
            jnp.where(closed, lam >= -_GRAZING, jax.nn.sigmoid(lam * twice_area / (edge * w)))
            for lam, edge, closed in zip((lam0, lam1, lam2), edges, seam)
        ]
        blocked = jax.nn.sigmoid(t / w) * inside[0] * inside[1] * inside[2]
    else:
        inside = [jnp.where(closed, lam >= -_GRAZING, lam > _GRAZING) for lam, closed in zip((lam0, lam1, lam2), seam)]
        blocked = ((t > 0) & inside[0] & inside[1] & inside[2]).astype(points.dtype)
    return blocked * entering


class Coefficients(eqx.Module):
    """Aerodynamic coefficients for one flow direction (or a batch).

    Attributes:
        force: F / (q S), body axes (…, 3).
        moment: M / (q S l) about the centre of mass, body axes (…, 3).
        drag: C_xa = −F·e_V / (q S).
        pitch: m = M·k / (q S l), k = (0, cos φ, sin φ); m < 0 restores.
    """

    force: Float[Array, "... 3"]
    moment: Float[Array, "... 3"]
    drag: Float[Array, "..."]
    pitch: Float[Array, "..."]


def _direction_loads(geometry: Geometry, flow: FlowModel, alpha, phi) -> Coefficients:
    """Coefficients for scalar (α, φ)."""
    panels = geometry.panels
    e_v = flow_direction(alpha, phi)
    c = panels.normals @ e_v
    p, tau = flow.surface.pressure_shear(c)
    traction = -p[:, None] * panels.normals - tau[:, None] * (e_v - c[:, None] * panels.normals)
    use_shadows = flow.shadowing is not None and bool(_occluder_mask(panels).any())
    if use_shadows:
        points, weights = panels.sample_points(flow.shadowing.samples)
        lit = weights * lit_fraction(panels, points, e_v, flow.shadowing)
        area = jnp.sum(lit, axis=1)
        first_moment = jnp.einsum("nk,nki->ni", lit, points - geometry.cm)
    else:
        area = panels.areas
        first_moment = area[:, None] * (panels.centres - geometry.cm)
    force = jnp.sum(area[:, None] * traction, axis=0)
    moment = jnp.sum(jnp.cross(first_moment, traction), axis=0)
    force = force / geometry.ref_area
    moment = moment / (geometry.ref_area * geometry.ref_length)
    k = jnp.stack([jnp.zeros_like(phi), jnp.cos(phi), jnp.sin(phi)])
    return Coefficients(force, moment, -force @ e_v, moment @ k)


@eqx.filter_jit
def coefficients(
    geometry: Geometry, alpha: Float[ArrayLike, "..."], phi: Float[ArrayLike, "..."], flow: FlowModel = FlowModel()
) -> Coefficients:
    """Force, moment, C_xa and m for flow directions (α, φ) (rad, broadcast together)."""
    alpha, phi = jnp.broadcast_arrays(jnp.asarray(alpha, float), jnp.asarray(phi, float))
    fn = lambda a, f: _direction_loads(geometry, flow, a, f)  # noqa: E731
    out = jax.vmap(fn)(alpha.ravel(), phi.ravel())
    return jax.tree.map(lambda x: x.reshape(alpha.shape + x.shape[1:]), out)


_ALPHA_BLOCK = 256
"""Angles per batch of `_unshadowed_roll_tables` (bounds its memory: batch × roll nodes × panels)."""


def _unshadowed_roll_tables(geometry: Geometry, alpha: Float[Array, " n"], flow: FlowModel):
    """`roll_tables` without shadowing, summed in closed form on the (α, φ, panel) grid.

    With j = (0, −sin φ, cos φ) and b = n·j, a panel's c = n·e_V = n_x cos α + b sin α. The
    traction −p n − τ(e_V − c n) = (τc − p) n − τ e_V, so with r the panel centre relative to the
    centre of mass (e_V × k = (−sin α, −cos α sin φ, cos α cos φ), e_V·j = sin α), per panel:
    C_xa S = A [p c + τ(1 − c²)], m S l = A [(τc − p)(r × n)·k + τ(r_x sin α + (r_y sin φ −
    r_z cos φ) cos α)] and ∂m/∂x_cm S l = A [(τc − p) b − τ sin α]. The geometry enters through
    (φ, panel) tables and per-panel scalars only, so the forward and the reverse pass are a few
    fused loops over the grid; the per-direction path (`_direction_loads`, many small ops per
    direction) costs ~6× its forward in reverse mode, which dominated design gradients.
    """
    panels = geometry.panels
    phi, weight = flow.roll.rule()
    cos_phi, sin_phi = np.cos(phi)[:, None], np.sin(phi)[:, None]
    cos_a, sin_a = jnp.cos(alpha)[:, None, None], jnp.sin(alpha)[:, None, None]
    n, r, area = panels.normals, panels.centres - geometry.cm, panels.areas
    r_cross_n = jnp.cross(r, n)
    b = n[:, 2] * cos_phi - n[:, 1] * sin_phi  # (φ, panel)
    c = n[:, 0] * cos_a + b * sin_a  # (α, φ, panel)
    p, tau = flow.surface.pressure_shear(c)
    along_normal = tau * c - p
    moment_arm = r[:, 0] * sin_a + (r[:, 1] * sin_phi - r[:, 2] * cos_phi) * cos_a
    pitch_axis = r_cross_n[:, 1] * cos_phi + r_cross_n[:, 2] * sin_phi
    integrands = (
        p * c + tau * (1.0 - c**2),
        along_normal * pitch_axis + tau * moment_arm,
        along_normal * b - tau * sin_a,
    )
    # The weighted sums over (φ, panel) as matrix-vector products: cheaper than reductions on CPU.
    area_weight = (area * weight[:, None]).ravel()
    drag, pitch, pitch_cm = (x.reshape(alpha.size, -1) @ area_weight for x in integrands)
    return drag / geometry.ref_area, pitch / (geometry.ref_area * geometry.ref_length), pitch_cm / (
        geometry.ref_area * geometry.ref_length
    )


def roll_tables(
    geometry: Geometry, alpha: Float[ArrayLike, "..."], flow: FlowModel = FlowModel()
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """φ-averages of C_xa, m and ∂m/∂x_cm at the angles ``alpha`` (rad, any shape).

    Returns ``(drag, pitch, pitch_cm)``: the drag coefficient C_xa(α) and the restoring-moment
    coefficient m(α) of `roll_averaged`, and ∂m/∂x_cm (1/m), the change of m per metre of
    centre-of-mass shift forward along the body x axis. m is affine in that shift, so the
    centre of mass at cm + (d, 0, 0) gives m + d ∂m/∂x_cm exactly: with the small-α values this
    places the centre of pressure (`centre_of_pressure`) or ballast for a wanted margin. Moving
    the centre of mass by dx along the axis adds −dx x × F to the moment, hence ∂m/∂x_cm =
    (C_z cos φ − C_y sin φ)/l, averaged over φ by ``flow.roll``.

    Without shadowing the sums are in closed form, in blocks of angles. With shadowing the
    angles are evaluated one by one (``lax.map`` with rematerialisation), so reverse-mode
    gradients over large α grids keep a small memory footprint.
    """
    # Unshadowed: `_unshadowed_roll_tables`, `_ALPHA_BLOCK` angles at a time.
    alpha = jnp.asarray(alpha, float)
    shape, alpha = alpha.shape, alpha.ravel()
    if flow.shadowing is None or not _occluder_mask(geometry.panels).any():
        one = lambda a: jnp.stack(_unshadowed_roll_tables(geometry, a[None], flow))[:, 0]  # noqa: E731
        tables = tuple(jax.lax.map(one, alpha, batch_size=_ALPHA_BLOCK).T)
    else:
        phi, weight = flow.roll.rule()
        phi = jnp.asarray(phi)

        @jax.checkpoint
        def one(a):
            out = jax.vmap(lambda f: _direction_loads(geometry, flow, a, f))(phi)
            slope = (out.force[:, 2] * jnp.cos(phi) - out.force[:, 1] * jnp.sin(phi)) / geometry.ref_length
            return out.drag @ weight, out.pitch @ weight, slope @ weight

        tables = jax.lax.map(one, alpha)
    return tuple(t.reshape(shape) for t in tables)


@eqx.filter_jit
def roll_averaged(
    geometry: Geometry, alpha: Float[ArrayLike, "..."], flow: FlowModel = FlowModel()
) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """φ-averaged drag coefficient C_xa(α) and restoring-moment coefficient m(α), any α shape."""
    drag, pitch, _ = roll_tables(geometry, alpha, flow)
    return drag, pitch


def ballistic_coefficient(
    geometry: Geometry, alpha: Float[ArrayLike, "..."], flow: FlowModel = FlowModel()
) -> Float[Array, "..."]:
    """Exact φ-averaged β(α) = C_xa S / m, m²/kg (the tabulated input of the closed form)."""
    return roll_averaged(geometry, alpha, flow)[0] * geometry.ref_area / geometry.mass


def restoring_moment(
    geometry: Geometry, alpha: Float[ArrayLike, "..."], flow: FlowModel = FlowModel()
) -> Float[Array, "..."]:
    """φ-averaged restoring-moment coefficient m(α) (relative to q S l; < 0 restores)."""
    return roll_averaged(geometry, alpha, flow)[1]


_SLOPE_STEPS = 1e-5 * np.array([1.0, 2.0, 4.0])
"""Angles (rad) of the Richardson extrapolation of m(α)/sin α to α → 0⁺."""


def _slope_limit(values_over_sin: Float[Array, " 3"]) -> Float[Array, ""]:
    # g(h), g(2h), g(4h) → g(0⁺) with an O(h³) error.
    g = values_over_sin
    return (8 * g[0] - 6 * g[1] + g[2]) / 3


def restoring_slope(geometry: Geometry, flow: FlowModel = FlowModel()) -> Float[Array, ""]:
    """Small-α slope m0 = lim_{α→0⁺} m(α)/sin α (the box's m0 = −2Δ/l).

    The limit is one-sided (faces parallel to the axis make m kinked at α = 0, so automatic
    derivatives there are wrong): m/sin α at α = h, 2h, 4h (h = 1e-5) is extrapolated to
    third order, error O(h³). Requires m to be smooth on (0, 4h], i.e. no panel normal within
    4h of the transverse plane other than exactly in it.

    With shadowing this is the limit of the *sampled* model. A shadow that begins at α = 0⁺ (the
    body hiding the roots of the leeward feathers hinged on its rear edge) grows linearly in α,
    but reaches the first sample row only at α ≈ spacing × sin δ / L, so the slope is the
    unshadowed one; the least-squares `fit_sin` over a range of α includes the shadows.
    """
    return _slope_limit(restoring_moment(geometry, _SLOPE_STEPS, flow) / np.sin(_SLOPE_STEPS))


@eqx.filter_jit
def centre_of_pressure(geometry: Geometry, flow: FlowModel = FlowModel()) -> Float[Array, ""]:
    """Axial position x_cp (m, body axes) of the small-α centre of pressure: m0 = 0 with the
    centre of mass at (x_cp, 0, 0). The static stability margin is (x_cm − x_cp) / l > 0."""
    _, pitch, pitch_cm = roll_tables(geometry, jnp.asarray(_SLOPE_STEPS), flow)
    sin = np.sin(_SLOPE_STEPS)
    # m0 is affine in the axial centre-of-mass position: its root is the centre of pressure.
    return geometry.cm[0] - _slope_limit(pitch / sin) / _slope_limit(pitch_cm / sin)


def fit_sin(
    m_fn: Callable[[Array], ArrayLike], num: int = 181, alpha_max: float = np.pi
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Least-squares m(α) ≈ m0 sin α on ``num`` uniform α ∈ [0, alpha_max] (rad), as in the
    article; returns ``(m0, max_abs_error)``."""
    alpha = jnp.linspace(0.0, alpha_max, num)
    values = jnp.asarray(m_fn(alpha))
    s = jnp.sin(alpha)
    m0 = values @ s / (s @ s)
    return m0, jnp.max(jnp.abs(values - m0 * s))


class AeroSummary(eqx.Module):
    """What the reduced model needs from a geometry (see `summarize`).

    Attributes:
        S, l: reference area (m²) and length (m).
        ballistic_coeffs: a_σi of β(α) ≈ Σ a_σi cosⁱα, m²/kg; ballistic_fit_error: max |error|.
        m0: small-α slope of m(α) (`restoring_slope`).
        m0_fit, m0_fit_error: least-squares m(α) ≈ m0_fit sin α on [0, π] and its max |error|.
        x_cp: small-α centre of pressure on the axis, m; margin: (x_cm − x_cp) / l.
    """

    S: Float[Array, ""]
    l: Float[Array, ""]
    ballistic_coeffs: Float[Array, " n"]
    ballistic_fit_error: Float[Array, ""]
    m0: Float[Array, ""]
    m0_fit: Float[Array, ""]
    m0_fit_error: Float[Array, ""]
    x_cp: Float[Array, ""]
    margin: Float[Array, ""]


@eqx.filter_jit
def summarize(geometry: Geometry, degree: int = 6, flow: FlowModel = FlowModel(), num: int = 181) -> AeroSummary:
    """Eq. (3) series of the φ-averaged β(α) (degree ``degree``, ``num`` α points on [0, π]), the
    m0 sin α fit and small-α slope, centre of pressure and margin; all differentiable."""
    grid = jnp.linspace(0.0, jnp.pi, num)
    drag, pitch, pitch_cm = roll_tables(geometry, jnp.concatenate([grid, _SLOPE_STEPS]), flow)
    beta = drag[:num] * geometry.ref_area / geometry.mass
    # One table serves both fits (they use the same uniform grid).
    coeffs, beta_err = fit_cos_series(lambda a: beta, degree, num)
    m0_fit, m_err = fit_sin(lambda a: pitch[:num], num)
    m0 = _slope_limit(pitch[num:] / np.sin(_SLOPE_STEPS))
    # m0 is affine in the axial centre-of-mass position: its root is the centre of pressure.
    x_cp = geometry.cm[0] - m0 / _slope_limit(pitch_cm[num:] / np.sin(_SLOPE_STEPS))
    return AeroSummary(
        S=geometry.ref_area,
        l=geometry.ref_length,
        ballistic_coeffs=coeffs,
        ballistic_fit_error=beta_err,
        m0=m0,
        m0_fit=m0_fit,
        m0_fit_error=m_err,
        x_cp=x_cp,
        margin=(geometry.cm[0] - x_cp) / geometry.ref_length,
    )


# --- The moment as a smooth field of the flow direction -------------------------------------


def _sphere_basis(x, y, z, degree: int):
    """Polynomials of degree ≤ ``degree`` on the unit sphere, evaluated at e = (x, y, z).

    With e = (cos α, −sin α sin φ, sin α cos φ): T_k(cos α) sinᵐα cos mφ and T_k(cos α) sinᵐα
    sin mφ for k + m ≤ degree (T_k Chebyshev), (degree + 1)² functions, stacked on a new first
    axis. sinᵐα e^{imφ} = (z − i y)ᵐ is a polynomial in e, so every function is smooth on the
    whole sphere, the poles α = 0, π included; together they span the spherical harmonics of
    degree ≤ ``degree``. Cos terms first (m = 0, …, degree; k = 0, …, degree − m), then sin.
    """
    cheb, c, s = _factors(x, y, z, degree)
    m_cos, k_cos, m_sin, k_sin = _basis_index(degree)
    return jnp.concatenate([c[m_cos] * cheb[k_cos], s[m_sin] * cheb[k_sin]])


def _factors(x, y, z, degree: int):
    """T_k(x) (k ≤ degree) and sinᵐα cos mφ, sinᵐα sin mφ (m ≤ degree), each stacked on axis 0."""
    cheb = [jnp.ones_like(x), x]
    for _ in range(degree - 1):
        cheb.append(2.0 * x * cheb[-1] - cheb[-2])
    c, s = [jnp.ones_like(x)], [jnp.zeros_like(x)]
    for _ in range(degree):
        c, s = c + [c[-1] * z + s[-1] * y], s + [s[-1] * z - c[-1] * y]
    return jnp.stack(cheb[: degree + 1]), jnp.stack(c), jnp.stack(s)


def _basis_index(degree: int):
    """(m, k) of the cos and the sin terms of `_sphere_basis`, in its order."""
    pairs = [(m, k) for m in range(degree + 1) for k in range(degree + 1 - m)]
    m_cos, k_cos = np.array(pairs).T
    sin = [(m, k) for m, k in pairs if m]
    m_sin, k_sin = np.array(sin).T if sin else (np.zeros(0, int), np.zeros(0, int))
    return m_cos, k_cos, m_sin, k_sin


def _basis_size(degree: int) -> int:
    return (degree + 1) ** 2


def _triangle(coeffs: Float[Array, "... k"], degree: int) -> tuple[Float[Array, "... m k"], Float[Array, "... m k"]]:
    """Coefficients in `_sphere_basis` order as (cos, sin) tables [m, k] (zero where k + m > degree)."""
    n = degree + 1
    index = np.zeros((2, n, n), dtype=int)
    used = np.zeros((2, n, n), dtype=bool)
    i = 0
    for part, first in ((0, 0), (1, 1)):
        for m in range(first, n):
            index[part, m, : n - m] = np.arange(i, i + n - m)
            used[part, m, : n - m] = True
            i += n - m
    tables = jnp.where(used, coeffs[..., index], 0.0)
    return tables[..., 0, :, :], tables[..., 1, :, :]


def _evaluate(tables, degree: int, x, y, z):
    """Σ_{m,k} (C[..., m, k] cos-term + S[..., m, k] sin-term) at e = (x, y, z): the fast form
    of `_sphere_basis` contracted with coefficients (a few dozen array ops for any degree)."""
    cos_t, sin_t = tables
    cheb, c, s = _factors(x, y, z, degree)
    return jnp.einsum("...mk,m,k->...", cos_t, c, cheb) + jnp.einsum("...mk,m,k->...", sin_t, s, cheb)


def sphere_nodes(degree: int, oversampling: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit nodes on the sphere of flow directions: Gauss–Legendre in cos α × uniform φ.

    ``oversampling`` × (degree + 1) points in cos α and twice as many in φ (offset by half a
    spacing from φ = 0, so that no node lies on a mirror plane of a four-fold body). Returns
    (α, φ, w): angles in rad and quadrature weights summing to 1.
    """
    n_alpha, n_phi = oversampling * (degree + 1), 2 * oversampling * (degree + 1)
    x, wx = np.polynomial.legendre.leggauss(n_alpha)
    phi = 2 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    alpha = np.arccos(x)
    A, P = np.meshgrid(alpha, phi, indexing="ij")
    W = np.broadcast_to((wx / 2)[:, None] / n_phi, A.shape)
    return A.ravel(), P.ravel(), W.ravel()


class MomentField(eqx.Module):
    """A smooth fit of the aerodynamic moment coefficient vector c_M(e_V) (body axes, relative
    to q S l) as a function of the flow direction e_V in body axes (`fit_moment_field`).

    The fit is the Helmholtz–Hodge decomposition of the moment on the sphere of directions,

        c_M(e) = e × ∇U(e) − ∇_s Ψ(e) + μ(e) e,

    with U, Ψ, μ polynomials of degree ≤ ``degree`` on the sphere (spherical harmonics): the
    potential U, whose torque does work −dU along any motion (a k U is the potential in the
    Jacobi integral of `rigid_body`); the swirl Ψ, a torque that does net work around closed paths of
    the flow direction (no potential); μ, the moment about the flow direction. The axisymmetric
    m0 sin α model is U = m0 e_x, Ψ = μ = 0. Every component of c_M is then a polynomial of
    degree ≤ degree + 1 on the sphere, smooth at α = 0 and π and in φ.

    Attributes:
        moment: (cos, sin) coefficient tables, shape (3, degree + 2, degree + 2) each, of the
            three components of c_M (dimensionless).
        potential: (cos, sin) tables, (degree + 1, degree + 1) each, of U (dimensionless).
        ref_area, ref_length: S (m²) and l (m) that c_M refers to.
        fit_error: max of |c_M fit − c_M data| (vector norm) over the fit nodes and four times
            as many `check_directions` between them (the fit is worst between the nodes, at
            the kinks and shadow edges of the data): a sampled maximum.
        fit_rms: root mean square of that error over the sphere (quadrature on the nodes).
        potential_rms, swirl_rms, axial_rms: root mean square over the sphere of the three
            parts e × ∇U, −∇_sΨ and μ e of the fit.
        degree: static degree of U, Ψ and μ.
    """

    moment: tuple[Float[Array, "3 m k"], Float[Array, "3 m k"]]
    potential: tuple[Float[Array, "m k"], Float[Array, "m k"]]
    ref_area: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    ref_length: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    fit_error: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    fit_rms: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    potential_rms: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    swirl_rms: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    axial_rms: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    degree: int = eqx.field(static=True)

    def components(
        self, x: Float[ArrayLike, "..."], y: Float[ArrayLike, "..."], z: Float[ArrayLike, "..."]
    ) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
        """c_M = (c_Mx, c_My, c_Mz) (dimensionless) at the flow direction e_V = (x, y, z) in body
        axes (unit; any shapes that broadcast together: the components have the broadcast shape)."""
        x, y, z = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (x, y, z)))
        shape = x.shape
        one = lambda x, y, z: _evaluate(self.moment, self.degree + 1, x, y, z)  # noqa: E731
        out = jax.vmap(one)(x.ravel(), y.ravel(), z.ravel()) if shape else one(x, y, z)
        return tuple(out[..., j].reshape(shape) for j in range(3))

    def __call__(self, e_V: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
        """c_M(e_V), shape (..., 3)."""
        e_V = jnp.asarray(e_V, jnp.float64)
        return jnp.stack(self.components(e_V[..., 0], e_V[..., 1], e_V[..., 2]), -1)

    def potential_at(self, e_V: Float[ArrayLike, "... 3"]) -> Float[Array, "..."]:
        """The potential U(e_V) of the conservative part (dimensionless; defined up to a constant,
        fixed by U having zero mean over the sphere)."""
        e_V = jnp.asarray(e_V, jnp.float64)
        x, y, z = e_V[..., 0], e_V[..., 1], e_V[..., 2]
        one = lambda x, y, z: _evaluate(self.potential, self.degree, x, y, z)  # noqa: E731
        return jax.vmap(one)(x.ravel(), y.ravel(), z.ravel()).reshape(x.shape) if x.shape else one(x, y, z)

    def potential_part(self, oversampling: int = 2) -> "MomentField":
        """The conservative part alone, c_M = e × ∇U (the swirl and axial parts dropped), with
        which the Jacobi integral of `rigid_body` is conserved. Its ``fit_error`` is that of
        representing e × ∇U (rounding); what was dropped is ``swirl_rms`` and ``axial_rms`` of
        ``self``."""
        potential = self.potential
        fn = lambda a, f: jax.vmap(lambda e: jnp.cross(e, jax.grad(lambda v: _evaluate(potential, self.degree, *v))(e)))(  # noqa: E731
            flow_direction(a, f)
        )
        return fit_moment_field(fn, self.degree, self.ref_area, self.ref_length, oversampling)

    def describe(self) -> dict:
        """JSON-serialisable record of the fit (degree, reference values, errors, parts)."""
        fields = ("ref_area", "ref_length", "fit_error", "fit_rms", "potential_rms", "swirl_rms", "axial_rms")
        return {"degree": self.degree, **{f: float(getattr(self, f)) for f in fields}}


def _hodge_columns(alpha, phi, degree: int):
    """Columns [e × ∇b | −∇_s b | b e] of the basis b of `_sphere_basis` at the nodes: (n, 3, 3K − 2).

    The constant b has no gradient and is left out of the first two families."""
    e = flow_direction(alpha, phi)
    values = jax.vmap(lambda v: _sphere_basis(v[0], v[1], v[2], degree))(e)  # (n, K)
    grads = jax.vmap(jax.jacfwd(lambda v: _sphere_basis(v[0], v[1], v[2], degree)))(e)  # (n, K, 3)
    grads = grads[:, 1:]
    tangential = grads - jnp.sum(grads * e[:, None, :], -1, keepdims=True) * e[:, None, :]
    rotated = jnp.cross(jnp.broadcast_to(e[:, None, :], tangential.shape), tangential)
    radial = values[:, :, None] * e[:, None, :]
    columns = jnp.concatenate([rotated, -tangential, radial], axis=1)  # (n, 3K − 2, 3)
    return e, values, jnp.swapaxes(columns, 1, 2)


def _weighted_lstsq(A, b, w):
    """Least squares of A c ≈ b with row weights w (QR, differentiable)."""
    sw = jnp.sqrt(w)
    q, r = jnp.linalg.qr(A * sw[:, None])
    return jax.scipy.linalg.solve_triangular(r, q.T @ (b * sw))


def fit_moment_field(
    moment_fn: Callable[[Array, Array], ArrayLike],
    degree: int = 12,
    ref_area: Float[ArrayLike, ""] = 1.0,
    ref_length: Float[ArrayLike, ""] = 1.0,
    oversampling: int = 2,
    checks: tuple[Float[ArrayLike, "..."], Float[ArrayLike, "..."]] | None = None,
) -> MomentField:
    """Fit a `MomentField` of ``degree`` to ``moment_fn(α, φ)`` → c_M, shape (n, 3).

    ``moment_fn`` takes 1-D arrays of α and φ (rad) at `sphere_nodes`. The fit is the
    least-squares projection (the sphere's quadrature weights) onto the Hodge families of
    `MomentField`, so it is continuous wherever the data are not (hard shadow edges) and its
    error there is the price: look at ``fit_error`` and ``fit_rms``. ``checks``: optional
    (α, φ) arrays of more directions where the error is measured (where the data kink).
    Differentiable in whatever ``moment_fn`` closes over.
    """
    if isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= 40:
        raise ValueError(f"fit_moment_field: degree must be an integer in [1, 40], got {degree!r}")
    if isinstance(oversampling, bool) or not isinstance(oversampling, int) or not 1 <= oversampling <= 8:
        raise ValueError(f"fit_moment_field: oversampling must be an integer in [1, 8], got {oversampling!r}")
    alpha, phi, _ = sphere_nodes(degree, oversampling)
    check_alpha, check_phi = check_directions(4 * len(alpha))
    if checks is not None:
        check_alpha = np.concatenate([check_alpha, np.asarray(checks[0], float).ravel()])
        check_phi = np.concatenate([check_phi, np.asarray(checks[1], float).ravel()])
    both = moment_fn(jnp.asarray(np.concatenate([alpha, check_alpha])), jnp.asarray(np.concatenate([phi, check_phi])))
    both = jnp.asarray(both, jnp.float64)
    ref = (jnp.asarray(ref_area, jnp.float64), jnp.asarray(ref_length, jnp.float64))
    e_check = flow_direction(check_alpha, check_phi)
    return _fit(both[: len(alpha)], both[len(alpha) :], e_check, *ref, degree, oversampling)


def check_directions(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` directions (α, φ) in rad, a Fibonacci lattice on the sphere (none on a fit node, a
    pole or a mirror plane of a four-fold body): where `fit_moment_field` measures its error."""
    i = np.arange(n) + 0.5
    return np.arccos(1.0 - 2.0 * i / n), np.mod(np.pi * (1.0 + np.sqrt(5.0)) * i, 2.0 * np.pi)


@eqx.filter_jit
def _fit(data, check, e_check, ref_area, ref_length, degree: int, oversampling: int) -> MomentField:
    alpha, phi, w = sphere_nodes(degree, oversampling)
    e, values, columns = _hodge_columns(alpha, phi, degree)
    n, K = len(alpha), _basis_size(degree)
    rows_w = jnp.repeat(jnp.asarray(w), 3)
    coeffs = _weighted_lstsq(columns.reshape(3 * n, -1), data.reshape(-1), rows_w)
    parts = [columns[:, :, : K - 1] @ coeffs[: K - 1], columns[:, :, K - 1 : 2 * K - 2] @ coeffs[K - 1 : 2 * K - 2],
             columns[:, :, 2 * K - 2 :] @ coeffs[2 * K - 2 :]]  # fmt: skip
    fitted = parts[0] + parts[1] + parts[2]
    error = jnp.linalg.norm(fitted - data, axis=-1)
    rms = lambda v: jnp.sqrt(jnp.sum(w * jnp.sum(v**2, -1)))  # noqa: E731
    # Each component of the fit is a polynomial of degree ≤ degree + 1 on the sphere: its
    # coefficients in that basis follow exactly from the values at the nodes.
    wide = jax.vmap(lambda v: _sphere_basis(v[0], v[1], v[2], degree + 1))(e)
    components = jnp.stack([_weighted_lstsq(wide, fitted[:, j], jnp.asarray(w)) for j in range(3)])
    u = jnp.concatenate([jnp.zeros(1), coeffs[: K - 1]])
    u = u.at[0].add(-jnp.sum(w * (values @ u)))
    tables = _triangle(components, degree + 1)
    at_check = jax.vmap(lambda v: _evaluate(tables, degree + 1, *v))(e_check)
    error = jnp.concatenate([error, jnp.linalg.norm(at_check - check, axis=-1)])
    return MomentField(
        moment=tables,
        potential=_triangle(u, degree),
        ref_area=ref_area,
        ref_length=ref_length,
        fit_error=jnp.max(error),
        fit_rms=rms(fitted - data),
        potential_rms=rms(parts[0]),
        swirl_rms=rms(parts[1]),
        axial_rms=rms(parts[2]),
        degree=degree,
    )


def panel_moment_field(
    geometry: Geometry, flow: FlowModel = FlowModel(), degree: int = 12, oversampling: int = 2
) -> MomentField:
    """The `MomentField` of a panel geometry: `fit_moment_field` of `coefficients`' moment.

    The full moment vector of the panel model, all three components, with every φ-dependence
    of a body that is not axisymmetric (canted or twisted feathers, a 6U's rectangular section,
    a CAD mesh). Cost: `sphere_nodes` directions (2(degree + 1) × 4(degree + 1)) of the panel
    model.
    """
    def fn(alpha, phi):
        # In blocks of a fixed size (one compilation): the shadow test holds panels² × samples
        # per direction.
        n = alpha.shape[0]
        pad = -n % _DIRECTION_BLOCK
        alpha, phi = (jnp.concatenate([x, jnp.zeros(pad)]) for x in (alpha, phi))
        blocks = [coefficients(geometry, alpha[i : i + _DIRECTION_BLOCK], phi[i : i + _DIRECTION_BLOCK], flow).moment
                  for i in range(0, n + pad, _DIRECTION_BLOCK)]  # fmt: skip
        return jnp.concatenate(blocks)[:n]

    normals = geometry.panels.normals
    checks = None if isinstance(normals, jax.core.Tracer) else edge_on_directions(np.asarray(normals))
    return fit_moment_field(fn, degree, geometry.ref_area, geometry.ref_length, oversampling, checks)


_DIRECTION_BLOCK = 512
"""Flow directions per call of `coefficients` in `panel_moment_field`."""

_MAX_EDGE_ON_NORMALS = 32
"""Above this many distinct panel normals (a fine mesh: many small kinks) `edge_on_directions`
adds no directions."""


def edge_on_directions(normals: np.ndarray, per_circle: int = 90) -> tuple[np.ndarray, np.ndarray]:
    """(α, φ), rad, on the great circles n·e_V = 0 of the distinct panel normals ``normals``
    (n, 3), and where two of them cross: where faces turn edge-on to the flow their loads kink,
    and a smooth fit has its largest errors (`panel_moment_field` measures ``fit_error`` there
    too); empty for more than `_MAX_EDGE_ON_NORMALS` distinct normals."""
    unique = []
    for n in np.asarray(normals, float):
        n = n / np.linalg.norm(n)
        if all(abs(abs(n @ m) - 1) > 1e-9 for m in unique):
            unique.append(n)
        if len(unique) > _MAX_EDGE_ON_NORMALS:
            return np.zeros(0), np.zeros(0)
    t = 2 * np.pi * (np.arange(per_circle) + 0.5) / per_circle
    points = []
    for n in unique:
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        points.append(np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)
    # Where two circles cross, two faces are edge-on at once.
    crossings = [np.cross(n, m) for i, n in enumerate(unique) for m in unique[:i]]
    crossings = [c / np.linalg.norm(c) for c in crossings if np.linalg.norm(c) > 1e-9]
    e = np.concatenate(points + [np.array(crossings).reshape(-1, 3), -np.array(crossings).reshape(-1, 3)])
    return np.arctan2(np.hypot(e[:, 1], e[:, 2]), e[:, 0]), np.arctan2(-e[:, 1], e[:, 2])


def axisymmetric_moment_field(
    m0: Float[ArrayLike, ""], ref_area: Float[ArrayLike, ""] = 1.0, ref_length: Float[ArrayLike, ""] = 1.0, degree: int = 1
) -> MomentField:
    """The `MomentField` of m(α) = m0 sin α relative to q S l (S = ``ref_area`` m², l =
    ``ref_length`` m): c_M = m0 (e_V × e_x), U = m0 e_x, exact to rounding at any degree."""
    fn = lambda a, f: m0 * jnp.cross(flow_direction(a, f), jnp.array([1.0, 0.0, 0.0]))  # noqa: E731
    return fit_moment_field(fn, degree, ref_area, ref_length)
