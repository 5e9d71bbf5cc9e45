"""α_max along a slow descent: the adiabatic drift equation, integrated in ln|a|.

With R and G fixed, the energy of eq. (4) changes only through a: along the trajectory
dE/dt = ȧ cos α exactly, i.e. dE = cos α da pointwise. Over one period, a changes by da:

- ``coupling="article"`` takes ȧ constant over the period, dE = ⟨cos α⟩ da. That is the article's
  adiabatic invariant: ∂J/∂E = T/2 and ∂J/∂a = −(T/2)⟨cos α⟩ give dJ = 0 (eqs. 7–8).
- ``coupling="drag"`` (default) accounts for a depending on the height, which falls at the rate
  Ḣ ∝ β(α) (eq. 2): the period's da is accumulated fastest where β is large, so
  dE = (⟨β cos α⟩/⟨β⟩) da and J drifts at first order, dJ/dH = (T/2)(da/dH)(⟨β cos α⟩/⟨β⟩ −
  ⟨cos α⟩). Direct integration of eqs. (1)+(2) follows this and not a constant J
  (tests/test_monte_carlo.py). β comes from a `ballistic.BallisticModel` (``ballistic=``).

The turning point x1 = cos α_max stays a root of f (eq. 4 with u̇ = 0): f′(x1) dx1 +
2(1 − x1²)(dE − x1 da) = 0 with f′(x1) = 2|a| A (x1 − x0) and dE − x1 da = A μ da, where
μ = ⟨w (cos α − x1)/A⟩/⟨w⟩ ∈ [0, 1] is the mean normalized swing (weight w = 1 or β). With
L = ln|a| the amplitude A cancels:

    dα_max/dL = −sin α_max · μ / (x1 − x0),

a smooth equation at every amplitude (planar small-amplitude limit: α_max ∝ |a|^(−1/4)) whose
right side needs only the oscillation built from α_max (`Oscillation.from_alpha_max`: no root
search, no action integral, no R_J). It is integrated by classical RK4 in L.

Samples that are not librating at the start (α reaches 180°: planar rotation over the top) have
no α_max to follow; they are handed to the constant-J solve `at_altitude`, which
captures them into libration once the separatrix action exceeds theirs.
"""

from __future__ import annotations

import functools

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from ._numerics import bracketed_root, nan_if_any, safe_div, safe_sqrt
from ._xla_cpu import first_true, sincos
from .ballistic import BallisticModel, check_model
from .closed_form import Oscillation
from .closed_form.action import action_and_partials
from .elliptic import k_e_series

__all__ = [
    "ALPHA_MAX_CEILING",
    "CONVERGED_XTOL",
    "Coupling",
    "EQ8_TRIPS",
    "EQ8_XTOL",
    "alpha_max_at_altitude",
    "alpha_max_eq8",
    "alpha_max_path",
    "at_altitude",
    "drift_rate",
    "mean_swing",
    "planar_invariant",
    "track",
]

ALPHA_MAX_CEILING = np.pi * (1.0 - 1e-9)
"""Largest α_max (rad) of a libration the descent solves return: the action's slope vanishes at π."""

_M_NEAR = 0.5
"""Solve an interval's α_max on J for the samples that end it with m above this."""
_SOLVE_XTOL = 1e-12
"""A path's constant-action solve has converged once its Newton step is within this (rad): the
step after it is then at rounding level (quadratic convergence)."""
CONVERGED_XTOL = 1e-9
"""A constant-action solve reports convergence (``return_converged``) where its last Newton step
is within this (rad): quadratic convergence leaves the root at rounding level then."""
Coupling = Literal["drag", "article"]


def _check_coupling(coupling):
    if coupling not in ("drag", "article"):
        raise ValueError(f"coupling must be 'drag' or 'article', got {coupling!r}")


def _check_ballistic(coupling, ballistic):
    _check_coupling(coupling)
    if check_model(ballistic) is None and coupling == "drag":
        raise ValueError("coupling='drag' needs the β model: ballistic=CosSeries(satellite.ballistic_coeffs) "
                         "(eq. 3) or ExactBallistic(fn)")


