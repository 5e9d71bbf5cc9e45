"""Direct integration of eq. (1), eqs. (1)+(2) and the rigid-body model: jit-compiled and vmapped.

Each ``simulate_*`` function broadcasts its array arguments to one batch shape, integrates every
element with diffrax (adaptive Dormand–Prince 8(7) by default, or a fixed step ``dt``) and keeps only
what ``save`` asks for, so memory stays bounded however long the run:

- `SaveFinal()`: the state at t1;
- `SaveSeries(ts)`: the state at the given times;
- `SaveExtremes(num)`: the running minimum and maximum of α over ``num`` equally spaced samples
  (integrated in windows of `SaveExtremes.window` samples, so memory does not grow with ``num``),
  each refined by the extremum of the 4th-order Taylor polynomial about the sample (derivatives
  along the vector field by nested JVPs): with s samples per oscillation the error falls like
  (π/s)⁵ (≲ 1e-9 relative at s = 100 in the tests); plus the final state.
"""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _checks
from .atmosphere import Atmosphere
from .motion import angular_acceleration, motion_constants, initial_rates
from .orbit import circular_velocity, dynamic_pressure, gravity
from .rigid_body import RigidBodyModel, angle_of_attack
from .satellite import Satellite

__all__ = [
    "descent_vector_field",
    "Extremes",
    "SaveExtremes",
    "SaveFinal",
    "SaveSeries",
    "simulate_angle_of_attack",
    "simulate_descent",
    "simulate_rigid_body",
    "simulate_separation",
]


class SaveFinal(eqx.Module):
    """Keep only the state at t1."""


class SaveSeries(eqx.Module):
    """Keep the state at times ``ts`` (s, increasing, within [0, t1])."""

    ts: Float[ArrayLike, " n"]


class SaveExtremes(eqx.Module):
    """Keep min/max of α over ``num`` equally spaced samples on [0, t1], and the final state."""

    num: int = eqx.field(static=True, default=4096)
    window: int = eqx.field(static=True, default=64)


class Extremes(eqx.Module):
    """Result of `SaveExtremes`: α extremes (rad) and the final state."""

    alpha_min: Array
    alpha_max: Array
    final: object


def _solver_kwargs(rtol, atol, dt):
    if dt is None:
        return dict(dt0=None, stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol))
    return dict(dt0=dt, stepsize_controller=diffrax.ConstantStepSize())


def _solve(vector_field, y0, t1, args, observable, save, rtol, atol, dt, max_steps):
    """Integrate one trajectory from t = 0 to t1 and reduce it as ``save`` says."""
    term = diffrax.ODETerm(vector_field)
    solver = diffrax.Dopri8()
    kwargs = _solver_kwargs(rtol, atol, dt)
    t1 = jnp.asarray(t1, dtype=jnp.float64)

    if isinstance(save, SaveFinal):
        sol = diffrax.diffeqsolve(term, solver, 0.0, t1, y0=y0, args=args, max_steps=max_steps, **kwargs)
        return jax.tree.map(lambda x: x[-1], sol.ys)
    if isinstance(save, SaveSeries):
        ts = jnp.asarray(save.ts, dtype=jnp.float64)
        sol = diffrax.diffeqsolve(
            term, solver, 0.0, ts[-1], y0=y0, args=args, max_steps=max_steps,
            saveat=diffrax.SaveAt(ts=ts), **kwargs,
        )
        return sol.ys
    if isinstance(save, SaveExtremes):
        return _solve_extremes(term, solver, kwargs, vector_field, y0, t1, args, observable, save, max_steps)
    raise TypeError(f"unknown save mode {save!r}")


def _refined(vector_field, observable, t, y, args, half_spacing, order=4):
    """Extremum of the Taylor polynomial of the observable about a sample (order ``order``).

    Derivatives along the flow come from nested JVPs of the vector field; two Newton steps on the
    polynomial's derivative find the stationary point. The raw sample is kept when the stationary
    point leaves the sample's cell (|τ| > half_spacing), i.e. away from a local extremum.
    """
    derivatives = [lambda t, y: observable(y)]
    for _ in range(order):
        derivatives.append(
            lambda t, y, d=derivatives[-1]: jax.jvp(d, (t, y), (jnp.ones_like(t), vector_field(t, y, args)))[1]
        )
    d = [fn(t, y) for fn in derivatives]
    poly = lambda tau: sum(d[k] * tau**k / math.factorial(k) for k in range(order + 1))
    slope = jax.grad(poly)
    curvature = jax.grad(slope)
    tau = jnp.zeros_like(t)
    for _ in range(3):
        c = curvature(tau)
        tau = tau - slope(tau) / jnp.where(c == 0, 1.0, c)
    ok = jnp.isfinite(tau) & (jnp.abs(tau) <= half_spacing)
    return jnp.where(ok, poly(jnp.where(ok, tau, 0.0)), d[0])


