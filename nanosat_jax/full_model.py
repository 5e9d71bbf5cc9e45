"""The full model at separation: the rigid body on its orbit, integrated over a stated horizon.

The article's model (eq. 1 and its closed form) fixes the flow direction in inertial space and keeps
only the aerodynamic moment. On a circular orbit the flow turns with the orbital frame at the mean
motion n(H) and the gravity-gradient torque, ~3 n² (Jn − Jx)/Jn, competes with the aerodynamic one,
|a|. `rigid_body.RigidBodyModel` holds both; this module integrates it for batches of separation
states and reduces every trajectory to what the studies need:

- α_max, α_min: the extremes of the angle of attack over the horizon [0, t1], rad;
- β̄: the time average of β(α(t)) over the horizon, m²/kg (the full model has no period);
- the final state, and from it the osculating constants (R, G, E) of the article's model, the
  natural hand-over to the averaged descent once |a|/n² is large.

Integration. Each trajectory takes N equal steps of the 8th-order Dormand–Prince method (diffrax's
`Dopri8` tableau), with N chosen per trajectory so that a step turns the body by at most ``step``
radians at the largest rate its energy allows (ωx is conserved for an axisymmetric body; the
transverse rate can grow by the aerodynamic and gravity-gradient potential wells, 4|a| + 4n²(1 + |δ|)
in ω², and with δ ≠ 0 energy can move between the axes). `run` sorts a batch by step count and
integrates it in vectorized blocks of `LANES` trajectories of similar length (a block runs as many
steps as its longest member), split across the local devices. So a trajectory's numbers do not
depend on the other trajectories in its batch, their order, the block size or the device count,
bit for bit (a block has two lanes at least: `integrate` called on one unbatched trajectory
compiles to scalar code whose stage sums may round differently in the last bit; the initial states,
computed on the whole batch, round each product before its sum, as XLA:CPU's FMA contraction
follows the batch shape: `_xla_cpu.uncontracted`). Between steps
the extremes of cos α = e_Vx are found on the septic Hermite interpolant of (cos α, its first
three time derivatives) at both step ends: the derivatives come from the vector field and two
nested JVPs of it, with an interpolation error of order step⁸.

Chaos: near the separatrix (tumblers at large σ) the full model is chaotic over a 10-orbit horizon,
and α_max of such a trajectory changes by up to ~3e-3 rad with rounding alone; its distribution over
the draws is what is meaningful there, not the single trajectory.

Frames and ψ0 are the sampler's (`sampling`): rates relative to the orbital frame by default.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _checks, aero
from ._sharding import split_batch
from ._xla_cpu import uncontracted
from .ballistic import BallisticModel, ballistic_model
from .closed_form import Oscillation
from .orbit import orbital_rate
from .rigid_body import RigidBodyModel, jacobi_integral, moment_scale_of, osculating_state, relative_rates

if TYPE_CHECKING:
    from .atmosphere import Atmosphere
    from .geometry import Geometry
    from .sampling import SeparationStates
    from .satellite import Satellite

__all__ = [
    "FullModel",
    "Trajectory",
    "horizon",
    "handover",
    "integrate",
    "rate_bound",
    "run",
    "separation_outputs",
]

DEFAULT_STEP = 0.5
"""Radians turned per step at the bounding rate: ~13 steps per revolution. At this step α_max of a
10-orbit trajectory at 320 km (σ = 0.2°/s) is within ~1e-9 rad (99th percentile) of a
tolerance-1e-15 reference (benchmarks/bench_full_model.py), on the trajectories whose α_max is
determined at all (tumblers near the separatrix are chaotic over 10 orbits: rounding alone moves
their α_max); tests/test_full_model_accuracy.py holds α_max, α_min to 1e-7 rad and β̄ to 1e-9
(relative) against an rtol-1e-12 integration over 3000 s. The panel moment needs finer steps
(`FullModel.with_panels`).
"""

MAX_STEPS = 2**22
"""Step budget per trajectory: a guard against a runaway rate, reported as a non-finite result."""


class FullModel(eqx.Module):
    """Options of the full model (what is in it and how far it is integrated).

    Attributes:
        orbits: horizon, in orbital periods 2π/n(H) (> 0).
        orbit_rotation: the flow turns with the orbital frame at n(H) (False: fixed, as in the
            article).
        gravity_gradient: the gravity-gradient torque (needs ``orbit_rotation``).
        asymmetry: δ = (Jy − Jz)/(Jy + Jz) of the transverse inertias (|δ| < 1; the satellite's
            Jn is their mean).
        step: radians turned per integration step at the bounding rate (accuracy ~ step⁸).
        aerodynamics: the aerodynamic moment: "axisymmetric" — the satellite's m0 sin α (the
            article's roll-averaged moment); "panels" — the full body-axes moment c_M(e_V) of a
            panel geometry, ``moment`` (all three components and their φ-dependence: the roll
            moment of twisted feathers, the φ-dependent pitch and yaw of a body that is not
            axisymmetric). Build it with `with_panels` (its step: 0.1 rad). The satellite's m0,
            S and l still define a (`rigid_body.moment_scale_of`), and so the hand-over to the
            closed form. The swirl part of the moment does work, so ``jacobi_drift`` of
            `separation_outputs` is that work plus the integration error.
        moment: the `aero.MomentField` of "panels" (None for "axisymmetric"); a pytree of
            arrays, the only field that is not static.
    """

    orbits: float = eqx.field(static=True, default=10.0, converter=float)
    orbit_rotation: bool = eqx.field(static=True, default=True)
    gravity_gradient: bool = eqx.field(static=True, default=True)
    asymmetry: float = eqx.field(static=True, default=0.0, converter=float)
    step: float = eqx.field(static=True, default=DEFAULT_STEP, converter=float)
    aerodynamics: str = eqx.field(static=True, default="axisymmetric")
    moment: aero.MomentField | None = None

    def __check_init__(self):
        if not (math.isfinite(self.orbits) and 0 < self.orbits <= 1000):
            raise ValueError(f"FullModel.orbits must lie in (0, 1000] orbital periods, got {self.orbits}")
        if self.gravity_gradient and not self.orbit_rotation:
            raise ValueError("FullModel.gravity_gradient needs orbit_rotation=True (both come from the orbit)")
        if not (math.isfinite(self.asymmetry) and abs(self.asymmetry) < 1):
            raise ValueError(f"FullModel.asymmetry must lie in (−1, 1), got {self.asymmetry}")
        if not (math.isfinite(self.step) and 0 < self.step <= 0.5):
            raise ValueError(f"FullModel.step must lie in (0, 0.5] rad, got {self.step}")
        _checks.check_choice("FullModel.aerodynamics", self.aerodynamics, ("axisymmetric", "panels"))
        if (self.aerodynamics == "panels") != (self.moment is not None):
            raise ValueError(
                f"FullModel.moment must be an aero.MomentField exactly when aerodynamics='panels', got "
                f"aerodynamics={self.aerodynamics!r} and moment={type(self.moment).__name__}"
            )
        if self.moment is not None and not isinstance(self.moment, aero.MomentField):
            raise ValueError(f"FullModel.moment must be an aero.MomentField, got {type(self.moment).__name__}")

    @classmethod
    def article(cls, orbits: float = 10.0, **kwargs) -> "FullModel":
        """The article's model integrated directly: no flow rotation, no gravity gradient."""
        return cls(orbits=orbits, orbit_rotation=False, gravity_gradient=False, **kwargs)

    @classmethod
    def with_panels(
        cls, geometry: Geometry, flow: aero.FlowModel | None = None, degree: int = 12, **kwargs
    ) -> "FullModel":
        """The full model with the panel moment of ``geometry`` (`aero.panel_moment_field` of
        ``degree``, ``flow`` an `aero.FlowModel`, default inelastic with shadowing); the other
        options as the constructor's, ``step`` 0.1 rad unless given. Pair it with the satellite
        of the same geometry (`Satellite.from_geometry`).

        The field varies on the sphere on scales ~1/degree rad, finer than m0 sin α, and
        `rate_bound` knows only a: for the shuttlecock 3U (degree 12, 320 km, σ = 0.5°/s, two
        orbits) α_max moved by up to 0.3 rad between step 0.35 and 0.1, and by ≤ 7e-8 rad (90th
        percentile; 4e-6 at worst) between 0.1 and 0.05."""
        flow = aero.FlowModel() if flow is None else flow
        kwargs.setdefault("step", 0.1)
        return cls(aerodynamics="panels", moment=aero.panel_moment_field(geometry, flow, degree), **kwargs)

    def rigid_body(self, satellite: Satellite, H: Float[ArrayLike, ""], atmosphere: Atmosphere) -> RigidBodyModel:
        """The `RigidBodyModel` of ``satellite`` at altitude H (m) with these options."""
        return RigidBodyModel(
            a=satellite.restoring_coefficient(H, atmosphere),
            inertia_ratio=satellite.Jx / satellite.Jn,
            orbital_rate=orbital_rate(H) if self.orbit_rotation else 0.0,
            gravity_gradient=self.gravity_gradient,
            asymmetry=self.asymmetry,
            moment=self.moment,
            moment_scale=1.0 if self.moment is None else moment_scale_of(self.moment, satellite),
        )

    def describe(self) -> dict:
        # The axisymmetric record is unchanged, so earlier results keep their fingerprint.
        if self.moment is None:
            moment = {"aerodynamic_moment": "m0 sin α (roll-averaged)"}
        else:
            moment = {
                "aerodynamic_moment": "panels: c_M(e_V) of the panel model, Hodge fit on the sphere",
                "moment_fit": self.moment.describe(),
            }
        return {
            "orbits": self.orbits,
            "orbit_rotation": self.orbit_rotation,
            "gravity_gradient": self.gravity_gradient,
            "asymmetry": self.asymmetry,
            "step_rad": self.step,
            **moment,
            "integrator": "Dopri8, fixed step per trajectory, septic Hermite extremes",
        }