def _swing_means(osc, coupling, ballistic):
    """(μ_w, μ_1): μ of `mean_swing` for the coupling's weight and for w = 1."""
    _check_ballistic(coupling, ballistic)
    if coupling == "article":
        mu1 = osc.mean_swing_powers(1)[..., 1]
        return mu1, mu1
    return ballistic.swing_means(osc)


def mean_swing(
    osc: Oscillation,
    coupling: Coupling = "drag",
    ballistic: BallisticModel | None = None,
) -> Float[Array, "..."]:
    """μ = ⟨w y⟩/⟨w⟩, y = (cos α − x1)/A ∈ [0, 1]: w = 1 ("article") or w = β(α) ("drag").

    β (m²/kg) from the `ballistic.BallisticModel` ``ballistic`` (needed for "drag"): the eq. (3)
    series `CosSeries` through the offset-free moments ⟨y^j⟩ (eq. 6), or `ExactBallistic` by
    quadrature.
    """
    return _swing_means(osc, coupling, ballistic)[0]


def drift_rate(osc: Oscillation, mu: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """dα_max/d ln|a| = −sin α_max · μ / (x1 − x0) (dimensionless; module docstring)."""
    sin_al = safe_sqrt((osc.amp + osc.v2) * osc.w1)  # √((1 − x1)(1 + x1)), from root differences
    return -safe_div(sin_al * mu, osc.d10)


# Rematerialized under reverse mode (`jax.checkpoint`): a pullback through the path's scan would
# otherwise store every intermediate of the oscillation (roots, K, E, moments) at every RK4 stage
# of every interval for the whole batch, and its backward pass, memory-bound, ran several times
# slower than recomputing each stage (benchmarks/bench_estimators.py). Values and forward mode are
# unaffected.
@functools.partial(jax.checkpoint, static_argnums=(4,), prevent_cse=False)
def _rates(al, L, R, G, coupling, ballistic):
    """(dα_max/dL, dJ/dL) at α_max = al, L = ln|a|."""
    a = -jnp.exp(L)
    osc = Oscillation.from_alpha_max(al, R, G, a)
    mu, mu1 = _swing_means(osc, coupling, ballistic)
    # dJ = (T/2)(dE − ⟨cos α⟩ da) with dE = (⟨w cos α⟩/⟨w⟩) da, da/dL = a, T/2 = K/γ.
    dJ = jnp.zeros_like(al) if coupling == "article" else safe_div(osc.rf, osc.gamma) * a * osc.amp * (mu - mu1)
    return drift_rate(osc, mu), dJ


def _action_residual(al, R, G, a1, J1):
    """((J(α_max = al; R, G, a1) − J1 (rad/s), its slope dJ/dα_max), the action's partials
    `Oscillation.action_partials`) at fixed (R, G, a1): the partials for the root's implicit
    derivative come with the search's own action evaluation (no second copy of the action)."""
    # ∂J/∂E = T/2 at fixed (R, G, a), and f(x1; E) = 0 gives dE/dx1 = −f′(x1)/(2 sin²α_max)
    # with f′(x1) = 2|a| A (x1 − x0); so dJ/dα_max = K |a| A (x1 − x0)/(γ sin α_max) ≥ 0.
    osc = Oscillation.from_alpha_max(al, R, G, a1)
    slope = safe_div(-osc.rf * a1 * osc.amp * osc.d10, osc.gamma * sincos(al)[0])
    J, partials = action_and_partials(osc)
    return (J - J1, slope), partials


def _implicit_tangent(partials, dR, dG, da1, dJ1):
    """dα_max = (dJ1 − ∂J/∂(R, G, a1)·d(R, G, a1)) / (∂J/∂α_max) on J(α_max; R, G, a1) = J1, from
    the closed-form ``partials`` (∂J/∂α_max, ∂J/∂R, ∂J/∂G, ∂J/∂a1) of `Oscillation.action_partials`
    at the root. The action's own tangent is never formed: under reverse mode it would be most of
    the derivative's compiled code, and near G = R its rounding reaches 1e-7 relative, where the
    closed forms agree with mpmath to ~1e-16."""
    j_al, j_R, j_G, j_a = jax.lax.stop_gradient(partials)
    return safe_div(dJ1 - j_R * dR - j_G * dG - j_a * da1, j_al)


@jax.custom_jvp
def _on_action(al, fixed, partials, R, G, a1, J1):
    """``fixed`` (the action-corrected α_max, rad) in place of the RK4 result ``al``.

    Derivative: where the correction moved the value, the implicit one of J(α_max; R, G, a1) = J1
    (`_implicit_tangent`, from the ``partials`` the solve returned with ``fixed``), i.e. that of
    the value returned; elsewhere the RK4 path's.
    """
    return al + (fixed - al)


@_on_action.defjvp
def _on_action_jvp(primals, tangents):
    al, fixed, partials, R, G, a1, J1 = primals
    dal, _, _, dR, dG, da1, dJ1 = tangents
    moved = jax.lax.stop_gradient(fixed) != al
    d = jnp.where(moved, _implicit_tangent(partials, dR, dG, da1, dJ1), dal)
    return _on_action(al, fixed, partials, R, G, a1, J1), d


def _on_subsets(fn, todo, k, init, *args):
    """``init`` (a tuple of arrays) with ``fn(*args)`` evaluated and written where ``todo``, on
    gathered subsets of fixed size ``k`` (static): the work grows with the number of samples to
    do, not with the batch, and a sample's result is the same whatever the others are. ``fn``
    maps 1-d arrays of length k to a tuple like ``init``; every array broadcasts to todo.shape.
    """
    shape, size = todo.shape, todo.size
    flat = lambda x: jnp.broadcast_to(x, shape).reshape(-1)  # noqa: E731
    args, init = tuple(flat(x) for x in args), tuple(flat(x) for x in init)

    def trip(_, state):
        out, todo = state
        idx = first_true(todo, k)
        at = jnp.where(jnp.arange(k) < jnp.sum(todo), idx, size)  # out of range: dropped
        res = fn(*(x[idx] for x in args))
        out = tuple(o.at[at].set(r, mode="drop") for o, r in zip(out, res))
        return out, todo.at[at].set(False, mode="drop")

    todo = flat(todo)
    trips = (jnp.sum(todo) + k - 1) // k
    out, _ = jax.lax.fori_loop(0, trips, trip, (init, todo))
    return tuple(o.reshape(shape) for o in out)


def alpha_max_path(
    alpha_max0: Float[ArrayLike, "..."],
    R: Float[ArrayLike, "..."],
    G: Float[ArrayLike, "..."],
    a: Float[ArrayLike, "h ..."],
    coupling: Coupling = "drag",
    *,
    ballistic: BallisticModel | None = None,
    substeps: int = 1,
    action0: Float[ArrayLike, "..."] | None = None,
    n_iter: int = 40,
    over_top: Bool[ArrayLike, "..."] | None = None,
    return_converged: bool = False,
) -> Float[Array, "h ..."] | tuple[Float[Array, "h ..."], Bool[Array, "h ..."]]:
    """α_max (rad) at each restoring coefficient a[k] (s⁻², < 0), starting from α_max0 at a[0].

    R, G (rad/s) are fixed; ``a`` runs along the leading axis (e.g. a(H) on a descending height
    grid; |a| need not be monotone). Classical RK4 in L = ln|a| with ``substeps`` steps per
    interval, for α_max and for the action J (its drift; zero for ``coupling="article"``).
    ``ballistic``: the β(α) model (`ballistic.CosSeries` or `ballistic.ExactBallistic`) that
    weights the "drag" coupling (`mean_swing`); required for it, unused for "article".

    Where the motion crosses a separatrix (m → 1, e.g. from a near-180° swing into libration)
    dα_max/dL is unbounded and α_max jumps, while J(L) stays smooth. Given ``action0`` (J at
    a[0], rad/s; e.g. ``Oscillation.action()``), every sample that ends an interval with m > ½
    therefore gets the bracketed constant-action solve of `at_altitude` on J(α_max; a) = J(L),
    started from the RK4 result, so the jump is solved rather than integrated; so does every
    sample whose RK4 stages hit the bounds 0 or π (a start within ~1e-3 rad of a separatrix;
    J is then held over that interval), started from eq. (8). The solve runs on gathered
    subsets of n/8 samples (as many trips as needed; each stops once its samples have
    converged, at most ``n_iter`` Newton/bisection trips), so the cost follows the samples near a
    separatrix and a sample's result does not depend on the rest of the batch. Without
    ``action0`` the path is the plain RK4 solution (errors near a separatrix crossing up to ~0.05 rad on a 2 km
    grid). Differentiable: through the fixed RK4 steps, and where a correction moved α_max, by the
    implicit derivative of J(α_max; R, G, a) = J(L) (exact for the value returned; a crossing's
    α_max jump itself has no meaningful derivative).

    ``over_top`` (with ``action0``) marks samples that start rotating through 180° rather than
    librating: their path is the constant-action capture at every a[k] with J = action0 (no
    drift), π while J exceeds the action of every libration there. They join the bracketed
    solve's subsets, so the capture is the same compiled solve.

    ``return_converged``: also return, per a[k], whether the sample's constant-action solve (if
    it had one there) converged (last Newton step within `CONVERGED_XTOL` within ``n_iter``
    trips); True where the RK4 step alone gave α_max.
    """
    if substeps < 1 or n_iter < 1:
        raise ValueError(f"need substeps >= 1 and n_iter >= 1, got {substeps}, {n_iter}")
    _check_ballistic(coupling, ballistic)
    a = jnp.asarray(a, jnp.float64)
    al0, R, G = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (alpha_max0, R, G)))
    L = jnp.log(jnp.maximum(jnp.abs(a), 1e-300))
    correct = action0 is not None
    if over_top is not None and not correct:
        raise ValueError("alpha_max_path: over_top needs action0")
    J0 = jnp.broadcast_to(jnp.asarray(action0 if correct else 0.0, jnp.float64), al0.shape)
    top = jnp.zeros(al0.shape, bool) if over_top is None else jnp.broadcast_to(jnp.asarray(over_top, bool), al0.shape)
    rates = lambda al, Lk: _rates(al, Lk, R, G, coupling, ballistic)
    hi_al = ALPHA_MAX_CEILING

    Rs, Gs = jax.lax.stop_gradient((R, G))

    def solve(from_rk4, guess, start, R, G, a0, a1, J1):
        # The bracketed constant-action solve, from the RK4 result where it is usable, else from
        # eq. (8) on the interval's start; it stops once every sample of the subset has converged.
        guess = jnp.where(from_rk4, guess, alpha_max_eq8(jnp.minimum(start, hi_al), a0, a1, variant="series"))
        root = _action_root(R, G, a1, J1, guess, n_iter=n_iter, xtol=_SOLVE_XTOL)
        return nan_if_any(root.value, R, G, a1, J1), root.converged, *root.aux

    n_all = al0.size
    k_solve = max(1, min(n_all, max(64, n_all // 8)))

    def interval(carry, ends):
        start, J = carry
        L0, L1 = ends
        J_start = J
        # An over-the-top sample's drift path is unused: it runs from π/2, where it stays finite.
        al = jnp.where(top, 0.5 * jnp.pi, start)
        h = (L1 - L0) / substeps

        def rk4(j, state):
            al, J = state
            Lj = L0 + j * h

            # The four stages as a loop over (c_s, w_s): one copy of the right side to compile.
            def stage(s, acc):
                ka, kj, sa, sj = acc
                c = jnp.where(s == 0, 0.0, jnp.where(s == 3, 1.0, 0.5))
                w = jnp.where((s == 0) | (s == 3), 1.0, 2.0) / 6.0
                ka, kj = rates(al + c * h * ka, Lj + c * h)
                return ka, kj, sa + w * ka, sj + w * kj

            zero = jnp.zeros_like(al)
            _, _, sa, sj = jax.lax.fori_loop(0, 4, stage, (zero, zero, zero, zero))
            return jnp.clip(al + h * sa, 0.0, hi_al), J + h * sj

        al, J = jax.lax.fori_loop(0, substeps, rk4, (al, J))
        if correct:
            a_end = -jnp.exp(L1)
            # Away from a separatrix the RK4 step is already accurate: only the samples that end
            # the interval with m > _M_NEAR get the action integrals (the costly part), gathered
            # into subsets, so a sample's result never depends on the others in the batch.
            al_s, a_s = jax.lax.stop_gradient((al, a_end))
            near = Oscillation.from_alpha_max(al_s, Rs, Gs, a_s).m > _M_NEAR
            # A swing that starts the interval within ~1e-3 rad of a separatrix can send an RK4
            # stage to the clip bounds (dα_max/dL is unbounded there), leaving the solve no
            # usable start; its J drift, integrated along the same stages, is lost too: J is held
            # over this one interval (and always for a sample over the top: no drift).
            lost = (al_s <= 0.0) | (al_s >= hi_al) | top
            J = jnp.where(lost, J_start, J)
            zero = jnp.zeros(al_s.shape)
            fixed, ok, *partials = _on_subsets(solve, near | lost, k_solve, (al_s, jnp.ones(al_s.shape, bool)) + (zero,) * 4,
                                               *jax.lax.stop_gradient((~lost, al_s, start, Rs, Gs, -jnp.exp(L0), a_s, J)))
            al = _on_action(al, fixed, tuple(partials), R, G, a_end, J)
            # π for a sample still over the top (J above every libration's action at a_end).
            out = jnp.where(top & (fixed >= hi_al), jnp.pi, al)
            return (al, J), (out, ok)
        return (al, J), (al, jnp.ones(al.shape, bool))

    _, (path, ok) = jax.lax.scan(interval, (jnp.where(top, hi_al, al0), J0), (L[:-1], L[1:]))
    path = jnp.concatenate([jnp.where(top, jnp.pi, al0)[None], path])
    if return_converged:
        return path, jnp.concatenate([jnp.ones((1,) + al0.shape, bool), ok])
    return path


def track(
    osc0: Oscillation,
    a: Float[ArrayLike, "h ..."],
    coupling: Coupling = "drag",
    *,
    ballistic: BallisticModel | None = None,
    substeps: int = 1,
    return_converged: bool = False,
) -> Oscillation | tuple[Oscillation, Bool[Array, "h ..."]]:
    """The oscillations at each a[k] (leading axis) descending from ``osc0`` at a[0].

    Librating samples follow `alpha_max_path`; samples that reach 180° at the start (planar
    rotation over the top) are captured by the constant-J solve (``over_top`` of
    `alpha_max_path`; its cost follows their number). Unstable satellites (a ≥ 0) stay unstabilized. ``ballistic``: as in
    `alpha_max_path` (e.g. ``CosSeries(satellite.ballistic_coeffs)``; required for "drag").
    ``return_converged``: also return the converged flags of `alpha_max_path`, and'ed with
    ``osc0.converged`` (its roots).
    """
    _check_ballistic(coupling, ballistic)  # before the action is computed
    a = jnp.asarray(a, jnp.float64)
    if a.ndim == 1:  # one a per step, shared by every sample
        a = a.reshape(a.shape + (1,) * jnp.ndim(osc0.R))
    librating = osc0.stabilized
    al0 = jnp.where(librating, osc0.alpha_max, 0.5 * jnp.pi)  # keeps the unused paths finite
    alpha, converged = alpha_max_path(al0, osc0.R, osc0.G, a, coupling, ballistic=ballistic, substeps=substeps,
                                      action0=osc0.action(), over_top=osc0.restoring & ~librating,
                                      return_converged=True)
    osc = Oscillation.from_alpha_max(alpha, osc0.R, osc0.G, a)
    # A still-rotating sample's α_max is π exactly.
    osc = eqx.tree_at(lambda o: o.stabilized, osc, osc.stabilized & (alpha < jnp.pi))
    return (osc, converged & osc0.converged) if return_converged else osc


# ------------------------------------------------------------------ the constant-action solve
def at_altitude(
    osc: Oscillation,
    a_new: Float[ArrayLike, "..."],
    *,
    n_iter: int = 16,
    alpha_max_guess: Float[ArrayLike, "..."] | None = None,
    action: Float[ArrayLike, "..."] | None = None,
    xtol: float = 0.0,
    return_converged: bool = False,
) -> Oscillation | tuple[Oscillation, Bool[Array, "..."]]:
    """The oscillation after a changes slowly to ``a_new`` (s⁻²) with R, G and J fixed (adiabatic).

    Solves J(α_max; a_new, R, G) = J0 by bracketed Newton in α_max ∈ [0, π) with ``n_iter``
    trips, started from ``alpha_max_guess`` (rad; e.g. the previous altitude's solution when
    tracking a descent, which needs only a few trips) or else the planar eq. (8) series;
    ``action`` may pass J0 = osc.action() (s⁻¹) when it is already known; with ``xtol`` (rad)
    > 0 the search stops once every element's Newton step is within it. The gradient is
    the implicit one of J(α_max; a_new, R, G) = J0 (no differentiation through the trips). If
    J0 exceeds the action of every libration at a_new (tumbling over 180°), α_max = π and
    ``stabilized`` is False. The search, its ceiling test included, is the only action
    evaluation compiled (one copy of J; the derivative uses the partials that search computed
    with its last evaluation, `Oscillation.action_partials`).
    ``return_converged``: also return whether the search converged (its last Newton step within
    `CONVERGED_XTOL`, or the tumbling test; True where there is nothing to solve, a_new ≥ 0).
    """
    J0 = osc.action() if action is None else jnp.asarray(action, jnp.float64)
    a_new = jnp.asarray(a_new, jnp.float64)
    R, G, J0, a_new, al0, a0 = jnp.broadcast_arrays(osc.R, osc.G, J0, a_new, osc.alpha_max, osc.a)
    a_new = nan_if_any(a_new, J0)
    ok = ~(a_new >= 0)  # NaN propagates (see the Oscillation constructors)
    a_s = jnp.where(ok, a_new, -1.0)
    hi_al = ALPHA_MAX_CEILING
    Rs, Gs, a_ss, J0s = jax.lax.stop_gradient((R, G, a_s, J0))
    if alpha_max_guess is None:
        guess = alpha_max_eq8(jnp.minimum(al0, hi_al), a0, a_s, variant="series")
    else:
        guess = jnp.broadcast_to(jnp.asarray(alpha_max_guess, jnp.float64), a_s.shape)
    root = _action_root(Rs, Gs, a_ss, J0s, guess, n_iter=n_iter, xtol=xtol)
    tumbling = root.value >= hi_al
    x = _on_root(root.value, root.aux, R, G, a_s, J0)
    new = Oscillation.from_alpha_max(x, R, G, a_s)
    stab = new.stabilized & ok & ~tumbling & osc.restoring
    new = eqx.tree_at(lambda o: (o.restoring, o.stabilized), new, (ok & osc.restoring, stab))
    return (new, root.converged | ~(ok & osc.restoring)) if return_converged else new


def _action_root(R, G, a1, J1, guess, *, n_iter, xtol):
    """The bracketed Newton search of J(α_max; R, G, a1) = J1 in [0, `ALPHA_MAX_CEILING`] from
    ``guess`` (rad), ``n_iter`` + 2 trips at most (`_numerics.Root`, no gradient; converged: last
    step within max(xtol, `CONVERGED_XTOL`); aux: `Oscillation.action_partials` at the last
    iterate evaluated). The value is the ceiling exactly where J1 exceeds the action of every
    libration at a1 (tumbling). Inputs must carry no gradient."""
    hi_al = ALPHA_MAX_CEILING
    # p ≤ 0 moves lo: below the steady-coning angle J is flat at 0, so J1 = 0 converges to that
    # angle (the zero-amplitude libration) rather than to α_max = 0.
    x0 = jnp.clip(jax.lax.stop_gradient(guess), 1e-300, hi_al)
    # Trip 0 probes the ceiling: J1 above the action of every libration at a1 leaves the root at
    # the ceiling exactly (tumbling), with no evaluation of J beyond the search's own.
    return bracketed_root(lambda al: _action_residual(al, R, G, a1, J1), x0, jnp.zeros_like(x0),
                          jnp.full_like(x0, hi_al), n_iter=n_iter + 2, xtol=xtol, rising_lo=lambda p: p <= 0,
                          probe_hi=True, early_exit=xtol > 0, report_xtol=max(xtol, CONVERGED_XTOL), has_aux=True)


@jax.custom_jvp
def _on_root(x, partials, R, G, a1, J1):
    """The root x (rad) of J(x; R, G, a1) = J1, found without gradients, with the implicit
    derivative `_implicit_tangent` from the search's ``partials`` (at its last evaluation: x to
    within the final Newton step)."""
    return x


@_on_root.defjvp
def _on_root_jvp(primals, tangents):
    x, partials, R, G, a1, J1 = primals
    _, _, dR, dG, da1, dJ1 = tangents
    return _on_root(x, partials, R, G, a1, J1), _implicit_tangent(partials, dR, dG, da1, dJ1)


def alpha_max_at_altitude(
    R: Float[ArrayLike, "..."], G: Float[ArrayLike, "..."], a: Float[ArrayLike, "..."],
    E: Float[ArrayLike, "..."], a_new: Float[ArrayLike, "..."],
) -> Float[Array, "..."]:
    """α_max (rad) after a (s⁻²) changes slowly to a_new with R, G (s⁻¹) and J fixed; π if it tumbles."""
    return at_altitude(Oscillation.from_constants(R, G, a, E), a_new).alpha_max


# ------------------------------------------------------------------------------- eq. (8)
def planar_invariant(m: Float[ArrayLike, "..."], m1: Float[ArrayLike, "..."] | None = None) -> Float[Array, "..."]:
    """E(k) − k1² K(k) = m (R_F − R_D/3) at k² = m (args (0, m1, 1), m1 = 1 − m): the planar
    action over 4√|a|, without cancellation at small m. Pass m1 where it is known exactly."""
    m = jnp.asarray(m, jnp.float64)
    rf, rd = k_e_series(1.0 - m if m1 is None else m1)
    return m * (rf - rd / 3.0)


EQ8_TRIPS = 30
"""Trips of eq. (8)'s exact inversion (bracketed Newton in k² ∈ [0, 1] from the series)."""
EQ8_XTOL = 1e-13
"""The exact inversion of eq. (8) has converged once its Newton step in k² is within this."""


def alpha_max_eq8(
    alpha_max0: Float[ArrayLike, "..."],
    a0: Float[ArrayLike, "..."],
    a_new: Float[ArrayLike, "..."],
    variant: Literal["article", "series", "exact"] = "article",
    *,
    n_iter: int = EQ8_TRIPS,
    return_converged: bool = False,
) -> Float[Array, "..."] | tuple[Float[Array, "..."], Bool[Array, "..."]]:
    """Planar adiabatic α_max (rad) after a changes from a0 to a_new (s⁻², eq. 8).

    D = (E(k0) − k1₀² K(k0)) √(a0/a_new), k0 = sin(α_max0/2) (the corrected I0 of docs/physics.md).
    ``"article"``: α = 2 arcsin √(4D/π − 2D²/π² − D³/π³ − 2.5 D⁴/π⁴) as printed; ``"series"``: the
    exact series reversion (fourth coefficient 1.25); ``"exact"``: solves E(k) − k1²K(k) = D for
    k² (``n_iter`` bracketed Newton trips, implicit gradient). The arcsin argument is clipped to
    [0, 1]; D ≥ 1 (over the top) gives π. ``return_converged``: also return whether the exact
    inversion converged (its last Newton step within `EQ8_XTOL` in k²; always True for the series).
    """
    al0, a0, a_new = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (alpha_max0, a0, a_new)))
    sh, ch = sincos(0.5 * al0)
    D = planar_invariant(sh * sh, ch * ch) * safe_sqrt(safe_div(a0, a_new))
    x = D / jnp.pi
    c4 = 2.5 if variant == "article" else 1.25
    y = jnp.clip(4.0 * x - 2.0 * x**2 - x**3 - c4 * x**4, 0.0, 1.0)
    converged = jnp.ones(y.shape, bool)
    if variant == "exact":
        Ds = jax.lax.stop_gradient(D)

        def resid(mm):
            p, dp = jax.jvp(planar_invariant, (mm,), (jnp.ones_like(mm),))
            return p - Ds, dp

        root = bracketed_root(resid, y, jnp.zeros_like(y), jnp.ones_like(y), n_iter=n_iter, report_xtol=EQ8_XTOL)
        mm = root.value
        _, dp = resid(mm)
        y = jnp.clip(mm - safe_div(planar_invariant(mm) - D, jax.lax.stop_gradient(dp)), 0.0, 1.0)
        over = D >= 1.0
        y = jnp.where(over, 1.0, y)
        converged = root.converged | over
    alpha = 2.0 * jnp.arcsin(jnp.sqrt(y))
    return (alpha, converged) if return_converged else alpha
