"""Roots of the energy cubic f(u) = 2(E − a u)(1 − u²) − (R² + G² − 2RG u), u = cos α (eq. 4).

f(u) = 2|a| (u − x1)(x2 − u)(u − x0) with x0 ≤ −1 ≤ x1 ≤ x2 ≤ 1 for a restoring torque (a < 0):
x1 = cos α_max, x2 = cos α_min. The roots are returned as their exact differences — A = x2 − x1,
v2 = 1 − x2, w1 = 1 + x1, w0 = 1 + x0 (≤ 0) — which keep full relative precision at small
amplitude, near α = 0 (G ≈ R) and near α = 180° (m1 → 0), where x1, x2, x0 themselves do not.

Search: safeguarded Halley/bisection (`_numerics.bracketed_root`, a fixed trip count) on the cubic
expanded about an interior point c of the libration (the initial state, or the maximum of f), then
Newton steps in the expansions about u = +1 and u = −1 whose constant terms are exactly −(R − G)²
and −(R + G)². The derivatives of the roots are implicit (dx = −∂f/∂θ / f′(x)): the last Newton
step is taken with a stopped derivative, so autodiff never goes through the iterations.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from .._numerics import EPS, NONE, bracketed_root, implicit_step, safe_div, safe_sqrt
from .._xla_cpu import materialize, uncontracted

__all__ = ["N_ROOT_ITER", "ROOT_RESIDUAL", "libration_roots", "roots_from_alpha_max"]

_SG = jax.lax.stop_gradient

N_ROOT_ITER = 6
"""Trips of the Halley/bisection search for each root. From the best of the quadratic-model
guesses, in the expansion that resolves the root, the domain sweeps (against mpmath, 12000
states) converge to rounding in 6 trips (4 left a few unconverged)."""

ROOT_RESIDUAL = 32.0
"""Convergence test of the roots, a posteriori: each searched root x, in each expansion c it is
computed in, satisfies |c(x)| ≤ ROOT_RESIDUAL · ε · Σ|c_i| |x|^i — x is an exact root of the cubic with
its coefficients perturbed by a few ulps (backward error). It holds at double roots and
separatrices, where a test on the step or on the error cannot be met. Over a sweep of the
domain (mpmath reference) converged roots reach at most 3; a search cut short, 10⁵ and more."""


def _horner(c, x):
    """c[0] + c[1] x + c[2] x² + c[3] x³ and its derivative."""
    p = ((c[3] * x + c[2]) * x + c[1]) * x + c[0]
    dp = (3.0 * c[3] * x + 2.0 * c[2]) * x + c[1]
    return p, dp


def _is_root(c, x):
    """|c(x)| within ROOT_RESIDUAL rounding errors of evaluating the cubic c at x."""
    p, _ = _horner(c, x)
    ax = jnp.abs(x)
    scale = ((jnp.abs(c[3]) * ax + jnp.abs(c[2])) * ax + jnp.abs(c[1])) * ax + jnp.abs(c[0])
    return jnp.abs(p) <= ROOT_RESIDUAL * EPS * scale


def _newton_polish(c, x):
    """One Newton step on the cubic c from the stopped x, with the implicit derivative in c."""
    x = _SG(x)
    p, dp = _horner(c, x)
    return implicit_step(p, dp, x)


def _cubic_root(c, lo, hi, guesses, n_iter):
    """Rising root of the cubic c in [lo, hi], p(lo) ≤ 0 ≤ p(hi); no gradient flows through it.

    Starts from the best candidate of ``guesses`` (the smallest Newton step |p/p′| on the rising
    side whose Newton target lies in the bracket; the middle of the bracket where none
    qualifies), then ``n_iter`` Halley/bisection trips.
    """
    c, lo, hi, guesses = jax.tree.map(_SG, (list(c), lo, hi, list(guesses)))
    x = 0.5 * (lo + hi)
    step = jnp.full_like(x, NONE)
    for g in guesses:
        g = jnp.where(jnp.abs(g) < 1e300, g, x)  # NONE marks a missing candidate
        p, dp = _horner(c, g)
        # At the ends of the bracket the step can point at a root just outside (or be 0 at a
        # falling root exactly on the end): the target must lie inside.
        sg = jnp.abs(safe_div(p, dp))
        tg = g - safe_div(p, dp)
        take = (g >= lo) & (g <= hi) & (tg >= lo) & (tg <= hi) & (dp > 0) & (sg < step)
        x, step = jnp.where(take, g, x), jnp.where(take, sg, step)

    def residual(x):
        p, dp = _horner(c, x)
        return p, dp, 6.0 * c[3] * x + 2.0 * c[2]

    # Unrolled: XLA:CPU fuses the candidate selection and all the trips into one kernel that keeps
    # its state in registers (a fori_loop moves x, lo, hi and the coefficients through memory
    # every trip). The result is materialized so that consumers share one copy of it.
    root = bracketed_root(residual, x, lo, hi, n_iter=n_iter, unroll=True)
    return materialize(root.value)[0]


def _rising_root(c):
    """Root of the quadratic part c[0] + c[1] x + c[2] x² where it rises (c[1] + 2 c[2] x ≥ 0), in
    the cancellation-free form, and the other root; NONE where there is none."""
    disc = c[1] * c[1] - 4.0 * c[2] * c[0]
    sq = safe_sqrt(disc)
    q = -0.5 * (c[1] + jnp.where(c[1] >= 0, sq, -sq))
    ra, rb = safe_div(q, c[2]), safe_div(c[0], q)
    lo_r, hi_r = jnp.minimum(ra, rb), jnp.maximum(ra, rb)
    quad = (c[2] != 0) & (disc >= 0) & (q != 0)
    rise = jnp.where(c[2] > 0, hi_r, lo_r)
    other = jnp.where(c[2] > 0, lo_r, hi_r)
    lin = (c[2] == 0) & (c[1] > 0)
    rise = jnp.where(quad, rise, jnp.where(lin, safe_div(-c[0], c[1]), NONE))
    return rise, jnp.where(quad, other, NONE)


def _flip(c):
    """Coefficients of p(−x) for the cubic p."""
    return [c[0], -c[1], c[2], -c[3]]


def _select(cond, a, b):
    return [jnp.where(cond, ai, bi) for ai, bi in zip(a, b)]


def libration_roots(
    R: Float[ArrayLike, "..."],
    G: Float[ArrayLike, "..."],
    a: Float[ArrayLike, "..."],
    Ep: Float[ArrayLike, "..."],
    Em: Float[ArrayLike, "..."],
    cdn: Sequence[Float[ArrayLike, "..."]],
    onemc: Float[ArrayLike, "..."],
    onepc: Float[ArrayLike, "..."],
    feasible: Bool[ArrayLike, "..."],
    rmg: Float[ArrayLike, "..."] | None = None,
    rpg: Float[ArrayLike, "..."] | None = None,
    cv1: Float[ArrayLike, "..."] | None = None,
    cw1: Float[ArrayLike, "..."] | None = None,
    *,
    n_iter: int = N_ROOT_ITER,
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Bool[Array, "..."]]:
    """(A, v2, w1, w0, converged) of the libration around an interior point c, from the cubic expanded there.

    ``cdn``: coefficients of f(c + d) in d (constant first); ``Ep`` = E − a, ``Em`` = E + a,
    ``onemc`` = 1 − c, ``onepc`` = 1 + c, all exact. Where not ``feasible`` (f(c) ≤ 0: no motion)
    the amplitude is zero at c. ``rmg``, ``rpg``, ``cv1``, ``cw1``: R − G, R + G, 4Ep − 2RG and
    4Em + 2RG where the caller has them more accurately than from R, G, E (the initial state:
    G = R cos α0 + ω⊥ sin α0 rounds away a small R ∓ G). ``converged``: every root passes the
    ROOT_RESIDUAL test after ``n_iter`` search trips (True where not ``feasible``: nothing to
    search; False for NaN input).
    """
    rmg = R - G if rmg is None else rmg
    rpg = R + G if rpg is None else rpg
    cv1 = 4.0 * Ep - 2.0 * R * G if cv1 is None else cv1
    cw1 = 4.0 * Em + 2.0 * R * G if cw1 is None else cw1
    # One copy of the coefficients for the searches, the polish and the convergence test: XLA
    # otherwise recomputes them inside each consumer's kernel, rounding each copy its own way
    # (with or without FMA), and a root would be tested against a cubic a few (or, where a
    # coefficient is a difference such as R + G, thousands of) ulps away from the one it was
    # found on: whether a draw converged would depend on the fusion around the call.
    # `uncontracted`, not `lax.optimization_barrier`, which XLA:CPU drops before fusion.
    a, Ep, Em, onemc, onepc, rmg, rpg, cv1, cw1, *cdn = uncontracted(a, Ep, Em, onemc, onepc, rmg, rpg, cv1, cw1, *cdn)
    # Expansions about u = +1 (v = 1 − u) and u = −1 (w = 1 + u): exact constant terms.
    cv = [-(rmg**2), cv1, 4.0 * a - 2.0 * Ep, -2.0 * a]
    cw = [-(rpg**2), cw1, -4.0 * a - 2.0 * Em, 2.0 * a]
    # Starting guesses: the rising roots of the quadratic models about c (the cubic term is small
    # near c) and about the poles (near a pole, where the c-model misses the root), and of the
    # linear model about c.
    F0, F1 = cdn[0], cdn[1]
    fl = _flip(cdn)
    pw, w0g = _rising_root(cw)
    pv, _ = _rising_root(cv)
    g1 = [_rising_root(cdn)[0], pw - onepc, jnp.where(F1 > 0, safe_div(-F0, F1), NONE)]
    g2 = [_rising_root(fl)[0], pv - onemc, jnp.where(F1 < 0, safe_div(F0, F1), NONE)]
    # Near the separatrix x1 and x0 crowd u = −1 (m1 → 0): the expansion about c cannot resolve
    # the pair (its values there are rounding noise), the one about u = −1 can. Where the
    # quadratic part of that expansion (convex there) puts x1 much nearer to x0 than to c, and
    # that model holds (|c3 w| ≪ c2), x1 is sought in w = 1 + u.
    pole1 = ((cw[2] > 0) & (w0g <= 0) & (pw >= 0) & (4.0 * (pw - w0g) < onepc - pw)
             & (4.0 * jnp.abs(cw[3]) * pw < cw[2]))
    zero1, zero2 = jnp.zeros_like(onepc), jnp.zeros_like(onemc)
    t1 = _cubic_root(_select(pole1, cw, cdn), jnp.where(pole1, zero1, -onepc),
                     jnp.where(pole1, onepc, zero1), [jnp.where(pole1, onepc + g, g) for g in g1], n_iter)
    # x2 about c (as −d in the mirrored cubic: an increasing bracket), also near u = +1: the roots
    # crowding it are x2 and x1, on both sides of c, which the expansion about c resolves.
    t2 = _cubic_root(_flip(cdn), -onemc, zero2, g2, n_iter)
    d1 = jnp.where(feasible, jnp.where(pole1, t1 - onepc, t1), 0.0)
    d2 = jnp.where(feasible, -t2, 0.0)
    # Last (implicit) Newton steps: about c for d1, d2 (A), then in the pole expansion where the
    # pole is nearer than the centre (relative precision of 1 + x1 and 1 − x2; elsewhere the
    # local form is the worse-conditioned one: another root lies closer to the pole than this).
    d1 = jnp.where(pole1, d1, jnp.clip(_newton_polish(cdn, d1), -onepc, 0.0))
    d2 = jnp.clip(_newton_polish(cdn, d2), 0.0, onemc)
    v2 = onemc - d2
    w1 = onepc + d1
    pol = lambda cc, x, hi: jnp.clip(_newton_polish(cc, jnp.clip(_newton_polish(cc, x), 0.0, hi)), 0.0, hi)  # noqa: E731
    near2 = v2 < d2
    v2 = jnp.where(near2, pol(cv, v2, onemc), v2)
    near1 = pole1 | (w1 < -d1)
    w1 = jnp.where(near1, pol(cw, w1, onepc), w1)
    d1 = jnp.where(pole1, w1 - onepc, d1)
    # Where 1 − x2 was polished about u = 1 (1 + x1 about u = −1), A is taken from it: the value
    # agrees to rounding, and its derivative is that of the expansion which resolves the root
    # (about u0 it loses ~ε/|R ∓ G|, and where 1 + x1 < ε·(1 + u0) d1 is clipped at −(1 + u0),
    # which drops the derivative of 1 + x1).
    amp = jnp.where(near2, onemc - v2, d2) - jnp.where(near1, w1 - onepc, d1)
    # Third root: from the product of the roots in w, w0 w1 w2 = (R + G)²/(2a) (exact relative
    # precision, no iteration) — but where 1 + x1 vanishes (a root at u = −1: G = −R exactly, or
    # planar rotation over the top) w1 is only rounding noise, and the product would put w0 at
    # that root too (x0 = −1, m1 = 0: a wrong separatrix). There, and for the placeholder, w0 comes
    # from the sum w0 + w1 + w2 = 2 + Em/a, polished in w; the sum's absolute error (~ulp·|w0|)
    # is what decides whether w1 is noise.
    w2 = amp + w1
    w0 = jnp.minimum(safe_div(Em, a) - w1 + v2, 0.0)
    for _ in range(2):
        w0 = jnp.minimum(_newton_polish(cw, w0), 0.0)
    prod = feasible & (w1 > 1e-150) & (w1 >= EPS * jnp.abs(w0))
    # Where w1 was polished in w it is a root of cw, (R + G)² = w1 (cw1 + c2 w1 + c3 w1²), and the
    # product is taken with that factor cancelled: the same value to rounding, but its derivative
    # no longer subtracts 2 d(R + G)/(R + G) and dw1/w1, each ~1/|R + G| (ε/|R + G| lost).
    w0p = safe_div(jnp.where(near1, cw[1] + (cw[2] + cw[3] * w1) * w1, rpg**2),
                   2.0 * a * jnp.where(prod, jnp.where(near1, 1.0, w1) * w2, 1.0))
    w0 = jnp.where(prod, jnp.minimum(w0p, 0.0), w0)
    # Each searched root in the expansions it was computed in (d1, d2 about c; w1 in w; v2 in v),
    # and w0 where it was polished in w. The product form is no search: w0 from it is as accurate
    # as w1, w2 and R + G are; how well it satisfies cw (whose linear coefficient rounds apart
    # from w1 w2) is not a question of convergence.
    converged = ~feasible | (_is_root(cdn, d1) & _is_root(cdn, d2) & _is_root(cw, w1) & _is_root(cv, v2)
                             & (prod | _is_root(cw, w0)))
    return (*materialize(amp, v2, w1, w0), converged)


def roots_from_alpha_max(
    sh: Float[ArrayLike, "..."], ch: Float[ArrayLike, "..."], R: Float[ArrayLike, "..."], G: Float[ArrayLike, "..."], a: Float[ArrayLike, "..."]
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """(A, v2, w1, d10, E − a) of the libration with α_max given by sh, ch = sin, cos(α_max/2), R, G, a fixed.

    E = a x1 + (R² + G² − 2RG x1)/(2 sin²α_max); f(u)/(u − x1) is an exact quadratic in
    d = u − x1, whose roots A and −(x1 − x0) are taken in the cancellation-free form. An α_max
    below the steady-coning angle (f′(x1) < 0: the angle would be an α_min) gives zero amplitude.
    """
    v1, w1 = 2.0 * sh * sh, 2.0 * ch * ch
    near0 = v1 <= w1
    s2 = jnp.maximum(v1 * w1, 1e-300)
    RG = R * G
    P = jnp.where(RG >= 0, (R - G) ** 2 + 2.0 * RG * v1, (R + G) ** 2 - 2.0 * RG * w1)
    # (R − G x1)(G − R x1), expanded about the nearer pole.
    rg = jnp.where(near0, ((R - G) + G * v1) * ((G - R) + R * v1), ((R + G) - G * w1) * ((G + R) - R * w1))
    q0 = jnp.maximum(-a * s2 + rg / s2, 0.0)  # f′(x1)/2
    half_p = P / (2.0 * s2)
    q1 = 2.0 * a * jnp.where(near0, 1.0 - v1, w1 - 1.0) - half_p  # 3a x1 − E
    # a d² + q1 d + q0 = 0: roots A ≥ 0 and −(x1 − x0) ≤ 0.
    sq = jnp.sqrt(q1 * q1 - 4.0 * a * q0)
    t = -0.5 * (q1 + jnp.where(q1 >= 0, sq, -sq))
    r1, r2 = safe_div(t, a), safe_div(q0, t)
    amp = jnp.maximum(jnp.maximum(r1, r2), 0.0)
    # x0 ≤ −1 (d10 ≥ 1 + x1 = w1); rounding of the quadratic's root can put it a few ulp above.
    d10 = jnp.maximum(-jnp.minimum(r1, r2), w1)
    Ep = -a * v1 + half_p
    cv = [-((R - G) ** 2), 4.0 * Ep - 2.0 * RG, 4.0 * a - 2.0 * Ep, -2.0 * a]
    v2 = jnp.clip(v1 - amp, 0.0, v1)
    v2 = jnp.clip(_newton_polish(cv, v2), 0.0, v1)
    return amp, v2, w1, d10, Ep
