"""Gradient-based design of an aerodynamically stabilized CubeSat.

A requirement "α_max ≤ α* at H* with probability ≥ p* for these separation rates" is met at least
cost (drag, stabilizer mass or restoring-torque margin) by the augmented-Lagrangian optimiser of
`nanosat_jax.optimise` (L-BFGS inner solves), on the differentiable estimators of
`nanosat_jax.probability`; this module holds the design objects, the quantities and `confirm`.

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
a few path evaluations per estimate. `expected_beta_of` follows the same H* (each draw carried down
the descent, `probability.descent_oscillations`), as does `probability.quantile(...,
H_star=req.H_star)` for the α_max percentiles. `optimise.sensitivities` takes any ``quantities``
callable, so its outputs are at whatever altitude that callable evaluates them; through the
descent path its default reverse mode compiles more slowly than ``mode="forward"`` and runs
several times faster once compiled.

**Bounds and constraints.** Each variable lives in [lower, upper] through x = lo + (hi − lo)
σ(z) (σ the logistic function; lo = hi fixes a variable). Inequality constraints g_i(x) ≤ 0 enter
the Powell–Hestenes–Rockafellar augmented Lagrangian; the probability constraint is written
g = ln L* − ln L(P), L(P) = ln(1/(1 − P)), which is linear in ln|a| in the planar Rayleigh limit.

**Under the full model.** `full_model_probability` is P(α_max ≤ α*) with the flow turning with
the orbit and the gravity gradient (`full_model`), by multi-fidelity: the closed form on N draws
plus the full model's smoothed correction on n ≪ N of them (`multifidelity.smoothed_probability`,
logistic kernel of bandwidth 1° by default). It is forward-differentiable only: optimise it with
``optimise.optimise(..., grad_mode="forward")`` and re-check the optimum with
``confirm(..., model=FullModel(...))``.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from . import _checks, aero, descent, geometry, multifidelity, probability
from .atmosphere import Atmosphere
from .closed_form import Oscillation
from .full_model import FullModel
from .orbit import circular_velocity, dynamic_pressure, gravity
from .probability import RateNoise
from .sampling import AbstractRates, SeparationSampler
from .satellite import Satellite

__all__ = [
    "CM_TOLERANCE",
    "VARIABLES",
    "Bounds",
    "CubeSatDesign",
    "Requirement",
    "confirm",
    "expected_beta_of",
    "full_model_probability",
    "planar_lifetime",
    "planar_sigma",
    "probability_constraint",
    "probability_of",
    "restoring_magnitude",
]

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
    a density model (an `atmosphere.Atmosphere`). ``H_star`` (m, ≤ H): the altitude the
    requirement holds at, reached by the adiabatic descent (``coupling`` "drag" or "article", see
    `descent`); None means H* = H, which is conservative (the descent only lowers α_max).
    """

    alpha_star: float = eqx.field(static=True, converter=float)
    p_star: float = eqx.field(static=True, converter=float)
    H: float = eqx.field(static=True, converter=float)
    sampler: SeparationSampler
    atmosphere: Atmosphere
    H_star: float | None = eqx.field(static=True, default=None)
    coupling: str = eqx.field(static=True, default="drag")

    def __check_init__(self):
        _checks.check_real("Requirement.alpha_star", self.alpha_star, 0.0, np.pi, lo_open=True, hi_open=True, unit="rad")
        _checks.check_real("Requirement.p_star", self.p_star, 0.0, 1.0, lo_open=True, hi_open=True)
        _checks.check_descent_altitudes("Requirement.", self.H, self.H_star)
        _checks.check_choice("Requirement.coupling", self.coupling, ("drag", "article"))

    @property
    def rates(self) -> AbstractRates:
        """The rate law of ``sampler`` (rates in rad/s)."""
        return self.sampler.rates


# ---------------------------------------------------------------------------- quantities
def probability_of(design: CubeSatDesign, req: Requirement, draws: RateNoise | None, path: str = "mc", rates: AbstractRates | None = None) -> Float[Array, ""]:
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
            alpha_star = descent.alpha_max_eq8(alpha_star, a_star, a, variant="exact")  # up the descent
        return probability.planar_probability(alpha_star, a, planar_sigma(rates), req.sampler.alpha0)
    return probability.stabilization_probability(sat, draws, rates, req.alpha_star, req.H, req.atmosphere, H_star=req.H_star,
                                   coupling=req.coupling)[0]


def planar_sigma(rates: AbstractRates) -> Float[Array, ""]:
    """σ of the transverse rate components (Rayleigh law, or normal with σy = σz), rad/s: the law's
    `AbstractRates.transverse_sigma` (``TypeError`` for other laws, ``ValueError`` for a normal
    law with concrete σy ≠ σz)."""
    if not isinstance(rates, AbstractRates):
        raise TypeError(f"the planar path needs normal or Rayleigh transverse rates, got {type(rates).__name__}")
    return rates.transverse_sigma()


