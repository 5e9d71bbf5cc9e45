"""Gradient-based design of an aerodynamically stabilized CubeSat.

A requirement "α_max ≤ α* at H* with probability ≥ p* for these separation rates" is met at least
cost (drag, stabilizer mass or restoring-torque margin) by an augmented-Lagrangian optimisation
with optax L-BFGS inner solves, on the differentiable estimators of `nanosat_jax.probability`.

**Parametrization.** `CubeSatDesign` holds the design variables as pytree leaves — centre-of-mass
position (static stability margin), deployable extension, stabilizer feather length and cant,
inertia factors — and builds the panel geometry (`geometry.cubesat`), so a single change moves S,
l, m0, the eq. (3) β series, the mass and the inertias consistently (`Satellite` via
`aero.summarize`). Stabilizer and extension masses scale with their size (areal / linear density).

**Cost and accuracy notes.** The design flow model defaults to *no* shadowing: with the smooth
shadow test a value-and-gradient costs ~10 s instead of ~20 ms (see `aero`), which is too slow
inside an optimizer; re-check an optimum with shadowing on (`aero.FlowModel()`), as the design
notebook does. A requirement is evaluated at the altitude where the rates are given (the
separation altitude H) unless it names a lower H* (``Requirement.H_star``): then α_max is followed
down the adiabatic descent from H to H* (`probability.descent_probability_samples`; the descent
only lowers α_max, so the separation-altitude reading is the conservative one), at the cost of
a few path evaluations per estimate. `expected_beta` follows the same H* (each draw carried down
the descent, `probability.descent_oscillations`), as does `probability.quantile(...,
H_star=req.H_star)` for the α_max percentiles. `sensitivities` takes any ``quantities``
callable, so its outputs are at whatever altitude that callable evaluates them; through the
descent path its default reverse mode compiles ~2.5× more slowly than ``mode="forward"``.

**Bounds and constraints.** Each variable lives in [lower, upper] through x = lo + (hi − lo)
σ(z) (σ the logistic function; lo = hi fixes a variable). Inequality constraints g_i(x) ≤ 0 enter
the Powell–Hestenes–Rockafellar augmented Lagrangian; the probability constraint is written
g = ln L* − ln L(P), L(P) = ln(1/(1 − P)), which is linear in ln|a| in the planar Rayleigh limit.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float, PRNGKeyArray

from . import _checks, aero, geometry, probability
from .averaging import Oscillation
from .elliptic import elliprd, elliprf
from .orbit import circular_velocity, dynamic_pressure, gravity
from .probability import RateNoise
from .sampling import NormalRates, RayleighRates, SeparationSampler
from .satellite import Satellite

CM_TOLERANCE = {1: 0.02, 2: 0.045, 3: 0.07, 6: 0.045}
"""Allowed axial distance (m) of the centre of mass from the stowed box's geometric centre
(CubeSat Design Specification rev. 14, Z axis), by CubeSat size."""

_f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731


class CubeSatDesign(eqx.Module):
    """Design variables (float leaves, differentiable) and fixed configuration (static).

    Variables:
        cm_x: axial centre-of-mass position, m, from the deployed box's centre (+ forward).
        deployed_units: rear extension length in CubeSat units (113.5 mm), ≥ 0.
        feather_length: length of each stabilizer feather, m.
        feather_cant: cant angle of the feathers from the axis, rad.
        jx_scale, jn_scale: factors on the geometry's Jx and Jn (1 = homogeneous components),
            standing for the internal mass layout (e.g. batteries moved outwards).
    Configuration: ``units`` (1, 2, 3, 6), ``bus_mass`` (kg), ``extension_mass_per_unit``
    (kg per unit of extension), ``feather_count`` (0: a plain box), ``feather_areal_density``
    (kg/m²; feather width = box width), ``degree`` of the β fit, ``num`` α points of the fits
    and the aerodynamic ``flow`` model.
    """

    cm_x: Float[Array, ""] = eqx.field(converter=_f64)
    deployed_units: Float[Array, ""] = eqx.field(converter=_f64, default=0.0)
    feather_length: Float[Array, ""] = eqx.field(converter=_f64, default=0.0)
    feather_cant: Float[Array, ""] = eqx.field(converter=_f64, default=0.0)
    jx_scale: Float[Array, ""] = eqx.field(converter=_f64, default=1.0)
    jn_scale: Float[Array, ""] = eqx.field(converter=_f64, default=1.0)
    units: int = eqx.field(static=True, default=3)
    bus_mass: float = eqx.field(static=True, default=2.6)
    extension_mass_per_unit: float = eqx.field(static=True, default=0.3)
    feather_count: int = eqx.field(static=True, default=4)
    feather_areal_density: float = eqx.field(static=True, default=2.5)
    degree: int = eqx.field(static=True, default=6)
    num: int = eqx.field(static=True, default=91)
    flow: aero.FlowModel = eqx.field(static=True, default=aero.FlowModel(shadowing=None))

    @property
    def stowed_length(self) -> float:
        return geometry.cubesat_length(self.units)

    @property
    def width(self) -> float:
        return geometry.SIX_U[1] if self.units == 6 else geometry.UNIT_WIDTH

    @property
    def extension_mass(self) -> Float[Array, ""]:
        """Mass of the deployable extension, kg."""
        return self.extension_mass_per_unit * self.deployed_units

    @property
    def feather_mass(self) -> Float[Array, ""]:
        """Mass of one feather, kg."""
        return self.feather_areal_density * self.feather_length * self.width

    @property
    def stabilizer_mass(self) -> Float[Array, ""]:
        """Mass of everything that is there for stability (feathers and extension), kg."""
        return self.feather_count * self.feather_mass + self.extension_mass

    def geometry(self) -> geometry.Geometry:
        """The panel geometry (`geometry.cubesat`), centre of mass at ``cm_x`` on the axis."""
        g = geometry.cubesat(
            units=self.units, deployed_units=self.deployed_units, mass=self.bus_mass,
            deployed_mass=self.extension_mass, feather_count=self.feather_count,
            feather_length=self.feather_length, feather_cant=self.feather_cant,
            feather_mass=self.feather_mass, cm_x=self.cm_x,
        )  # fmt: skip
        J = g.inertia * jnp.diag(jnp.stack([self.jx_scale, self.jn_scale, self.jn_scale]))
        return eqx.tree_at(lambda t: t.inertia, g, J)

    def evaluate(self) -> tuple[Satellite, aero.AeroSummary]:
        """The `Satellite` of this design and its aerodynamic summary (margin, fit errors)."""
        g = self.geometry()
        s = aero.summarize(g, self.degree, self.flow, self.num)
        sat = Satellite(
            mass=g.mass, Jx=g.inertia[0, 0], Jn=0.5 * (g.inertia[1, 1] + g.inertia[2, 2]),
            S=s.S, l=s.l, m0=s.m0, ballistic_coeffs=s.ballistic_coeffs,
        )  # fmt: skip
        return sat, s

    def satellite(self) -> Satellite:
        return self.evaluate()[0]

    def cm_offset(self) -> Float[Array, ""]:
        """Axial distance (m) of the centre of mass from the stowed box's geometric centre."""
        extension = self.deployed_units * geometry.UNIT_LENGTH
        return self.cm_x - 0.5 * extension

    def span(self) -> Float[Array, ""]:
        """Deployed radial extent of the feather tips from the axis, m."""
        tip = 0.5 * self.width + self.feather_length * jnp.sin(self.feather_cant)
        return jnp.where(self.feather_count > 0, tip, 0.5 * self.width)

    def overall_length(self) -> Float[Array, ""]:
        """Deployed axial length: box plus feathers' axial reach, m."""
        box = self.stowed_length + self.deployed_units * geometry.UNIT_LENGTH
        return box + jnp.where(self.feather_count > 0, self.feather_length * jnp.cos(self.feather_cant), 0.0)

    def variables(self) -> dict[str, Float[Array, ""]]:
        return {f: getattr(self, f) for f in VARIABLES}

    def replace(self, **values) -> "CubeSatDesign":
        return dataclasses.replace(self, **values)


