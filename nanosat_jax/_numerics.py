"""Numerics helpers shared by the physics modules: safe arithmetic and one bracketed root search.

Safe arithmetic: `jnp.where` evaluates both branches and differentiates both, so a division by
zero or a square root of a negative number on the branch not taken still puts NaN into the
gradient. These helpers feed the untaken branch a harmless operand (the pattern of optax's
`numerics.py`).

Roots: `bracketed_root` is the scalar root search of the package (vectorized elementwise): a
safeguarded Newton (or Halley) iteration with bisection fallback inside a bracket, a fixed trip
count (so that it vectorizes and runs under `vmap`, `jit` and forward-mode autodiff alike), a
converged flag, and the implicit-function derivative instead of differentiation through the
iterations (`implicit_step`). `bracketed_secant` is its derivative-free form, for a residual
whose derivative costs several evaluations (a whole descent path under forward-mode autodiff).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

__all__ = [
    "EPS",
    "NONE",
    "Root",
    "bisect",
    "bracketed_root",
    "bracketed_secant",
    "horner_desc",
    "implicit_step",
    "nan_if_any",
    "quotient",
    "safe_div",
    "safe_sqrt",
]

NONE = 1e300
"""Marks a missing root or candidate (finite: inf arithmetic would give NaN in unused branches)."""

EPS = float(jnp.finfo(jnp.float64).eps)
"""Machine epsilon of float64, the unit of the package's rounding tolerances."""

_SG = jax.lax.stop_gradient
_ULPS = 8 * EPS  # the slack of the bracket test, relative


def safe_div(num: ArrayLike, den: ArrayLike) -> Array:
    """num/den where den ≠ 0, else 0 — with finite gradients on the untaken branch."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


@jax.custom_jvp
def quotient(num: ArrayLike, den: ArrayLike) -> Array:
    """num/den where den ≠ 0, else 0, whose derivative (dnum − q dden)/den never forms den²:
    autodiff's −num/den² underflows to 0/0 = NaN for |den| < 1e-154 even where q is tame."""
    return safe_div(num, den)


@quotient.defjvp
def _quotient_jvp(primals, tangents):
    num, den = primals
    dnum, dden = tangents
    q = safe_div(num, den)
    return q, safe_div(dnum - q * dden, den)


def safe_sqrt(x: ArrayLike) -> Array:
    """√max(x, 0) with a zero (not infinite) gradient at 0."""
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def nan_if_any(a: ArrayLike, *xs: ArrayLike) -> Array:
    """``a``, or NaN where any of ``xs`` is NaN (or where their sum is, as for inf − inf)."""
    return jnp.where(jnp.isnan(sum(xs)), jnp.nan, a)


def horner_desc(c: Sequence[float] | ArrayLike, t: ArrayLike) -> Array:
    """c[0] t^(n−1) + … + c[n−1] (coefficients highest power first)."""
    p = jnp.full_like(t, c[0])
    for ck in c[1:]:
        p = p * t + ck
    return p


class Root(NamedTuple):
    """Result of `bracketed_root`: the root and whether the search converged.

    Attributes:
        value: the root (the last iterate), same shape as the bracket.
        converged: True where the last step moved the iterate by at most ``report_xtol``
            (default ``xtol``; a Newton or Halley step, not a bisection) or the bracket shrank to it.
        aux: with ``has_aux``, the residual's auxiliary output at the last iterate it evaluated
            (a converged root's last step, at most ``xtol``, after it); else None.
    """

    value: Float[Array, "..."]
    converged: Bool[Array, "..."]
    aux: Any = None


def bisect(below: Callable[[Array], Array], lo: Float[ArrayLike, "..."], hi: Float[ArrayLike, "..."], *,
           n_iter: int) -> tuple[Array, Array]:
    """The bracket [lo, hi] around the switch of a monotone predicate after ``n_iter`` halvings.

    ``below(x)`` is True below the switch and False above it (e.g. F(x) < p for an increasing
    F). Each trip moves ``lo`` or ``hi`` to the midpoint, so the width is (hi − lo)/2^n_iter:
    60 trips take any bracket of width ≤ 4 to below 4e-18 (converged by construction). Returns
    the final (lo, hi), without gradient; a caller polishes the root with `implicit_step`.
    """
    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        b = below(mid)
        return jnp.where(b, mid, lo), jnp.where(b, hi, mid)

    lo, hi = (_SG(jnp.asarray(v, jnp.float64)) for v in jnp.broadcast_arrays(lo, hi))
    return jax.lax.fori_loop(0, n_iter, body, (lo, hi))