def _solve_extremes(term, solver, kwargs, vector_field, y0, t1, args, observable, save, max_steps):
    n_windows = max(1, math.ceil(save.num / save.window))
    width = t1 / n_windows
    spacing = width / save.window
    offsets = spacing * jnp.arange(1, save.window + 1)
    refine = jax.vmap(lambda t, y: _refined(vector_field, observable, t, y, args, 0.5 * spacing))
    a0 = observable(y0)

    def window(carry, j):
        y, lo, hi = carry
        t_start = j * width
        ts = t_start + offsets
        sol = diffrax.diffeqsolve(
            term, solver, t_start, t_start + width, y0=y, args=args, max_steps=max_steps,
            saveat=diffrax.SaveAt(ts=ts), **kwargs,
        )
        raw = jax.vmap(observable)(sol.ys)
        fine = refine(ts, sol.ys)
        lo = jnp.minimum(lo, jnp.minimum(jnp.min(raw), jnp.min(fine)))
        hi = jnp.maximum(hi, jnp.maximum(jnp.max(raw), jnp.max(fine)))
        return (jax.tree.map(lambda x: x[-1], sol.ys), lo, hi), None

    (final, lo, hi), _ = jax.lax.scan(window, (y0, a0, a0), jnp.arange(n_windows))
    return Extremes(alpha_min=lo, alpha_max=hi, final=final)


def _batch_shape(*arrays):
    return jnp.broadcast_shapes(*(jnp.shape(x) for x in arrays))


def _vmap_flat(fn, batch_shape, batched):
    """Apply ``fn`` to every element of the broadcast batch of arrays ``batched``."""
    size = math.prod(batch_shape)
    flat = [jnp.broadcast_to(jnp.asarray(x, dtype=jnp.float64), batch_shape + jnp.shape(x)[len(batch_shape):]).reshape((size,) + jnp.shape(x)[len(batch_shape):]) for x in batched]
    out = jax.vmap(fn)(*flat)
    return jax.tree.map(lambda x: x.reshape(batch_shape + x.shape[1:]), out)


def _aoa_vector_field(t, y, args):
    alpha, alpha_dot = y
    R, G, a = args
    return alpha_dot, angular_acceleration(alpha, R, G, a)


def _signed_angle(y):
    return jnp.abs(y[0])


def simulate_angle_of_attack(
    R: Float[ArrayLike, "..."],
    G: Float[ArrayLike, "..."],
    a: Float[ArrayLike, "..."],
    alpha0: Float[ArrayLike, "..."],
    alpha_dot0: Float[ArrayLike, "..."],
    t1: float,
    *,
    save: SaveFinal | SaveSeries | SaveExtremes = SaveFinal(),
    rtol: float = 1e-10,
    atol: float = 1e-12,
    dt: float | None = None,
    max_steps: int = 100_000,
) -> tuple[Array, Array] | Extremes:
    """Integrate eq. (1) for a batch of trajectories.

    Args:
        R, G: constants of the motion, rad/s. a: aerodynamic coefficient, s⁻² (a < 0 stable).
        alpha0, alpha_dot0: initial α (rad) and α̇ (rad/s). All five broadcast to one batch shape.
        t1: final time, s. save: `SaveFinal`, `SaveSeries` or `SaveExtremes`.
        rtol, atol: adaptive-step tolerances (ignored when ``dt`` is given: fixed step, s).
        max_steps: step budget per solve (per window with `SaveExtremes`).

    Returns:
        The state (α, α̇) as saved, with the batch shape leading; α is a signed planar angle when
        the motion passes through α = 0 (G = R), so the angle of attack is |α|.
    """
    _guard("simulate_angle_of_attack", (R, G, a, alpha0, alpha_dot0))
    options = _solver_options("simulate_angle_of_attack", rtol, atol, dt, max_steps)
    return _aoa_batch(*_arrays(R, G, a, alpha0, alpha_dot0, t1), save, *options)


