"""A generic constrained optimiser and sensitivity tables over the float leaves of a design pytree.

**Problem.** `optimise` minimises ``objective(design)`` subject to ``constraints(design) ≤ 0`` (a
vector) within bounds. The bounds object maps unbounded coordinates z (a dict of scalars keyed by
variable name) onto designs and back — `design.Bounds` is the one for `design.CubeSatDesign`:
x = lo + (hi − lo) σ(z), σ the logistic function, lo = hi fixing a variable. The inequality
constraints enter the Powell–Hestenes–Rockafellar augmented Lagrangian

    L_ρ(z; λ) = f(x(z)) + (ρ/2) Σ_i [max(0, g_i(x(z)) + λ_i/ρ)² − (λ_i/ρ)²],

minimised over z by L-BFGS (optax's preconditioner, a weak Wolfe line search: `_lbfgs`) for fixed
(λ, ρ); the outer loop updates
λ_i ← max(0, λ_i + ρ g_i) and grows ρ while the constraints are violated.

**Gradients** (``grad_mode``). ``"reverse"`` (default): ``jax.value_and_grad`` of L_ρ, one
pullback whatever the number of variables. ``"forward"``: the gradient is ``jax.jacfwd`` of L_ρ
over the *free* coordinates only (those the bounds leave free, ``bounds.free()``), one tangent per
free variable; nothing is transposed. Use it when the objective or a constraint contains a computation that reverse mode
cannot traverse — the full model (`full_model`: its step loop is a ``while_loop``), e.g.
`design.full_model_probability` — and when the free variables are few: a value and gradient
costs about 1 + k forward passes for k free variables. Both modes give the same gradient to
rounding.

**Sensitivities.** `sensitivities` tabulates ∂q/∂x of any outputs q of ``quantities(design,
rates)`` with respect to the design variables, the rate parameters and a common σ scale, in
reverse or forward mode.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Protocol, Sequence

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from . import _checks

__all__ = [
    "GRAD_MODES",
    "SENSITIVITY_MODES",
    "BoundsLike",
    "OptimisationResult",
    "optimise",
    "optimise_multistart",
    "sensitivities",
]

GRAD_MODES = ("reverse", "forward")
"""How `optimise` differentiates the augmented Lagrangian (module docstring)."""

SENSITIVITY_MODES = ("reverse", "forward")
"""The differentiation modes of `sensitivities`."""

_GRAD_TOL = 1e-10  # inner solve stops once the gradient norm in the unbounded coordinates is below this
_C1, _C2 = 1e-4, 0.9  # the weak Wolfe conditions' sufficient-decrease and curvature constants
_MAX_TRIALS = 30  # trial steps of one line search before the inner solve stops
_FEASIBLE = 1e-6  # a constraint value g ≤ this counts as met (`OptimisationResult.feasible`)
_ACTIVE = 1e-8  # the penalty grows while max g exceeds this


class BoundsLike(Protocol):
    """What `optimise` needs of a bounds object (`design.Bounds` is one)."""

    def to_design(self, z: dict[str, Array]) -> Any:
        """The design at unbounded coordinates z."""

    def to_unbounded(self, design: Any) -> dict[str, Array]:
        """The unbounded coordinates of a design (inverse of `to_design`)."""

    def free(self) -> tuple[str, ...]:
        """The keys of z that move the design (the others are fixed by the bounds)."""


@dataclasses.dataclass
class OptimisationResult:
    """Optimum design, objective, constraint values g_i (≤ 0 feasible), multipliers, history.

    ``history``: one dict per outer iteration {iteration, objective, max_constraint, rho}.
    """

    design: Any
    objective: float
    constraints: np.ndarray
    multipliers: np.ndarray
    history: list[dict]

    @property
    def feasible(self) -> bool:
        return bool(np.all(self.constraints <= _FEASIBLE))


class _Search(NamedTuple):
    """The state of `_lbfgs` between loop trips (flat float64 vectors x, g, p of the n coordinates)."""

    x: Float[Array, " n"]  # the last accepted point,
    f: Float[Array, ""]  # its value,
    g: Float[Array, " n"]  # its gradient
    aux: Any  # and auxiliary outputs
    p: Float[Array, " n"]  # search direction from x
    t: Float[Array, ""]  # next trial step along p
    lo: Float[Array, ""]  # the bracket [lo, hi] of steps meeting the weak Wolfe conditions
    hi: Float[Array, ""]
    memory: optax.ScaleByLBFGSState
    accepted: Array  # accepted points so far (the start included)
    trials: Array  # trial points of the current line search
    done: Array


def _lbfgs(value_and_grad: Callable, x0: Float[Array, " n"], steps: int, aux0: Any):
    """Up to ``steps`` L-BFGS steps from x0; returns (x, f, g, aux) at the last accepted point.

    ``value_and_grad(x) -> ((f, aux), ∇f)``. The direction is optax's L-BFGS preconditioner
    (`optax.scale_by_lbfgs`, memory 10, the first step scaled by min(1, 1/‖∇f‖)); the step length
    a bisection line search for the weak Wolfe conditions (Lewis & Overton 2013): f(x + t p) ≤
    f + c₁ t ∇f·p, else shrink; ∇f(x + t p)·p ≥ c₂ ∇f·p, else grow. Each loop trip evaluates
    ``value_and_grad`` once, at the start (accepted unconditionally) or at a trial point, so it is
    compiled once (`optax.lbfgs` compiles it in its first-step branch and again in its zoom line
    search: twice the compile time for design problems, whose compile dominates). Accepted steps satisfy the curvature condition, so ∇f·p < 0 always. Stops at
    ‖∇f‖ ≤ `_GRAD_TOL`, after ``steps`` steps, or when a line search has failed `_MAX_TRIALS` times.
    A non-finite trial value counts as too long a step.
    """
    preconditioner = optax.scale_by_lbfgs()
    zero = jnp.zeros((), x0.dtype)
    start = _Search(x0, jnp.asarray(jnp.inf, x0.dtype), jnp.zeros_like(x0), aux0, jnp.zeros_like(x0), zero + 1.0,
                    zero, jnp.asarray(jnp.inf, x0.dtype), preconditioner.init(x0), 0, 0, jnp.asarray(False))

    def trip(s: _Search) -> _Search:
        x = s.x + s.t * s.p
        (f, aux), g = value_and_grad(x)
        slope = s.g @ s.p  # 0 at the start: the start meets both conditions
        finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(g))
        sufficient = finite & (f <= s.f + _C1 * s.t * slope)
        curved = g @ s.p >= _C2 * slope
        accept = sufficient & curved
        # Accepted: the next direction from the updated memory, a unit first trial.
        d, memory = preconditioner.update(g, s.memory, x)
        p = jnp.where(g @ d > 0.0, -d, -g)  # ∇f·d > 0 holds after a Wolfe step: a guard only
        # Rejected: bisect the bracket, or double the step while no upper end is known.
        hi = jnp.where(sufficient, s.hi, s.t)
        lo = jnp.where(sufficient & ~curved, s.t, s.lo)
        t = jnp.where(jnp.isfinite(hi), 0.5 * (lo + hi), 2.0 * s.t)
        pick = lambda new, old: jax.tree.map(lambda u, v: jnp.where(accept, u, v), new, old)  # noqa: E731
        accepted = s.accepted + accept
        trials = jnp.where(accept, 0, s.trials + 1)
        done = (accept & (jnp.linalg.norm(g) <= _GRAD_TOL)) | (accepted > steps) | (trials >= _MAX_TRIALS)
        return _Search(
            *pick((x, f, g, aux, p, zero + 1.0, zero, jnp.asarray(jnp.inf, x0.dtype), memory),
                  (s.x, s.f, s.g, s.aux, s.p, t, lo, hi, s.memory)),
            accepted, trials, done,
        )

    s = jax.lax.while_loop(lambda s: ~s.done, trip, start)
    return s.x, s.f, s.g, s.aux


def _value_and_grad_forward(fun: Callable, free: tuple[str, ...]) -> Callable:
    """``z -> ((fun(z), aux), ∇_z fun)`` for ``fun(z) -> (value, aux)``, the gradient by `jax.jacfwd`
    over the ``free`` keys of z (zero for the others): nothing of ``fun`` is transposed, so it may
    hold forward-only computations."""

    def value_and_grad(z):
        def of_free(x):
            out = fun({**z, **x})
            return out[0], out

        if free:
            grad, out = jax.jacfwd(of_free, has_aux=True)({k: z[k] for k in free})
        else:  # every variable fixed: nothing to differentiate
            grad, out = {}, fun(z)
        return out, {k: grad[k] if k in grad else jnp.zeros_like(v) for k, v in z.items()}

    return value_and_grad


@eqx.filter_jit
def _inner_solve(objective, constraints, bounds, inner, z, lam, rho, grad_mode, free):
    """Up to ``inner`` L-BFGS steps (`_lbfgs`) on the PHR augmented Lagrangian (compiled once per
    problem: the callables, ``grad_mode`` and ``free`` are static, the multipliers and the penalty
    traced). Returns the coordinates, the objective and the constraint values there."""

    def lagrangian(z):
        d = bounds.to_design(z)
        f, g = objective(d), constraints(d)
        shifted = jnp.maximum(0.0, g + lam / rho)
        return f + 0.5 * rho * jnp.sum(shifted**2 - (lam / rho) ** 2), (f, g)

    flat, unravel = jax.flatten_util.ravel_pytree(z)
    value_and_grad = (jax.value_and_grad(lagrangian, has_aux=True) if grad_mode == "reverse"
                      else _value_and_grad_forward(lagrangian, free))

    def flat_value_and_grad(x):
        out, grad = value_and_grad(unravel(x))
        return out, jax.flatten_util.ravel_pytree(grad)[0]

    aux0 = jax.tree.map(lambda v: jnp.zeros(v.shape, v.dtype), jax.eval_shape(lagrangian, z)[1])
    x, _, _, (f, g) = _lbfgs(flat_value_and_grad, flat, inner, aux0)
    return unravel(x), f, g


def optimise(
    objective: Callable[[Any], Array],
    constraints: Callable[[Any], Array],
    start: Any,
    bounds: BoundsLike,
    *,
    outer: int = 12,
    inner: int = 20,
    rho: float = 10.0,
    rho_growth: float = 3.0,
    tol: float = 1e-9,
    grad_mode: str = "reverse",
) -> OptimisationResult:
    """Minimise ``objective(design)`` subject to ``constraints(design) ≤ 0`` (a vector), within bounds.

    Augmented Lagrangian (PHR) outer loop of at most ``outer`` iterations; each inner problem is
    solved by up to ``inner`` L-BFGS steps (weak Wolfe line search) in the unbounded coordinates
    of ``bounds`` (`design.Bounds` for a `design.CubeSatDesign`). ``rho``: the initial penalty,
    multiplied by ``rho_growth`` after every outer iteration that ends infeasible. Scale the
    objective and the constraints to O(1). Stops when the multipliers change by less than ``tol``
    (relative) and the coordinates by less than 1e-6 at a feasible point.

    ``grad_mode``: ``"reverse"`` (default) or ``"forward"`` (`jax.jacfwd` over the free
    variables: for objectives and constraints that contain the full model; module docstring).
    """
    grad_mode = _checks.check_choice("grad_mode", grad_mode, GRAD_MODES)
    outer = _checks.check_count("outer", outer, 1)
    inner = _checks.check_count("inner", inner, 1)
    _checks.check_real("rho", rho, 0.0, lo_open=True)
    _checks.check_real("rho_growth", rho_growth, 1.0)
    _checks.check_real("tol", tol, 0.0, lo_open=True)
    free = tuple(bounds.free()) if grad_mode == "forward" else ()
    # Strongly typed float64 carries, so the jitted inner solve compiles once.
    strong = lambda t: jax.tree.map(lambda v: jnp.array(v, dtype=jnp.float64), t)  # noqa: E731
    z = strong(bounds.to_unbounded(start))
    lam = jnp.zeros(jax.eval_shape(constraints, start).shape, jnp.float64)
    history = []
    for it in range(outer):
        z_new, f, g = _inner_solve(objective, constraints, bounds, inner, z, lam, jnp.array(rho, dtype=jnp.float64),
                                   grad_mode, free)
        z_new = strong(z_new)
        lam_new = strong(jnp.maximum(0.0, lam + rho * g))
        dz = max(float(jnp.max(jnp.abs(z_new[k] - z[k]))) for k in z)
        z = z_new
        history.append({"iteration": it, "objective": float(f), "max_constraint": float(jnp.max(g)), "rho": rho})
        done = float(jnp.max(jnp.abs(lam_new - lam))) < tol * max(1.0, float(jnp.max(lam_new))) and dz < 1e-6
        lam = lam_new
        if done and float(jnp.max(g)) <= _ACTIVE:
            break
        if float(jnp.max(g)) > _ACTIVE:
            rho *= rho_growth
    d = bounds.to_design(z)
    return OptimisationResult(d, float(f), np.asarray(g), np.asarray(lam), history)


def optimise_multistart(
    objective: Callable[[Any], Array],
    constraints: Callable[[Any], Array],
    starts: Sequence[Any],
    bounds: BoundsLike,
    **kwargs: Any,
) -> tuple[OptimisationResult, list[OptimisationResult]]:
    """`optimise` from every start (``kwargs`` passed on); returns (the best feasible result, or
    the best one if none is feasible, and all results)."""
    results = [optimise(objective, constraints, s, bounds, **kwargs) for s in starts]
    feasible = [r for r in results if r.feasible] or results
    return min(feasible, key=lambda r: r.objective), results


# --------------------------------------------------------------------------- sensitivity
def sensitivities(
    quantities: Callable[[Any, Any], dict[str, Array]],
    design: Any,
    rates: Any,
    *,
    mode: str = "reverse",
) -> dict[str, dict[str, float]]:
    """∂q/∂x for every output q of ``quantities(design, rates)`` and every design variable x and
    rate parameter (plus ``sigma_scale``: a common factor on all rate parameters, at 1).

    ``design`` is a pytree whose ``variables()`` names its design variables (a
    `design.CubeSatDesign`); ``rates`` a dataclass of rate parameters (a `sampling` rate law).
    Returns {output: {"value": q, variable: ∂q/∂x, …, rate field: ∂q/∂(field), …,
    "sigma_scale": ∂q/∂s}} in SI units: q in its own unit, ∂q/∂x in q's unit per unit of x (for a
    `design.CubeSatDesign`: per m for ``cm_x`` and ``feather_length``, per CubeSat unit for
    ``deployed_units``, per rad for ``feather_cant``, per unit factor for ``jx_scale``,
    ``jn_scale`` and ``sigma_scale``, per rad/s for the rate σ's). Both modes give the same table
    (to rounding).

    ``mode``:
        ``"reverse"`` (default): one forward pass and one pullback per output (a `lax.map` over
            the output basis); the cost grows with the number of outputs.
        ``"forward"``: one Jacobian-vector product (forward pass with tangents) per input, in a
            `lax.map` over the input basis (the design variables, the rate fields and
            ``sigma_scale``: ~10 in all); the cost grows with the number of inputs, not outputs.
    Pick ``"forward"`` when the inputs are few next to the outputs, for outputs through the
    descent path (quantities at a lower altitude H*, e.g. ``stabilization_probability(..., H_star=...)``)
    when compile time matters more than run time (reverse mode compiles more slowly there and runs
    several times faster), and for
    outputs that contain the full model (forward-differentiable only).
    """
    mode = _checks.check_choice("mode", mode, SENSITIVITY_MODES)
    jacobian = _value_and_jacobian if mode == "reverse" else _value_and_jacobian_forward
    values, jac, names = jacobian(quantities, design, rates)
    index = jax.tree.unflatten(jax.tree.structure(values), range(len(jax.tree.leaves(values))))
    variables = list(design.variables())
    out = {}
    for name in names:  # the order of ``quantities``' dict (JAX's pytrees sort the keys)
        jd, jr, js = jax.tree.map(lambda x: x[index[name]], jac)
        row = {"value": float(values[name])}
        row.update({f: float(getattr(jd, f)) for f in variables})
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
    float leaves of (design, rates, σ scale) — a design's float leaves are its variables, its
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