VARIABLES = ("cm_x", "deployed_units", "feather_length", "feather_cant", "jx_scale", "jn_scale")
"""Names of the design variables of `CubeSatDesign`."""


class Requirement(eqx.Module):
    """P(α_max ≤ alpha_star at altitude H*) ≥ p_star for separations drawn by ``sampler`` at H.

    alpha_star in rad, H in m (the separation altitude, where the rates are given), ``atmosphere``
    a density model. ``H_star`` (m, ≤ H): the altitude the requirement holds at, reached by the
    adiabatic descent (``coupling`` "drag" or "article", see `descent`); None means H* = H,
    which is conservative (the descent only lowers α_max).
    """

    alpha_star: float = eqx.field(static=True, converter=float)
    p_star: float = eqx.field(static=True, converter=float)
    H: float = eqx.field(static=True, converter=float)
    sampler: SeparationSampler
    atmosphere: eqx.Module
    H_star: float | None = eqx.field(static=True, default=None)
    coupling: str = eqx.field(static=True, default="drag")

    def __check_init__(self):
        _checks.check_real("Requirement.alpha_star", self.alpha_star, 0.0, np.pi, lo_open=True, hi_open=True, unit="rad")
        _checks.check_real("Requirement.p_star", self.p_star, 0.0, 1.0, lo_open=True, hi_open=True)
        _checks.check_real("Requirement.H", self.H, 0.0, lo_open=True, unit="m")
        if self.H_star is not None:
            _checks.check_real("Requirement.H_star", self.H_star, 0.0, lo_open=True, unit="m")
        _checks.check_choice("Requirement.coupling", self.coupling, ("drag", "article"))
        if self.H_star is not None and not self.H_star <= self.H:
            raise ValueError(f"H_star must lie at or below the separation altitude H, got {self.H_star} > {self.H}")

    @property
    def rates(self):
        return self.sampler.rates