def bracketed_root(
    residual: Callable[[Array], tuple],
    x0: Float[ArrayLike, "..."],
    lo: Float[ArrayLike, "..."],
    hi: Float[ArrayLike, "..."],
    *,
    n_iter: int,
    xtol: float = 0.0,
    rising_lo: Callable[[Array], Array] | None = None,
    unroll: bool = False,
    probe_hi: bool = False,
    early_exit: bool = False,
    report_xtol: float | None = None,
    has_aux: bool = False,
) -> Root:
    """A root of an increasing residual in [lo, hi] by safeguarded Newton/Halley and bisection.

    ``residual(x)`` returns ``(p, dp)`` (Newton) or ``(p, dp, d2p)`` (Halley's step, cubic
    convergence for one division). Each trip moves ``lo`` to x where ``rising_lo(p)`` (default
    ``p < 0``) and ``hi`` to x elsewhere, then takes the Newton/Halley step if it lands inside
    the bracket and ``dp > 0``, else bisects. With ``xtol`` > 0 an iterate that has converged
    (a step within ``xtol``) stays.

    Rounding: the bracket is widened by a few ulps of x for the test and the step clipped into
    it. At a converged root p is rounding noise, and XLA may compute the sign test and the step
    from separately fused copies of p that round differently: a strict test then rejects the
    step and bisects away from the root, by up to half the bracket (1e-8 to 1e-3 in α_max were
    seen). With the slack a result depends on the compilation only at the ulp level.

    Args:
        residual: elementwise p(x) and its derivatives; it must not need gradients (the search
            runs on whatever it closes over as is; wrap its inputs in stop_gradient, and take
            the derivative with `implicit_step`).
        x0, lo, hi: start and bracket, broadcast together.
        n_iter: fixed number of trips (static).
        xtol: convergence tolerance on the last step (absolute, units of x).
        rising_lo: which sign of p moves ``lo`` (e.g. ``lambda p: p <= 0`` where p is flat at 0
            below the root and the smallest root is wanted).
        unroll: trips as straight-line code (XLA:CPU then keeps the state of the whole search in
            registers inside one fused kernel) instead of a `fori_loop`.
        probe_hi: trip 0 evaluates ``hi`` instead of ``x0`` and trip 1 starts from ``x0``. Where
            p(hi) is still below (no root in the bracket), ``lo`` moves to ``hi`` and the value is
            ``hi`` exactly: a caller learns that from the search itself rather than from an
            extra evaluation of the residual (which, for a costly residual, is a second copy
            of it to compile). Takes one of the ``n_iter`` trips.
        early_exit: stop once every element has converged (needs ``xtol`` > 0; a `while_loop`
            of at most ``n_iter`` trips): the cost follows the slowest element, not ``n_iter``.
            The value is the same as with all trips (a converged element stays).
        report_xtol: the step tolerance of the returned ``converged`` flag (default ``xtol``);
            it only reports, nothing stops on it. With ``xtol`` = 0 (no freezing: the value is
            every trip's) a converged Newton iterate still moves by rounding, so a flag needs a
            tolerance of its own.
        has_aux: ``residual(x)`` returns ``((p, dp, …), aux)``; `Root.aux` keeps the aux of the
            last evaluation (e.g. what a root's derivative needs, computed with the residual
            rather than by another evaluation after the search).

    Returns:
        `Root` (value, converged, aux): nothing carries a gradient.
    """
    below_fn = (lambda p: p < 0) if rising_lo is None else rising_lo
    x, lo, hi = (_SG(jnp.asarray(v, jnp.float64)) for v in jnp.broadcast_arrays(x0, lo, hi))
    x0 = x
    slack = _ULPS * jnp.maximum(jnp.abs(lo), jnp.abs(hi))  # a few ulps of the bracket's scale
    freeze = xtol > 0  # with xtol = 0 a converged step is exactly zero and leaves x as it is anyway
    flag_tol = xtol if report_xtol is None else report_xtol

    def body(i, state):
        x, lo, hi, done, flag, _ = state
        if probe_hi:
            x = jnp.where(i == 0, hi, x)
        out, aux = residual(x) if has_aux else (residual(x), None)
        p, dp = out[0], out[1]
        below = below_fn(p)
        lo = jnp.where(below, x, lo)
        hi = jnp.where(below, hi, x)
        if len(out) == 3:
            den = 2.0 * dp * dp - p * out[2]
            xn = x - safe_div(2.0 * p * dp, den)
            ok = den != 0
        else:
            xn = x - safe_div(p, dp)
            ok = dp > 0
        inside = (xn >= lo - slack) & (xn <= hi + slack) & ok
        x_new = jnp.where(inside, jnp.clip(xn, lo, hi), 0.5 * (lo + hi))
        step = jnp.abs(xn - x)
        converged = (inside & (step <= xtol)) | (hi - lo <= xtol)
        flag = (inside & (step <= flag_tol)) | (hi - lo <= flag_tol)
        if probe_hi:
            # After the probe: x0 where the bracket still holds a root, else hi (lo = hi there).
            x_new = jnp.where(i == 0, jnp.where(below, hi, x0), x_new)
            converged = converged & (i > 0) | (below & (i == 0))
            flag = flag & (i > 0) | (below & (i == 0))
        if freeze:
            x_new = jnp.where(done, x, x_new)
            flag = flag | done
            converged = converged | done
        return x_new, lo, hi, converged, flag, aux

    zeros = jnp.zeros(x.shape, bool)
    # The aux's structure and dtypes from an abstract evaluation (no residual is computed for it).
    aux0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(residual, x)[1]) if has_aux else None
    state = (x, lo, hi, zeros, zeros, aux0)
    if early_exit:
        if not freeze or unroll:
            raise ValueError("bracketed_root: early_exit needs xtol > 0 and unroll=False")
        _, state = jax.lax.while_loop(lambda c: (c[0] < n_iter) & ~jnp.all(c[1][3]),
                                      lambda c: (c[0] + 1, body(c[0], c[1])), (0, state))
    elif unroll:
        for i in range(n_iter):
            state = body(i, state)
    else:
        state = jax.lax.fori_loop(0, n_iter, body, state)
    return Root(state[0], state[4], state[5])