def horizon(H: Float[ArrayLike, "..."], orbits: float) -> Float[Array, "..."]:
    """The horizon t1 = orbits · 2π/n(H), s, at altitude H (m)."""
    return orbits * 2.0 * jnp.pi / orbital_rate(H)


class Trajectory(eqx.Module):
    """One integrated trajectory (or a batch of them), reduced.

    Attributes:
        alpha_max, alpha_min: extremes of the angle of attack over [0, t1], rad.
        beta_bar: time average of β(α(t)) over [0, t1], m²/kg.
        final: the state (ω, e_V, e_R) at t1 (absolute rates, body axes).
        steps: the number of integration steps taken.
    """

    alpha_max: Array
    alpha_min: Array
    beta_bar: Array
    final: tuple
    steps: Array


def rate_bound(model: RigidBodyModel, y0: tuple[Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"]]) -> Array:
    """An upper estimate of the body's rate relative to the orbital frame over the motion, rad/s.

    From the Jacobi integral: the relative kinetic energy can grow by at most the depth of the
    potential wells, 2|a| + 2n²(1 + |δ|) per Jn. For δ = 0 ωx is conserved and only the transverse
    rate grows; otherwise the energy may concentrate on the axis of least inertia.
    """
    omega, e_V, e_R = y0
    n = jnp.asarray(model.orbital_rate, dtype=jnp.float64)
    w = relative_rates(omega, e_V, e_R, n)
    J = model.inertia
    delta = jnp.abs(jnp.asarray(model.asymmetry, dtype=jnp.float64))
    # Products rounded before their sums (no FMA, `_xla_cpu.uncontracted`): the step count, an
    # integer of this bound, is the same in a block of any shape.
    w2, Jw2, well = uncontracted(w**2, J * w**2, 4.0 * n**2 * (1.0 + delta))
    gain = 4.0 * jnp.abs(model.a) + well
    axisymmetric = w2[0] + w2[1] + w2[2] + gain
    general = (jnp.sum(Jw2) + gain) / jnp.min(J)
    return jnp.sqrt(jnp.where(delta == 0, axisymmetric, general)) + n


def _step_count(model: RigidBodyModel, y0, t1, step: float) -> Array:
    """Steps of one trajectory over [0, t1] (s): ``step`` radians a step at `rate_bound`."""
    return jnp.clip(jnp.ceil(jnp.asarray(t1, jnp.float64) * rate_bound(model, y0) / step), 1, MAX_STEPS)


def _hermite_extremes(ends0, ends1, iters: int = 3):
    """(min, max) over [0, 1] of the septic Hermite interpolant of (p, p', p'', p''') at both ends.

    ``ends0``, ``ends1``: the value and its first three derivatives, in units of the interval.
    Only a sign change of the slope brackets an extremum (a step spans a fraction of a swing),
    so one search serves both: Newton from the secant root of the slope, kept inside the shrinking
    bracket by bisection. The bracket ends are accepted as Newton iterates: a converged iterate
    that lands on one must stay there, not be bisected away.
    """
    (c0, d0, s0, j0), (c1, d1, s1, j1) = ends0, ends1
    b = [c0, d0, 0.5 * s0, j0 / 6.0]
    A = c1 - (b[0] + b[1] + b[2] + b[3])
    B = d1 - (b[1] + 2.0 * b[2] + 3.0 * b[3])
    C = s1 - (2.0 * b[2] + 6.0 * b[3])
    D = j1 - 6.0 * b[3]
    b += [
        35.0 * A - 15.0 * B + 2.5 * C - D / 6.0,
        -84.0 * A + 39.0 * B - 7.0 * C + 0.5 * D,
        70.0 * A - 34.0 * B + 6.5 * C - 0.5 * D,
        -20.0 * A + 10.0 * B - 2.0 * C + D / 6.0,
    ]
    slope = [k * bk for k, bk in enumerate(b)][1:]
    curvature = [k * bk for k, bk in enumerate(slope)][1:]

    def horner(cs, t):
        r = cs[-1]
        for ck in cs[-2::-1]:
            r = ck + t * r
        return r

    has = d0 * d1 < 0
    is_min = d0 < 0
    sign = jnp.where(is_min, 1.0, -1.0)  # sign · slope < 0 left of the stationary point
    t = jnp.where(has, d0 / jnp.where(has, d0 - d1, 1.0), 0.5)
    lo, hi = jnp.zeros_like(t), jnp.ones_like(t)
    for _ in range(iters):
        g = horner(slope, t)
        left = sign * g < 0
        lo, hi = jnp.where(left, t, lo), jnp.where(left, hi, t)
        curv = horner(curvature, t)
        newton = t - g / jnp.where(curv == 0, 1.0, curv)
        inside = (newton >= lo) & (newton <= hi) & jnp.isfinite(newton)
        t = jnp.where(inside, newton, 0.5 * (lo + hi))
    p = horner(b, t)
    ends_lo, ends_hi = jnp.minimum(c0, c1), jnp.maximum(c0, c1)
    return jnp.where(has & is_min, jnp.minimum(ends_lo, p), ends_lo), jnp.where(has & ~is_min, jnp.maximum(ends_hi, p), ends_hi)


def _dopri8():
    """Dormand–Prince 8(7) (diffrax's tableau): the stage matrix A (s × s, zero on and above the
    diagonal) and the weights b, as NumPy arrays."""
    tab = diffrax.Dopri8().tableau
    s = len(tab.a_lower) + 1
    A = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        A[i + 1, : len(row)] = np.asarray(row)
    return A, np.asarray(tab.b_sol, dtype=float)


_A, _B = _dopri8()


def _rk_step(field, y, dt, k1):
    """One Dopri8 step on a tuple of scalars, given the first stage k1 = field(y).

    The stages are a scan (unrolled) over the rows of A with each component's stages in a
    buffer: writing a stage into the buffer makes XLA keep it, instead of re-deriving it inside
    every later stage's fused kernel (a fully unrolled sum compiled for minutes and recomputed
    the step many times over). The zeros of A above the diagonal multiply stages not yet written.
    """
    A, B = jnp.asarray(_A), jnp.asarray(_B)
    stages = tuple(jnp.zeros(A.shape[0], jnp.float64).at[0].set(k) for k in k1)

    def stage(stages, i):
        yi = tuple(yj + dt * jnp.sum(A[i] * kj) for yj, kj in zip(y, stages))
        return tuple(kj.at[i].set(f) for kj, f in zip(stages, field(yi))), None

    stages, _ = jax.lax.scan(stage, stages, jnp.arange(1, A.shape[0]), unroll=A.shape[0] - 1)
    return tuple(yj + dt * jnp.sum(B * kj) for yj, kj in zip(y, stages))


def integrate(
    model: RigidBodyModel,
    y0: tuple,
    t1: Float[ArrayLike, ""],
    beta: Callable[[tuple], Array],
    step: float = DEFAULT_STEP,
) -> Trajectory:
    """Integrate one trajectory of the full model over [0, t1] (s) and reduce it.

    Args:
        model: the `RigidBodyModel` (its fields scalars).
        y0: initial state (ω, e_V, e_R), shape (3,) each, absolute rates in rad/s, body axes.
        t1: horizon, s (> 0).
        beta: β as a function of the components (e_Vx, e_Vy, e_Vz) of the flow direction, m²/kg,
            for the time average β̄.
        step: radians per step at `rate_bound` (sets the number of steps).

    Returns:
        A `Trajectory`. Not reverse-differentiable (a data-dependent loop); forward mode works.
    """
    t1 = jnp.asarray(t1, dtype=jnp.float64)
    n_steps = _step_count(model, y0, t1, step)
    dt = t1 / n_steps

    def field(y):
        w, v, r = model.components(y[0:3], y[3:6], y[6:9])
        return (*w, *v, *r, beta(y[3:6]))

    def acceleration(y):
        return jax.jvp(field, (y,), (field(y),))[1]

    def ends(y):
        # The field at y (the next step's first stage) and cos α = e_Vx with its first three
        # time derivatives along the flow, scaled to the step: d^k/dt^k · dt^k.
        f = field(y)
        d2 = jax.jvp(field, (y,), (f,))[1]
        d3 = jax.jvp(acceleration, (y,), (f,))[1]
        return f, (y[3], f[3] * dt, d2[3] * dt**2, d3[3] * dt**3)

    y = tuple(jnp.asarray(x, dtype=jnp.float64) for v in y0 for x in v) + (jnp.zeros((), jnp.float64),)
    f, e = ends(y)

    def body(carry):
        k, y, f, e, lo, hi = carry
        y1 = _rk_step(field, y, dt, f)
        f1, e1 = ends(y1)
        step_lo, step_hi = _hermite_extremes(e, e1)
        return k + 1, y1, f1, e1, jnp.minimum(lo, step_lo), jnp.maximum(hi, step_hi)

    carry = (jnp.zeros((), jnp.float64), y, f, e, e[0], e[0])
    k, y, _, _, lo, hi = jax.lax.while_loop(lambda carry: carry[0] < n_steps, body, carry)
    return Trajectory(
        alpha_max=jnp.arccos(jnp.clip(lo, -1.0, 1.0)),
        alpha_min=jnp.arccos(jnp.clip(hi, -1.0, 1.0)),
        # A product with the reciprocal, not a division: with a batch of one t1 is a compile-time
        # constant and XLA rewrites x / c as x · (1/c), which rounds differently from x / t1: one
        # form for every batch keeps a trajectory's β̄ the same alone and in a batch.
        beta_bar=y[9] * (1.0 / t1),
        final=(jnp.stack(y[0:3]), jnp.stack(y[3:6]), jnp.stack(y[6:9])),
        steps=k,
    )


LANES = 64
"""Trajectories integrated side by side in one vectorized loop (`run`). A loop runs as many steps
as its longest member, so `run` fills each loop with trajectories of similar step counts. On
XLA:CPU 64 lanes run faster than 16, 32 or 128 (fewer lanes pay the loop's per-step overhead
more often, more lanes overflow the cache)."""


def _sorted_blocks(one, n_steps, xs, lanes: int):
    # On one device: sort by step count, cut into blocks of ``lanes``, one loop each, unsort.
    n = n_steps.shape[0]
    lanes = max(2, min(lanes, n))  # one lane compiles to scalar code, which rounds differently
    blocks = -(-n // lanes)
    order = jnp.argsort(n_steps, stable=True)
    take = jnp.concatenate([order, jnp.full(blocks * lanes - n, order[-1])])
    grouped = jax.tree.map(lambda x: x[take].reshape((blocks, lanes) + x.shape[1:]), xs)
    out = jax.lax.map(jax.vmap(one), grouped)
    rank = jnp.zeros(n, order.dtype).at[order].set(jnp.arange(n, dtype=order.dtype))
    return jax.tree.map(lambda x: x.reshape((blocks * lanes,) + x.shape[2:])[rank], out)


def _by_step_count(one, n_steps, xs, lanes: int):
    """``jax.vmap(one)`` over the leading axis of the pytree ``xs``, in loops of ``lanes``.

    The trajectories are sorted by ``n_steps`` and cut into consecutive blocks, one loop each
    (`jax.lax.map`), so a block's steps are close to its members'; the outputs are put back in
    the input order. The last block is filled up with copies of the longest trajectory (no
    extra steps), and a block has two lanes at least. With several local devices the batch is
    split across them first (`_sharding.split_batch`: a sharded loop would otherwise run
    replicated), each sorting its share. Each trajectory's numbers are its own: a lane never
    reads another lane, and every block compiles to the same vector code.
    """
    return split_batch(lambda b, _: _sorted_blocks(one, *b, lanes), (n_steps, xs))


def run(
    satellite: Satellite,
    states: SeparationStates,
    H: Float[ArrayLike, ""],
    atmosphere: Atmosphere,
    ballistic: BallisticModel | None = None,
    model: FullModel = FullModel(),
    lanes: int = LANES,
) -> tuple[Trajectory, RigidBodyModel, tuple[Float[Array, "n 3"], Float[Array, "n 3"], Float[Array, "n 3"]]]:
    """Integrate every separation state over the horizon: (`Trajectory` batch, `RigidBodyModel`, y0).

    ``atmosphere`` may give each sample its own density (a(H) of shape (n,)). ``lanes``: the
    trajectories of similar step counts integrated side by side (`LANES`); it sets the speed,
    not the numbers. ``ballistic``: the β model (`ballistic.BallisticModel`, β of the flow
    direction by its ``of_flow``) for β̄; None: the satellite's eq. (3) series.
    """
    _checks.check_count("run: lanes", lanes, 2)
    rb = model.rigid_body(satellite, H, atmosphere)
    y0 = states.rigid_body_state(rb.orbital_rate)
    t1 = horizon(H, model.orbits)
    beta = ballistic_model(satellite, ballistic, "run: ballistic").of_flow
    a = jnp.broadcast_to(rb.a, states.alpha0.shape)
    t1 = jnp.broadcast_to(t1, states.alpha0.shape)
    model_of = lambda a: eqx.tree_at(lambda m: m.a, rb, a)  # noqa: E731
    one = lambda x: integrate(model_of(x[1]), x[0], x[2], beta, model.step)  # noqa: E731
    n_steps = jax.vmap(lambda y, a, t1: _step_count(model_of(a), y, t1, model.step))(y0, a, t1)
    return _by_step_count(one, n_steps, (y0, a, t1), lanes), model_of(a), y0


def handover(rb: RigidBodyModel, final: tuple[Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"]]) -> Oscillation:
    """The article's oscillation osculating the full-model state ``final`` (rates relative to the
    orbital frame, a of ``rb``): the hand-over to the closed form and the averaged descent."""
    alpha, alpha_dot, omega_perp, R = osculating_state(rb, final)
    return Oscillation.from_initial_state(alpha, alpha_dot, omega_perp, R, rb.a)


def separation_outputs(
    satellite: Satellite,
    states: SeparationStates,
    H: Float[ArrayLike, ""],
    atmosphere: Atmosphere,
    ballistic: BallisticModel | None = None,
    model: FullModel = FullModel(),
) -> dict:
    """Per-sample α_max, α_min (rad), β̄ (m²/kg) over the horizon, and the hand-over to the closed form.

    Args:
        satellite: a `Satellite`. states: `SeparationStates` (with ψ0). H: altitude, m.
        atmosphere: density model. ballistic: the β(α) model (`ballistic.BallisticModel`, e.g.
            ``ExactBallistic(fn)``) or None for eq. (3)'s cos-series. model: the `FullModel` options.

    Returns:
        ``alpha_max``, ``alpha_min``, ``beta_bar`` over the horizon; ``osculating_alpha_max``, the
        closed-form α_max of the osculating (R, G, E) at the end of the horizon (`handover`);
        ``R``, ``G`` (rad/s) and ``E`` (s⁻²) of that state; ``stabilized``: the osculating
        oscillation stays below 180°; ``converged``: its roots (`Oscillation.converged`);
        ``jacobi_drift``, the change of the Jacobi integral over the horizon relative to
        |a| + ω·Jω (an accuracy check); ``steps``.
    """
    _checks.require_x64("full_model.separation_outputs")
    _checks.check_float64("full_model.separation_outputs: inputs", (satellite, states))
    traj, rb, y0 = run(satellite, states, H, atmosphere, ballistic, model)
    alpha, alpha_dot, omega_perp, R = osculating_state(rb, traj.final)
    osc = Oscillation.from_initial_state(alpha, alpha_dot, omega_perp, R, rb.a)  # `handover`, state kept
    C0, C1 = jacobi_integral(rb, y0), jacobi_integral(rb, traj.final)
    scale = jnp.abs(rb.a) + jnp.sum(rb.inertia * y0[0] ** 2, -1)
    return {
        "alpha_max": traj.alpha_max,
        "alpha_min": traj.alpha_min,
        "beta_bar": traj.beta_bar,
        "osculating_alpha_max": osc.alpha_max,
        "R": R,
        "G": osc.G,
        "E": 0.5 * (alpha_dot**2 + omega_perp**2 + R**2) + rb.a * jnp.cos(alpha),
        "stabilized": osc.stabilized,
        "converged": osc.converged,
        "jacobi_drift": (C1 - C0) / scale,
        "steps": traj.steps,
    }