# ---------------------------------------------------------------------------- quantities
def probability_of(design: CubeSatDesign, req: Requirement, draws: RateNoise | None, path: str = "mc", rates=None):
    """P(α_max ≤ α*) at the requirement's H* (H if none): ``path="mc"`` conditional MC on
    ``draws`` (through the descent where H* < H), ``"planar"`` the analytic planar Rayleigh law
    (α0 = the sampler's fixed α0, ωx ignored). At H* < H the planar law is taken at the
    separation angle that the exact planar invariant (J fixed: the article's coupling, whatever
    ``req.coupling``) maps onto α* at H*; separation states over the top are counted as failing."""
    sat = design.satellite()
    rates = req.rates if rates is None else rates
    if path == "planar":
        a = sat.restoring_coefficient(req.H, req.atmosphere)
        alpha_star = req.alpha_star
        if req.H_star is not None:
            a_star = sat.restoring_coefficient(req.H_star, req.atmosphere)
            alpha_star = _planar_adiabatic(jnp.asarray(alpha_star), a_star, a)  # up the descent
        return probability.planar_probability(alpha_star, a, planar_sigma(rates), req.sampler.alpha0)
    return probability.probability(sat, draws, rates, req.alpha_star, req.H, req.atmosphere, req.H_star,
                                   req.coupling)[0]


def planar_sigma(rates) -> Float[Array, ""]:
    """σ of the transverse rate components (Rayleigh law, or normal with σy = σz), rad/s."""
    if isinstance(rates, RayleighRates):
        return rates.sigma_transverse
    if isinstance(rates, NormalRates):
        return rates.sigma_y
    raise TypeError(f"the planar path needs normal or Rayleigh transverse rates, got {type(rates).__name__}")


def restoring_magnitude(design: CubeSatDesign, req: Requirement) -> Float[Array, ""]:
    """|a(H)| = |m0| q S l / Jn, s⁻²."""
    return -design.satellite().restoring_coefficient(req.H, req.atmosphere)


def expected_beta(design: CubeSatDesign, req: Requirement, draws: RateNoise, rates=None) -> Float[Array, ""]:
    """E[β̄] (m²/kg) at the requirement's H* (H if none), pathwise Monte Carlo on ``draws``
    (through the descent with ``req.coupling`` where H* < H: `probability.expected_beta`)."""
    rates = req.rates if rates is None else rates
    return probability.expected_beta(design.satellite(), draws, rates, req.H, req.atmosphere, req.H_star,
                                     req.coupling)[0]