def bracketed_secant(
    residual: Callable[[Array], Array],
    x0: Float[ArrayLike, "..."],
    x1: Float[ArrayLike, "..."],
    lo: Float[ArrayLike, "..."],
    hi: Float[ArrayLike, "..."],
    *,
    n_iter: int,
    expand: Callable[[Array], Array],
    xtol: float = 0.0,
) -> Root:
    """A root of an increasing residual by the secant method, safeguarded in [lo, hi].

    One evaluation of ``residual(x)`` (the value only) per trip: trip 0 evaluates ``x0`` and
    steps to ``x1``; every later trip takes the secant through the last two iterates where it
    lands inside the bracket with a positive slope, else bisects, or where ``hi`` is still
    infinite steps to ``expand(x)`` (> x). p ≤ 0 moves ``lo``, p > 0 moves ``hi``. Superlinear
    (order 1.6) near a simple root; ``n_iter`` (static) trips.

    Returns `Root`: the evaluated iterate of smallest |residual| (no gradient), converged where
    the last two iterates are within ``xtol`` or the bracket is. Take the derivative with
    `implicit_step`.
    """
    x, x1, lo, hi = (_SG(jnp.asarray(v, jnp.float64)) for v in jnp.broadcast_arrays(x0, x1, lo, hi))
    slack = _ULPS * jnp.maximum(jnp.abs(lo), jnp.where(jnp.isfinite(hi), jnp.abs(hi), 0.0))

    def body(i, state):
        x, x_prev, p_prev, lo, hi, best, p_best, done = state
        p = residual(x)
        below = p <= 0
        lo, hi = jnp.where(below, x, lo), jnp.where(below, hi, x)
        better = (i == 0) | (jnp.abs(p) < p_best)
        best, p_best = jnp.where(better, x, best), jnp.where(better, jnp.abs(p), p_best)
        slope = safe_div(p - p_prev, x - x_prev)
        xn = x - safe_div(p, slope)
        inside = (slope > 0) & (xn >= lo - slack) & (xn <= hi + slack) & jnp.isfinite(xn)
        fallback = jnp.where(jnp.isfinite(hi), 0.5 * (lo + hi), expand(x))
        xn = jnp.where(i == 0, x1, jnp.where(inside, jnp.clip(xn, lo, hi), fallback))
        # Converged: a zero residual, the last step within xtol, or the bracket; then x stays
        # (a secant through two equal iterates has no slope and would bisect away).
        done = done | (p == 0) | ((i > 0) & (jnp.abs(x - x_prev) <= xtol)) | (hi - lo <= xtol)
        return jnp.where(done, x, xn), x, p, lo, hi, best, p_best, done

    zero = jnp.zeros_like(x)
    state = (x, zero, zero, lo, hi, x, jnp.full_like(x, jnp.inf), jnp.zeros(x.shape, bool))
    state = jax.lax.fori_loop(0, n_iter, body, state)
    return Root(state[5], state[7])


def implicit_step(p: Float[Array, "..."], dp: Float[Array, "..."], x: Float[Array, "..."]) -> Float[Array, "..."]:
    """x − p/dp with x and dp held constant: the implicit-function derivative of a converged root.

    ``p`` is the residual at the stopped root ``x``, computed *with* gradients with respect to
    the parameters θ; ``dp`` its derivative in x. The value polishes the root by one Newton step;
    the derivative is −(∂p/∂θ)/(∂p/∂x), autodiff never going through the iterations.
    """
    return _SG(x) - safe_div(p, _SG(dp))