def _guard(where, inputs):
    # float64 on, and no float32 array made before it was: the physics needs 15 digits.
    _checks.require_x64(where)
    _checks.check_float64(f"{where}: inputs", inputs)


def _arrays(*xs):
    # A Python float would be static under filter_jit: one compilation per value (initial state,
    # final time, tolerances, step). As float64 arrays every value shares one program.
    return tuple(None if x is None else jnp.asarray(x, dtype=jnp.float64) for x in xs)


def _float_leaves(tree):
    """``tree`` with its Python-float leaves as float64 arrays (static under filter_jit otherwise)."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if isinstance(x, float) else x, tree)


def _solver_options(where, rtol, atol, dt, max_steps):
    """(rtol, atol, dt) as float64 arrays (dt may be None) and max_steps, checked where concrete."""
    for name, v, lo_open in (("rtol", rtol, True), ("atol", atol, False), ("dt", dt, True)):
        if v is not None and _checks.is_concrete(v):
            _checks.check_real(f"{where}: {name}", v, 0.0, lo_open=lo_open, unit="s" if name == "dt" else "")
    return (*_arrays(rtol, atol, dt), _checks.check_count(f"{where}: max_steps", max_steps))


@eqx.filter_jit
def _aoa_batch(R, G, a, alpha0, alpha_dot0, t1, save, rtol, atol, dt, max_steps):
    shape = _batch_shape(R, G, a, alpha0, alpha_dot0)

    def one(R, G, a, alpha0, alpha_dot0):
        return _solve(_aoa_vector_field, (alpha0, alpha_dot0), t1, (R, G, a), _signed_angle, save, rtol, atol, dt, max_steps)

    return _vmap_flat(one, shape, (R, G, a, alpha0, alpha_dot0))


def simulate_separation(
    satellite: Satellite,
    omega: Float[ArrayLike, "... 3"],
    alpha0: Float[ArrayLike, "..."],
    phi0: Float[ArrayLike, "..."],
    H: float,
    t1: float,
    atmosphere: Atmosphere | None = None,
    *,
    save: SaveFinal | SaveSeries | SaveExtremes = SaveExtremes(),
    **solver_options,
) -> tuple[Array, Array] | Extremes:
    """Integrate eq. (1) from separation states: rates ω (rad/s, (..., 3)), α0, φ0 (rad) at H (m).

    The batch entry point: computes (R, G, a, E) by `motion_constants` and calls
    `simulate_angle_of_attack` (``solver_options`` go there). Returns what ``save`` keeps.
    """
    _guard("simulate_separation", (omega, alpha0, phi0, satellite))
    R, G, a, _ = motion_constants(omega, alpha0, phi0, satellite, H, atmosphere)
    alpha_dot0, _ = initial_rates(omega, phi0)
    return simulate_angle_of_attack(R, G, a, alpha0, alpha_dot0, t1, save=save, **solver_options)


def simulate_rigid_body(
    model: RigidBodyModel,
    omega0: Float[ArrayLike, "... 3"],
    e_V0: Float[ArrayLike, "... 3"],
    e_R0: Float[ArrayLike, "... 3"],
    t1: float,
    *,
    save: SaveFinal | SaveSeries | SaveExtremes = SaveFinal(),
    rtol: float = 1e-10,
    atol: float = 1e-12,
    dt: float | None = None,
    max_steps: int = 100_000,
) -> tuple[Array, Array, Array] | Extremes:
    """Integrate the rigid-body reference model for a batch of initial states (ω, e_V, e_R).

    ``model``'s array fields may carry the same batch shape (or broadcast). Returns the state tuple
    (ω, e_V, e_R) as saved (`SaveExtremes` tracks α = angle between x and e_V).
    """
    _guard("simulate_rigid_body", (model, omega0, e_V0, e_R0))
    options = _solver_options("simulate_rigid_body", rtol, atol, dt, max_steps)
    return _rigid_batch(_float_leaves(model), *_arrays(omega0, e_V0, e_R0, t1), save, *options)


@eqx.filter_jit
def _rigid_batch(model, omega0, e_V0, e_R0, t1, save, rtol, atol, dt, max_steps):
    params = (model.a, model.inertia_ratio, model.orbital_rate, model.asymmetry, model.moment_scale)
    shape = _batch_shape(omega0[..., 0], e_V0[..., 0], e_R0[..., 0], *params)

    def one(omega0, e_V0, e_R0, a, inertia_ratio, orbital_rate, asymmetry, moment_scale):
        m = RigidBodyModel(a, inertia_ratio, orbital_rate, model.gravity_gradient, asymmetry, model.moment, moment_scale)
        return _solve(m.vector_field, (omega0, e_V0, e_R0), t1, None, lambda y: angle_of_attack(y[1]), save, rtol, atol, dt, max_steps)

    return _vmap_flat(one, shape, (omega0, e_V0, e_R0, *params))


def descent_vector_field(
    t: Float[ArrayLike, ""],
    y: tuple[Float[ArrayLike, "..."], Float[ArrayLike, "..."], Float[ArrayLike, "..."]],
    args: tuple[Float[ArrayLike, "..."], Float[ArrayLike, "..."], Satellite, Atmosphere],
) -> tuple[Float[ArrayLike, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Right-hand side of eqs. (1) + (2), the vector field that `simulate_descent` integrates.

    ``y = (α, α̇, H)`` (rad, rad/s, m), ``args = (R, G, satellite, atmosphere)`` (R, G in rad/s,
    constant); ``t`` (s) is unused (autonomous). Returns ``(α̇, α̈, Ḣ)`` (rad/s, rad/s², m/s) with
    α̈ = a(H) sin α − (G − R cos α)(R − G cos α)/sin³α and Ḣ = −2 β(α) q(H) V(H) / g(H). The
    signature is diffrax's, so ``diffrax.ODETerm(descent_vector_field)`` integrates the descent
    with a solver, events or saving of one's own.
    """
    alpha, alpha_dot, H = y
    R, G, satellite, atmosphere = args
    a = satellite.restoring_coefficient(H, atmosphere)
    H_dot = -2.0 * satellite.ballistic_coefficient(alpha) * dynamic_pressure(H, atmosphere) * circular_velocity(H) / gravity(H)
    return alpha_dot, angular_acceleration(alpha, R, G, a), H_dot