def probability_constraint(p, p_star) -> Float[Array, ""]:
    """g = ln L(p*) − ln L(P) ≤ 0 with L(P) = ln(1/(1 − P)) (well scaled across decades of P)."""
    L = lambda q: jnp.log(jnp.maximum(-jnp.log1p(-jnp.clip(q, 0.0, 1.0 - 1e-16)), 1e-300))  # noqa: E731
    return L(p_star) - L(p)


def _planar_invariant(m):
    """E(k) − k1²K(k) = m (R_F − R_D/3) at k² = m (the planar action over 4√|a|)."""
    m1 = 1.0 - m
    return m * (elliprf(0.0, m1, 1.0) - elliprd(0.0, m1, 1.0) / 3.0)


def _planar_adiabatic(alpha_max0, a0, a):
    """Planar α_max (rad) after a0 → a with √|a| (E − k1²K) conserved (eq. 8 solved exactly).

    Bisection in m = sin²(α_max/2) (robust up to 180°, where the eq. 8 series clips), then one
    implicit-function step for the gradient. |a| ≥ |a0| on the way down, so the target < 1; up
    (|a| < |a0|) a target ≥ 1 (no libration) gives α_max → π.
    """
    m0 = jnp.minimum(jnp.sin(0.5 * alpha_max0) ** 2, 1.0 - 1e-12)
    D = _planar_invariant(m0) * jnp.sqrt(a0 / a)
    D_, shape = jax.lax.stop_gradient(D), jnp.broadcast_shapes(m0.shape, D.shape)

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        below = _planar_invariant(mid) < D_
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 60, body, (jnp.zeros(shape), jnp.full(shape, 1.0 - 1e-12)))
    m = jax.lax.stop_gradient(0.5 * (lo + hi))
    slope = jax.vmap(jax.grad(_planar_invariant))(m.ravel()).reshape(shape)
    m = m - (_planar_invariant(m) - D) / jax.lax.stop_gradient(slope)
    return 2.0 * jnp.arcsin(jnp.sqrt(jnp.clip(m, 0.0, 1.0)))


def planar_lifetime(sat: Satellite, draws: RateNoise, rates, atmosphere, H0: float, H_end: float, n_heights: int = 24):
    """Mean orbital lifetime from H0 to H_end (m), s, in the planar adiabatic approximation.

    Each draw's α_max at H0 is exact (closed form); below, α_max(H) follows the planar invariant
    (eq. 8 solved exactly; R, G are ignored) and β̄(H) is the planar eq. (6) average at
    that amplitude. The time integral of eq. (2) uses the exact-for-exponential log-mean rule on
    ``n_heights`` altitudes. Cheap and differentiable; it overstates the coning part of β̄ only
    where R, G matter (fast roll or large α0). The full model is `monte_carlo.descent_study`.
    """
    heights = jnp.linspace(H0, H_end, n_heights)
    osc0 = probability.oscillations(sat, draws, rates, H0, atmosphere)
    a = sat.restoring_coefficient(heights, atmosphere)[:, None]
    al = _planar_adiabatic(osc0.alpha_max[None, :], osc0.a[None, :], a)
    zero = jnp.zeros_like(al)
    beta = Oscillation.from_alpha_max(al, zero, zero, a).mean_ballistic_coefficient(sat.ballistic_coeffs)
    rate = 2.0 * beta * (dynamic_pressure(heights, atmosphere) * circular_velocity(heights) / gravity(heights))[:, None]
    inv = 1.0 / rate
    x, y = inv[:-1], inv[1:]
    r = y / x
    close = jnp.abs(r - 1.0) < 1e-6
    log_mean = jnp.where(close, x * (1.0 + 0.5 * (r - 1.0)), x * (jnp.where(close, 2.0, r) - 1.0) / jnp.log(jnp.where(close, 2.0, r)))
    t = jnp.sum((heights[:-1] - heights[1:])[:, None] * log_mean, axis=0)
    return jnp.mean(t)