def restoring_magnitude(design: CubeSatDesign, req: Requirement) -> Float[Array, ""]:
    """|a(H)| = |m0| q S l / Jn, s⁻²."""
    return -design.satellite().restoring_coefficient(req.H, req.atmosphere)


def expected_beta_of(design: CubeSatDesign, req: Requirement, draws: RateNoise, rates: AbstractRates | None = None) -> Float[Array, ""]:
    """E[β̄] (m²/kg) at the requirement's H* (H if none), pathwise Monte Carlo on ``draws``
    (through the descent with ``req.coupling`` where H* < H: `probability.expected_beta`)."""
    rates = req.rates if rates is None else rates
    return probability.expected_beta(design.satellite(), draws, rates, req.H, req.atmosphere, H_star=req.H_star,
                                     coupling=req.coupling)[0]


def probability_constraint(p: Float[ArrayLike, ""], p_star: Float[ArrayLike, ""]) -> Float[Array, ""]:
    """g = ln L(p*) − ln L(P) ≤ 0 with L(P) = ln(1/(1 − P)) (well scaled across decades of P)."""
    L = lambda q: jnp.log(jnp.maximum(-jnp.log1p(-jnp.clip(q, 0.0, 1.0 - 1e-16)), 1e-300))  # noqa: E731
    return L(p_star) - L(p)


def planar_lifetime(sat: Satellite, draws: RateNoise, rates: AbstractRates, atmosphere: Atmosphere, H0: float, H_end: float,
                    n_heights: int = 24) -> Float[Array, ""]:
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
    al = descent.alpha_max_eq8(osc0.alpha_max[None, :], osc0.a[None, :], a, variant="exact")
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


# ---------------------------------------------------------------------------- bounds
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

    def free(self) -> tuple[str, ...]:
        """The variables these bounds leave free (upper > lower), in `VARIABLES` order."""
        return tuple(f for f in VARIABLES if bool(getattr(self.upper, f) > getattr(self.lower, f)))


def confirm(design: CubeSatDesign, req: Requirement, key: PRNGKeyArray, *, n: int = 100_000,
            model: FullModel | None = None, n_full: int = 1_000) -> dict:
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


# ------------------------------------------------------------------- under the full model
def full_model_probability(
    design: CubeSatDesign,
    req: Requirement,
    draws: RateNoise,
    psi0: Float[ArrayLike, " N"],
    *,
    n: int,
    model: FullModel = FullModel(),
    bandwidth: float = multifidelity.DEFAULT_BANDWIDTH,
    rates: AbstractRates | None = None,
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """P(α_max ≤ α*) under the full model, multi-fidelity and differentiable: (P̂_h, its SE).

    The closed form's conditional P (`probability.probability_samples`) on all N ``draws``, plus
    the full model's correction on the first ``n`` ≪ N of the same draws through a logistic
    kernel of bandwidth h = ``bandwidth`` (rad; default 1° = 0.01745 rad),
    `multifidelity.smoothed_probability`:

        P̂_h = mean_N(p_i) + mean_n(σ((α* − α_max,f)/h) − σ((α* − α_max,c)/h)).

    The kernel makes the correction differentiable; it biases P̂_h by (π²h²/6)(f_f′ − f_c′)(α*)
    (f the two models' α_max densities, 1/rad): ~5·10⁻⁴ (f_f′ − f_c′) at h = 1°, below the
    sampling error of a few hundred full-model draws. A smaller h lowers that bias and raises
    the variance of the gradient (∝ 1/(n h)).

    The full model (``model``: flow turning with the orbit, gravity gradient, over its horizon)
    is forward-differentiable only, so optimise with ``grad_mode="forward"``
    (`optimise.optimise`), e.g. the constraint ``probability_constraint(full_model_probability(d,
    req, draws, psi0, n=n)[0], req.p_star)``. The draws must stay fixed over the optimisation
    (common random numbers): ``draws = probability.RateNoise.draw(req.sampler, key, N)`` and
    ``psi0 = req.sampler.sample(key, N).psi0`` (the zenith azimuths, rad, of the same draws).
    At the separation altitude ``req.H`` only (``req.H_star`` None or H); ``rates`` defaults to
    the requirement's. Cross-check an optimum with ``confirm(design, req, key,
    model=model)`` on fresh draws.
    """
    if req.H_star is not None and req.H_star != req.H:
        raise ValueError(f"full_model_probability: the full model runs at the separation altitude H = {req.H} m, "
                         f"got a requirement at H_star = {req.H_star} m")
    if not isinstance(model, FullModel):
        raise ValueError(f"model must be a full_model.FullModel, got {type(model).__name__}")
    rates = req.rates if rates is None else rates
    return multifidelity.smoothed_probability(design.satellite(), draws, psi0, rates, req.alpha_star, req.H,
                                              req.atmosphere, n=n, model=model, bandwidth=bandwidth)