def simulate_descent(
    satellite: Satellite,
    atmosphere: Atmosphere,
    R: Float[ArrayLike, "..."],
    G: Float[ArrayLike, "..."],
    alpha0: Float[ArrayLike, "..."],
    alpha_dot0: Float[ArrayLike, "..."],
    H0: Float[ArrayLike, "..."],
    t1: float,
    *,
    save: SaveFinal | SaveSeries | SaveExtremes = SaveFinal(),
    rtol: float = 1e-10,
    atol: float = 1e-12,
    dt: float | None = None,
    max_steps: int = 1_000_000,
) -> tuple[Array, Array, Array] | Extremes:
    """Integrate eqs. (1) + (2) together: state (α, α̇, H) with a(H) and β(α) varying.

    Eq. (2): Ḣ = −2 β(α) q(H) V(H) / g(H), β(α) from ``satellite.ballistic_coefficient``;
    R and G stay constant (docs/physics.md). Units: rad, rad/s, m, s. Returns the state as saved.
    """
    _guard("simulate_descent", (satellite, R, G, alpha0, alpha_dot0, H0))
    options = _solver_options("simulate_descent", rtol, atol, dt, max_steps)
    return _descent_batch(_float_leaves(satellite), _float_leaves(atmosphere), *_arrays(R, G, alpha0, alpha_dot0, H0, t1), save, *options)


@eqx.filter_jit
def _descent_batch(satellite, atmosphere, R, G, alpha0, alpha_dot0, H0, t1, save, rtol, atol, dt, max_steps):
    shape = _batch_shape(R, G, alpha0, alpha_dot0, H0)

    def one(R, G, alpha0, alpha_dot0, H0):
        return _solve(descent_vector_field, (alpha0, alpha_dot0, H0), t1, (R, G, satellite, atmosphere), _signed_angle, save, rtol, atol, dt, max_steps)

    return _vmap_flat(one, shape, (R, G, alpha0, alpha_dot0, H0))