# ---------------------------------------------------------------------------- optimiser
class Bounds(eqx.Module):
    """Lower and upper `CubeSatDesign`s (same configuration); lo = hi fixes a variable."""

    lower: CubeSatDesign
    upper: CubeSatDesign

    def to_design(self, z: dict) -> CubeSatDesign:
        vals = {}
        for f in VARIABLES:
            lo, hi = getattr(self.lower, f), getattr(self.upper, f)
            vals[f] = lo + (hi - lo) * jax.nn.sigmoid(z[f])
        return self.lower.replace(**vals)

    def to_unbounded(self, design: CubeSatDesign) -> dict:
        z = {}
        for f in VARIABLES:
            lo, hi = getattr(self.lower, f), getattr(self.upper, f)
            span = jnp.where(hi > lo, hi - lo, 1.0)
            t = jnp.clip((getattr(design, f) - lo) / span, 1e-6, 1 - 1e-6)
            z[f] = jnp.where(hi > lo, jnp.log(t) - jnp.log1p(-t), 0.0)
        return z


@dataclasses.dataclass
class OptimisationResult:
    """Optimum design, objective, constraint values g_i (≤ 0 feasible), multipliers, history."""

    design: CubeSatDesign
    objective: float
    constraints: np.ndarray
    multipliers: np.ndarray
    history: list[dict]

    @property
    def feasible(self) -> bool:
        return bool(np.all(self.constraints <= 1e-6))


@eqx.filter_jit
def _inner_solve(objective, constraints, bounds, inner, z, lam, rho):
    """Up to ``inner`` optax L-BFGS steps on the PHR augmented Lagrangian (compiled once per problem:
    the callables are static, the multipliers and the penalty traced)."""
    solver = optax.lbfgs()

    def fun(z):
        d = bounds.to_design(z)
        shifted = jnp.maximum(0.0, constraints(d) + lam / rho)
        return objective(d) + 0.5 * rho * jnp.sum(shifted**2 - (lam / rho) ** 2)

    vg = optax.value_and_grad_from_state(fun)

    def step(carry):
        z, state, k, _ = carry
        value, grad = vg(z, state=state)
        updates, state = solver.update(grad, state, z, value=value, grad=grad, value_fn=fun)
        return optax.apply_updates(z, updates), state, k + 1, optax.tree_utils.tree_norm(grad)

    # Stop at ``inner`` steps or once the gradient norm in the logistic coordinates is < 1e-10.
    cond = lambda c: (c[2] < inner) & (c[3] > 1e-10)  # noqa: E731
    z, *_ = jax.lax.while_loop(cond, step, (z, solver.init(z), 0, jnp.asarray(jnp.inf)))
    d = bounds.to_design(z)
    return z, objective(d), constraints(d)


def optimise(
    objective: Callable[[CubeSatDesign], Array],
    constraints: Callable[[CubeSatDesign], Array],
    start: CubeSatDesign,
    bounds: Bounds,
    outer: int = 12,
    inner: int = 20,
    rho: float = 10.0,
    rho_growth: float = 3.0,
    tol: float = 1e-9,
) -> OptimisationResult:
    """Minimize ``objective(design)`` subject to ``constraints(design) ≤ 0`` (a vector), within bounds.

    Augmented Lagrangian (PHR) outer loop; each inner problem is solved by ``inner`` optax L-BFGS
    steps (zoom line search) in the logistic coordinates of `Bounds`. Scale the objective and the
    constraints to O(1). Stops when the multipliers and the design stop changing (``tol``).
    """
    # Strongly typed float64 carries, so the jitted inner solve compiles once.
    strong = lambda t: jax.tree.map(lambda v: jnp.array(v, dtype=jnp.float64), t)  # noqa: E731
    z = strong(bounds.to_unbounded(start))
    lam = jnp.zeros(jax.eval_shape(constraints, start).shape, jnp.float64)
    history = []
    for it in range(outer):
        z_new, f, g = _inner_solve(objective, constraints, bounds, inner, z, lam, jnp.array(rho, dtype=jnp.float64))
        z_new = strong(z_new)
        lam_new = strong(jnp.maximum(0.0, lam + rho * g))
        dz = max(float(jnp.max(jnp.abs(z_new[k] - z[k]))) for k in z)
        z = z_new
        history.append({"iteration": it, "objective": float(f), "max_constraint": float(jnp.max(g)), "rho": rho})
        done = float(jnp.max(jnp.abs(lam_new - lam))) < tol * max(1.0, float(jnp.max(lam_new))) and dz < 1e-6
        lam = lam_new
        if done and float(jnp.max(g)) <= 1e-8:
            break
        if float(jnp.max(g)) > 1e-8:
            rho *= rho_growth
    d = bounds.to_design(z)
    return OptimisationResult(d, float(f), np.asarray(g), np.asarray(lam), history)


def optimise_multistart(objective, constraints, starts: Sequence[CubeSatDesign], bounds: Bounds, **kwargs):
    """`optimise` from every start; returns (best feasible result, all results)."""
    results = [optimise(objective, constraints, s, bounds, **kwargs) for s in starts]
    feasible = [r for r in results if r.feasible] or results
    return min(feasible, key=lambda r: r.objective), results


def confirm(design: CubeSatDesign, req: Requirement, key: PRNGKeyArray, n: int = 100_000, model=None,
            n_full: int = 1_000) -> dict:
    """Independent check of an optimum on fresh samples: P̂ = P(α_max ≤ α*), its standard error
    ``p_se``, E[β̄] (m²/kg) and ``beta_se``.

    ``model=None``: plain Monte Carlo of the closed form on n samples, indicator counts (no
    conditioning, no smoothing). ``model=full_model.FullModel(...)``: the same quantities under
    the full model (flow turning with the orbit, gravity gradient, over its horizon) by the
    multi-fidelity estimate `multifidelity.separation_estimates` — the closed form on the n
    samples as the control variate of the full model on the first ``n_full`` of them (difference
    estimator, exactly unbiased) — with its ``correlation`` and ``variance_reduction`` (for P);
    at the separation altitude only (``req.H_star`` None or H)."""
    if model is not None:
        from . import multifidelity

        if req.H_star is not None and req.H_star != req.H:
            raise ValueError(f"confirm: the full model runs at the separation altitude H = {req.H} m, "
                             f"got a requirement at H_star = {req.H_star} m")
        est = multifidelity.separation_estimates(design.satellite(), req.sampler, key, N=n, n=n_full, H=req.H,
                                                 atmosphere=req.atmosphere, model=model, alpha_star=req.alpha_star,
                                                 percentiles=())
        p = est.probability[req.alpha_star]
        return {"p": p.value, "p_se": p.se, "beta": est.beta_bar.value, "beta_se": est.beta_bar.se, "n": n,
                "n_full": n_full, "correlation": p.correlation, "variance_reduction": p.variance_reduction,
                "estimator": "multi-fidelity (difference, λ = 1)", "model": model.describe()}
    out = probability.plain_monte_carlo(design.satellite(), req.sampler, key, n, req.alpha_star, req.H, req.atmosphere,
                                        H_star=req.H_star, coupling=req.coupling)
    out.pop("alpha_max")
    return out


# --------------------------------------------------------------------------- sensitivity
SENSITIVITY_MODES = ("reverse", "forward")
"""The differentiation modes of `sensitivities`."""


def sensitivities(
    quantities: Callable[[CubeSatDesign, object], dict[str, Array]],
    design: CubeSatDesign,
    rates,
    mode: str = "reverse",
) -> dict[str, dict[str, float]]:
    """∂q/∂x for every output q of ``quantities(design, rates)`` and every design variable x and
    rate parameter (plus ``sigma_scale``: a common factor on all rate parameters, at 1).

    Returns {output: {"value": q, variable: ∂q/∂x, …, rate field: ∂q/∂(field), …,
    "sigma_scale": ∂q/∂s}} in SI units: q in its own unit, ∂q/∂x in q's unit per unit of x (per m
    for ``cm_x`` and ``feather_length``, per CubeSat unit for ``deployed_units``, per rad for
    ``feather_cant``, per unit factor for ``jx_scale``, ``jn_scale`` and ``sigma_scale``, per
    rad/s for the rate σ's). Both modes give the same table (to rounding).

    ``mode``:
        ``"reverse"`` (default): one forward pass and one pullback per output (a `lax.map` over
            the output basis); the cost grows with the number of outputs.
        ``"forward"``: one Jacobian-vector product (forward pass with tangents) per input, in a
            `lax.map` over the input basis (the 6 design variables, the rate fields and
            ``sigma_scale``: ~10 in all); the cost grows with the number of inputs, not outputs.
    Pick ``"forward"`` when the inputs are few next to the outputs, and for outputs through the
    descent path (quantities at a lower altitude H*, e.g. ``probability(..., H_star=...)``):
    through the descent, reverse mode compiles ~2.5× more slowly than forward (e.g. 145 s vs 68 s
    for one descent probability on 256 draws, 2 CPU cores) and runs about as fast once compiled.
    """
    if mode not in SENSITIVITY_MODES:
        raise ValueError(f"mode must be one of {SENSITIVITY_MODES}, got {mode!r}")
    jacobian = _value_and_jacobian if mode == "reverse" else _value_and_jacobian_forward
    values, jac, names = jacobian(quantities, design, rates)
    index = jax.tree.unflatten(jax.tree.structure(values), range(len(jax.tree.leaves(values))))
    out = {}
    for name in names:  # the order of ``quantities``' dict (JAX's pytrees sort the keys)
        jd, jr, js = jax.tree.map(lambda x: x[index[name]], jac)
        row = {"value": float(values[name])}
        row.update({f: float(getattr(jd, f)) for f in VARIABLES})
        for f in dataclasses.fields(rates):
            row[f.name] = float(getattr(jr, f.name))
        row["sigma_scale"] = float(js)
        out[name] = row
    return out


def _scaled(quantities, names):
    """``quantities`` as a function of (design, rates, σ scale); records the output names."""

    def with_scale(design, rates, s):
        out = quantities(design, jax.tree.map(lambda v: v * s, rates))
        names[:] = list(out)
        return out

    return with_scale


@eqx.filter_jit
def _value_and_jacobian(quantities, design, rates):
    """The outputs of ``quantities`` and their gradients w.r.t. (design, rates, σ scale), stacked
    on a leading output axis: one forward pass and one pullback per output, in a `lax.map` loop,
    so the backward graph is compiled once (not batched over outputs as `jax.jacrev` would)."""

    names = []
    values, pullback = jax.vjp(_scaled(quantities, names), design, rates, jnp.asarray(1.0))
    leaves, treedef = jax.tree.flatten(values)
    basis = jnp.eye(len(leaves), dtype=jnp.float64)
    rows = jax.lax.map(lambda e: pullback(jax.tree.unflatten(treedef, list(e))), basis)
    return values, rows, tuple(names)  # the names: a static output


@eqx.filter_jit
def _value_and_jacobian_forward(quantities, design, rates):
    """`_value_and_jacobian` in forward mode, same result structure: one `jax.jvp` per input, in
    a `lax.map` loop over the input basis, so the tangent program is compiled once (not unrolled
    per input); the values come from the same loop (compiling a separate primal pass, or a
    `jax.linearize`, doubles the compile time through the descent path). The inputs are the
    float leaves of (design, rates, σ scale) — the design's leaves are its `VARIABLES`, its
    configuration being static —, each scalar a basis direction; any other leaf is held fixed."""

    names = []
    f = _scaled(quantities, names)
    diff, fixed = eqx.partition((design, rates, jnp.asarray(1.0)), eqx.is_inexact_array)
    flat, unravel = jax.flatten_util.ravel_pytree(diff)

    def column(e):
        value, tangent = jax.jvp(lambda x: f(*eqx.combine(unravel(x), fixed)), (flat,), (e,))
        return value, jnp.stack(jax.tree.leaves(tangent))

    values, cols = jax.lax.map(column, jnp.eye(flat.size, dtype=flat.dtype))  # cols: (input, output)
    values = jax.tree.map(lambda v: v[0], values)  # the same at every step
    rows = jax.vmap(unravel)(cols.T)  # per output, a tangent shaped like (design, rates, scale)
    return values, rows, tuple(names)
