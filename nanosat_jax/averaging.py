"""Closed-form angle-of-attack oscillation, period averages and the action invariant (eqs. 4–8).

Conventions (see docs/physics.md). With u = cos α the energy integral (eq. 4) reads

    u̇² = f(u) = 2(E − a u)(1 − u²) − (R² + G² − 2 R G u) = 2|a| (u − x1)(x2 − u)(u − x0),

x0 ≤ −1 ≤ x1 ≤ x2 ≤ 1 for a restoring torque (a < 0). x1 = cos α_max, x2 = cos α_min.
Parameter m = k² = (x2 − x1)/(x2 − x0) (scipy's convention), m1 = 1 − m = (x1 − x0)/(x2 − x0),
η = (x2 − x0)/2, γ = √(−a η), period of α T = 2K(m)/γ, and (eq. 5)

    cos α(t) = x1 + A cn²(γ(t − t0) + K; m) = x1 + A m1 sn²(τ)/dn²(τ),  τ = γ(t − t0), A = x2 − x1.

Everything is built on :class:`Oscillation`, which stores the roots *and their exact differences*
(A = x2 − x1, 1 − x2, 1 + x1, x1 − x0, 1 + x0): the difference formulas keep full relative precision
at small amplitude, near α = 0 (G ≈ R) and near α = 180° (k → 1), where x1, x2, x0 themselves do
not. The public functions of the motion constants (R, G, a, E) are thin wrappers around
``Oscillation.from_constants``. Given only E, the amplitude is ill-conditioned below ~1e-3 rad
(E carries it as a difference of order a α²): use ``Oscillation.from_initial_state`` or
``Oscillation.from_alpha_max`` there, which never form E.

Domain (no NaN anywhere, finite gradients):
- ``stabilized`` is False where a ≥ 0 (no restoring torque) or where α reaches 180° (1 + x1 = 0:
  planar rotation over the top, or G = −R with the axis passing through the anti-flow direction).
  Then α_max = π. For a ≥ 0 the other outputs are placeholders: period = inf, ⟨cos^i α⟩ the
  isotropic-tumbling values 1/(i + 1) (i even) / 0 (i odd), J = 0. For a < 0 with α reaching π the
  u-motion formulas stay exact (period, averages, J).
- NaN in any input gives NaN out (α_max, β̄, period, J), with ``stabilized`` True there: it is
  False only for a real a ≥ 0 or a real motion over the top, so a NaN never counts as tumbling.
  Angles (α0, α_max) outside [0, π] are a ValueError where concrete.
- Gradients are discontinuous where the set {G = R} is crossed (J has a kink −(π/2)|G − R|).

Roots: safeguarded Newton/bisection with a fixed trip count on the cubic expanded about an interior
point of the libration (the initial state or the maximum of f), then Newton steps in the expansions
about u = +1 and u = −1 whose constant terms are exactly −(R − G)² and −(R + G)². Gradients of
roots are implicit (dx = −∂f/∂θ / f′(x)): the last Newton step is taken with a stop-gradient
derivative, so autodiff never goes through the iterations.
"""

from __future__ import annotations

import functools
from typing import Callable, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from .elliptic import _horner_desc, _k_e_series, ellipj, elliprj

Scalar = Float[ArrayLike, "..."]

_SG = jax.lax.stop_gradient
_N_ROOT_ITER = 6
"""Fixed trip count of the bracketed Halley/bisection root search (see ``_bracketed_root``). From
the best of the quadratic-model guesses, in the expansion that resolves the root, the domain
sweeps (against mpmath, 12000 states) converge to rounding in 6 steps (4 left a few unconverged);
24 Newton steps were used before."""
_NONE = 1e300
"""Marks a missing root or candidate (finite: inf arithmetic would give NaN in unused branches)."""
N_GAUSS = 32
"""Gauss–Legendre nodes on θ ∈ [0, π/2] for ⟨cos^i α⟩ (m < ½) and the small-amplitude action."""
N_MAPPED = 32
"""Gauss–Legendre nodes on each half of θ ∈ [0, π/2] (sinh-mapped) for averages of any fn(α)."""
_A_QUAD = 0.1
"""Below this amplitude A = x2 − x1 (and m < ½) the action uses quadrature (eq. 7 cancels)."""

_GL_X, _GL_W = np.polynomial.legendre.leggauss(N_GAUSS)
_THETA = (np.pi / 4) * (_GL_X + 1.0)
_THETA_W = (np.pi / 4) * _GL_W
_SIN2 = np.sin(_THETA) ** 2
_COS2 = np.cos(_THETA) ** 2
_GLM_X, _GLM_W = np.polynomial.legendre.leggauss(N_MAPPED)
_T, _T_W = 0.5 * (_GLM_X + 1.0), 0.5 * _GLM_W  # Gauss–Legendre on t ∈ (0, 1)
_B_MIN = 1e-6
"""Smallest resolved distance (rad) of a singularity from the end of θ ∈ [0, π/2]; a closer one
(1 − cos α_min < ~1e-12 A) leaves an error of order its distance squared."""


def _materialize(*xs):
    """The arrays ``xs`` unchanged, computed once: a fusion barrier that XLA:CPU keeps.

    XLA fuses a cheap-looking producer into every consumer kernel, so a shared intermediate (a
    sine, a root) is recomputed, with everything it depends on, in each of them; it also drops
    ``lax.optimization_barrier`` on CPU. A loop's results are materialized: this passes ``xs``
    through two trips of a loop whose body XLA cannot prove to be the identity (a select on the
    trip index). Values and derivatives (forward and reverse) are those of the identity.
    """
    if not xs:
        return xs
    body = lambda i, c: tuple(jnp.where(i >= 0, v, -v) for v in c)
    return jax.lax.fori_loop(0, 2, body, tuple(jnp.asarray(v) for v in xs))


# Sine and cosine (Cephes sin.c: minimax on |r| ≤ π/4, ~1e-16 relative) and arctangent (Cephes
# atan.c: rational on |x| ≤ 0.66) by polynomials in jnp operations: XLA:CPU evaluates its own sin,
# cos and atan2 by scalar libm calls (~20–70 ns a sample), these vectorize (~3 ns).
_SIN_P = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
          -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_P = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
          2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)
# π/2 = _PIO2_1 + _PIO2_2 + _PIO2_3 (Cephes' π/4 split, doubled: j · _PIO2_1 is exact for j < 2^29).
_PIO2_1, _PIO2_2, _PIO2_3 = 1.57079625129699707031, 7.54978941586159635336e-8, 5.39030285815811905290e-15
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (1.0, 2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_MOREBITS = 6.123233995736765886130e-17  # π/2 − fl(π/2)
_TAN_PI8 = 0.41421356237309504880


@jax.custom_jvp
def _sincos(x):
    """(sin x, cos x) by Cody–Waite reduction to |r| ≤ π/4 and Cephes' polynomials, vectorizable.

    ~1 ulp for |x| < 1e8 (the reduction loses digits beyond, as the argument's own rounding
    does); finite for every finite x. Derivatives: (cos, −sin) exactly.
    """
    x = jnp.asarray(x, jnp.float64)
    j = jnp.round(x * (2.0 / np.pi))
    r = ((x - j * _PIO2_1) - j * _PIO2_2) - j * _PIO2_3
    r = jnp.clip(r, -0.8, 0.8)  # only ever active where |x| is too large to reduce (finite output)
    z = r * r
    s = r + r * z * _horner_desc(_SIN_P, z)
    c = 1.0 - 0.5 * z + z * z * _horner_desc(_COS_P, z)
    q = j - 4.0 * jnp.floor(0.25 * j)  # quadrant 0…3
    odd, neg_s = (q == 1.0) | (q == 3.0), q >= 2.0
    neg_c = (q == 1.0) | (q == 2.0)
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    return jnp.where(neg_s, -sin, sin), jnp.where(neg_c, -cos, cos)


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos(x)
    return (s, c), (c * dx, -s * dx)


def _half_angle(om, op):
    """2 arctan2(√om, √op) for om, op ≥ 0 (the angle α from 1 − cos α and 1 + cos α), in [0, π].

    Reduced to |x| ≤ tan(π/8) (one division) and Cephes' rational arctangent (another): ~1 ulp,
    vectorizable, unlike jnp.arctan2 on XLA:CPU.
    """
    s, c = _safe_sqrt(om), _safe_sqrt(op)
    swap = s > c  # θ = π/2 − arctan(c/s)
    lo, hi = jnp.where(swap, c, s), jnp.where(swap, s, c)  # selects, not min/max: exact ties
    mid = lo > _TAN_PI8 * hi  # arctan(lo/hi) = π/4 + arctan((lo − hi)/(lo + hi))
    x = _safe_div(jnp.where(mid, lo - hi, lo), jnp.where(mid, lo + hi, hi))
    z = x * x
    t = x + x * (z * _horner_desc(_ATAN_P, z) / _horner_desc(_ATAN_Q, z))
    t = jnp.where(mid, (np.pi / 4 + 0.5 * _MOREBITS) + t, t)
    return 2.0 * jnp.where(swap, (np.pi / 2 - t) + _MOREBITS, t)


def _safe_div(num, den):
    """num/den where den ≠ 0, else 0 — with finite gradients on the untaken branch."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _safe_sqrt(x):
    """√max(x, 0) with a zero (not infinite) gradient at 0."""
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def _horner(c, x):
    """c[0] + c[1] x + c[2] x² + c[3] x³ and its derivative."""
    p = ((c[3] * x + c[2]) * x + c[1]) * x + c[0]
    dp = (3.0 * c[3] * x + 2.0 * c[2]) * x + c[1]
    return p, dp


def _pole_root(c):
    """Smallest positive root of the quadratic part c[0] + c[1] x + c[2] x² of a pole expansion.

    The distance from the pole to the nearest root when that is small (the cubic term is then
    negligible); only a starting guess, 0 where there is none.
    """
    b, q = c[1], c[2]
    sq = _safe_sqrt(b * b - 4.0 * q * c[0])
    t = -0.5 * (b + jnp.where(b >= 0, sq, -sq))
    r1, r2 = _safe_div(t, q), _safe_div(c[0], t)
    # A root exactly at the pole (planar motion, R ± G = 0) is x0 or x2 itself, not the one sought.
    r1, r2 = jnp.where(r1 > 0, r1, jnp.inf), jnp.where(r2 > 0, r2, jnp.inf)
    r = jnp.minimum(r1, r2)
    return jnp.where(jnp.isfinite(r), r, 0.0)


def _implicit_newton(c, x):
    """One Newton step x − p(x)/p′(x) with p′ held constant.

    Polishes a converged root and gives it the implicit-function derivative −(∂p/∂θ)/p′(x)
    with respect to the coefficients c (x itself enters stopped).
    """
    x = _SG(x)
    p, dp = _horner(c, x)
    return x - _safe_div(p, _SG(dp))


def _bracketed_root(c, lo, hi, guesses, n_iter=None):
    """Root of the cubic c in [lo, hi], p(lo) ≤ 0 ≤ p(hi), by Halley's method with bisection fallback.

    The sought root is a rising one. Starts from the best candidate of ``guesses`` (see below;
    the middle of the bracket where none qualifies), then a fixed number ``n_iter`` of steps
    (default ``_N_ROOT_ITER``). No gradient flows through it.
    """
    c, lo, hi, guesses = jax.tree.map(_SG, (list(c), lo, hi, list(guesses)))
    x = 0.5 * (lo + hi)
    step = jnp.full_like(x, _NONE)
    for g in guesses:
        g = _SG(g)
        g = jnp.where(jnp.abs(g) < 1e300, g, x)  # _NONE marks a missing candidate
        p, dp = _horner(c, g)
        # The candidate with the smallest Newton step |p/p′| (the estimated distance to the root)
        # on the rising side (p′ > 0) whose Newton target lies in the bracket: at its ends the
        # step can point at a root just outside (or be 0 at a falling root exactly on the end).
        sg = jnp.abs(_safe_div(p, dp))
        tg = g - _safe_div(p, dp)
        take = (g >= lo) & (g <= hi) & (tg >= lo) & (tg <= hi) & (dp > 0) & (sg < step)
        x, step = jnp.where(take, g, x), jnp.where(take, sg, step)

    def body(_, state):
        x, lo, hi = state
        p, dp = _horner(c, x)
        below = p < 0
        lo = jnp.where(below, x, lo)
        hi = jnp.where(below, hi, x)
        # Halley's step (cubic convergence, one division like Newton's).
        den = 2.0 * dp * dp - p * (6.0 * c[3] * x + 2.0 * c[2])
        xn = x - _safe_div(2.0 * p * dp, den)
        inside = (xn >= lo) & (xn <= hi) & (den != 0)
        return jnp.where(inside, xn, 0.5 * (lo + hi)), lo, hi

    # Unrolled steps with a single (materialized) result: XLA:CPU fuses the candidate selection and
    # all the steps into one kernel that keeps its state in registers (a fori_loop moved x, lo, hi
    # and the coefficients through memory every trip: 1.07× for the closed form). The barrier
    # matters: without it the root is recomputed in each consumer's kernel, and the copies round
    # differently (α_max changed by up to 1e-3 rad).
    state = (x, lo, hi)
    for i in range(_N_ROOT_ITER if n_iter is None else n_iter):
        state = body(i, state)
    return _materialize(state[0])[0]


def _rising_root(c):
    """Root of the quadratic part c[0] + c[1] x + c[2] x² where it rises (c[1] + 2 c[2] x ≥ 0), in
    the cancellation-free form, and the other root; _NONE where there is none."""
    disc = c[1] * c[1] - 4.0 * c[2] * c[0]
    sq = _safe_sqrt(disc)
    q = -0.5 * (c[1] + jnp.where(c[1] >= 0, sq, -sq))
    ra, rb = _safe_div(q, c[2]), _safe_div(c[0], q)
    lo_r, hi_r = jnp.minimum(ra, rb), jnp.maximum(ra, rb)
    quad = (c[2] != 0) & (disc >= 0) & (q != 0)
    rise = jnp.where(c[2] > 0, hi_r, lo_r)
    other = jnp.where(c[2] > 0, lo_r, hi_r)
    lin = (c[2] == 0) & (c[1] > 0)
    rise = jnp.where(quad, rise, jnp.where(lin, _safe_div(-c[0], c[1]), _NONE))
    return rise, jnp.where(quad, other, _NONE)


def _flip(c):
    """Coefficients of p(−x) for the cubic p."""
    return [c[0], -c[1], c[2], -c[3]]


def _select(cond, a, b):
    return [jnp.where(cond, ai, bi) for ai, bi in zip(a, b)]


@functools.lru_cache(maxsize=None)
def _moment_chebyshev(n: int, centred: bool) -> np.ndarray:
    """Chebyshev coefficients in t = 4m − 1, m ∈ [0, ½], of the period averages (weight
    1/√(1 − m sin²θ) on θ ∈ [0, π/2]) ⟨y^j⟩, y = cos²θ (``centred`` False) or ⟨z^j⟩, z = 2y − 1 =
    cos 2θ (True), j = 1…n: rows j − 1, trailing zeros dropped.

    ⟨y^j⟩ = (½)_j/j! · F(j + 1)/F(1), F(c) = ₂F₁(½, ½; c; m) = Σ_k (½)_k² m^k/((c)_k k!) (termwise
    from the binomial series of the weight), summed in long double at Chebyshev points (positive
    terms, ≤ 2^−k), and ⟨z^j⟩ from those by the binomial sum (its cancellation stays far below
    double precision there). The singularity at m = 1 makes the coefficients fall by ≈ 5.8 a degree.
    """
    pts = 64
    pi = np.longdouble("3.14159265358979323846264338327950288")
    theta = pi * (np.arange(pts, dtype=np.longdouble) + np.longdouble(0.5)) / pts
    t = np.cos(theta)  # Chebyshev points of the first kind, in long double
    m = (t + 1) / 4

    def hyp(c):
        term, total = np.ones_like(m), np.ones_like(m)
        for k in range(120):
            term = term * (k + np.longdouble(0.5)) ** 2 / ((c + k) * (k + 1)) * m
            total = total + term
        return total

    f1, pref, y = hyp(1), np.longdouble(1), [np.ones_like(m)]
    for j in range(1, n + 1):
        pref = pref * (j - np.longdouble(0.5)) / j
        y.append(pref * hyp(j + 1) / f1)
    if centred:
        from math import comb

        y = [sum(comb(j, r) * np.longdouble(2) ** r * (-1) ** (j - r) * y[r] for r in range(j + 1)) for j in range(n + 1)]
    # Interpolation at the points by the discrete cosine transform, summed in long double: the
    # coefficients carry ~1e-19 of noise (a float64 least-squares fit left ~1e-16, above the
    # truncation threshold, so all 64 were kept), and those below 1e-17 are dropped (~20 remain).
    cosk = np.cos(np.arange(pts, dtype=np.longdouble)[:, None] * theta[None, :])
    c = np.array([(2 * (cosk @ v)) / pts for v in y[1:]]).reshape(n, pts)
    c[:, 0] /= 2
    c = c.astype(np.float64)
    keep = int(np.flatnonzero(np.max(np.abs(c), axis=0) > 1e-17).max()) + 1 if n else 1
    return c[:, :keep]


@functools.lru_cache(maxsize=None)
def _moment_monomial(n: int, centred: bool) -> tuple:
    """The rows of ``_moment_chebyshev`` as monomial coefficients in t, highest power first.

    Converted in long double; the monomial coefficients' absolute sum equals the Chebyshev one to
    1 % (the series decay by ≈ 5.8 a degree), so Horner's rule is as well conditioned as
    Clenshaw's recurrence, at two operations a term instead of three.
    """
    from numpy.polynomial import chebyshev

    rows = _moment_chebyshev(n, centred)
    return tuple(tuple(float(v) for v in chebyshev.cheb2poly(r.astype(np.longdouble))[::-1]) for r in rows)


def _moments_small_m(m, n, centred):
    """[⟨y^1⟩ … ⟨y^n⟩] (or of z) for m ∈ [0, ½] by Horner's rule in t = 4m − 1 (finite for any m)."""
    t = jnp.clip(4.0 * m - 1.0, -1.0, 1.0)
    out = []
    for row in _moment_monomial(n, centred):
        p = jnp.full_like(t, row[0])
        for ck in row[1:]:
            p = p * t + ck
        out.append(p)
    return out


def _nan_if_any(a, *xs):
    """``a``, or NaN where any of ``xs`` is NaN (or where their sum is, as for inf − inf)."""
    return jnp.where(jnp.isnan(sum(xs)), jnp.nan, a)


def _check_angle(name, x):
    """ValueError if a concrete angle lies outside [0, π] (NaN passes: it propagates to NaN)."""
    if isinstance(x, jax.core.Tracer):
        return
    v = np.asarray(x)
    bad = (v < 0) | (v > np.pi)
    if np.any(bad):
        raise ValueError(f"{name} must lie in [0, π] rad, got {v[bad].ravel()[:3].tolist()}")


class Oscillation(eqx.Module):
    """One libration of u = cos α between x1 = cos α_max and x2 = cos α_min (eqs. 4, 5).

    Fields (SI units, s⁻¹ and s⁻²): the constants ``R``, ``G``, ``a``; the roots ``x1``, ``x2``,
    ``x0`` and their exact differences ``amp`` = x2 − x1, ``v2`` = 1 − x2, ``w1`` = 1 + x1,
    ``d10`` = x1 − x0, ``w0`` = 1 + x0 (≤ 0); the parameter ``m`` = k², ``m1`` = 1 − m, ``eta``,
    ``gamma`` = √(−a η), ``rf`` = R_F(0, m1, 1) = K(m) and ``rd`` = R_D(0, m1, 1) (computed once,
    shared by the period, averages and action), ``restoring`` (a < 0) and ``stabilized`` (a < 0
    and α_max < π). Where
    a ≥ 0 the other fields describe a placeholder oscillation computed with a = −1.
    """

    R: Float[Array, "..."]
    G: Float[Array, "..."]
    a: Float[Array, "..."]
    x1: Float[Array, "..."]
    x2: Float[Array, "..."]
    x0: Float[Array, "..."]
    amp: Float[Array, "..."]
    v2: Float[Array, "..."]
    w1: Float[Array, "..."]
    d10: Float[Array, "..."]
    w0: Float[Array, "..."]
    m: Float[Array, "..."]
    m1: Float[Array, "..."]
    eta: Float[Array, "..."]
    gamma: Float[Array, "..."]
    rf: Float[Array, "..."]
    rd: Float[Array, "..."]
    restoring: Bool[Array, "..."]
    stabilized: Bool[Array, "..."]

    # ----------------------------------------------------------------- constructors
    @classmethod
    def _from_cubic(cls, R, G, a, a_ok, Ep, Em, cdn, onemc, onepc, feasible, rmg=None, rpg=None, cv1=None, cw1=None):
        """Roots from the cubic expanded about an interior point c (coefficients ``cdn``).

        ``Ep`` = E − a, ``Em`` = E + a, ``onemc`` = 1 − c, ``onepc`` = 1 + c, all exact.
        Where not ``feasible`` (f(c) ≤ 0: no motion) the oscillation has zero amplitude at c.
        ``rmg``, ``rpg``, ``cv1``, ``cw1``: R − G, R + G, 4Ep − 2RG and 4Em + 2RG where the caller
        has them more accurately than from R, G, E (the initial state: G = R cos α0 + ω⊥ sin α0
        rounds away a small R ∓ G).
        """
        rmg = R - G if rmg is None else rmg
        rpg = R + G if rpg is None else rpg
        cv1 = 4.0 * Ep - 2.0 * R * G if cv1 is None else cv1
        cw1 = 4.0 * Em + 2.0 * R * G if cw1 is None else cw1
        # Expansions about u = +1 (v = 1 − u) and u = −1 (w = 1 + u): exact constant terms.
        cv = [-(rmg**2), cv1, 4.0 * a - 2.0 * Ep, -2.0 * a]
        cw = [-(rpg**2), cw1, -4.0 * a - 2.0 * Em, 2.0 * a]
        # Starting guesses (see _bracketed_root): the rising roots of the quadratic models about c
        # (the cubic term is small near c) and about the poles (near a pole, where the c-model
        # misses the root), and of the linear model about c.
        F0, F1 = cdn[0], cdn[1]
        fl = _flip(cdn)
        pw, w0g = _rising_root(cw)
        pv, _ = _rising_root(cv)
        g1 = [_rising_root(cdn)[0], pw - onepc, jnp.where(F1 > 0, _safe_div(-F0, F1), _NONE)]
        g2 = [_rising_root(fl)[0], pv - onemc, jnp.where(F1 < 0, _safe_div(F0, F1), _NONE)]
        # Near the separatrix x1 and x0 crowd u = −1 (m1 → 0): the expansion about c cannot resolve
        # the pair (its values there are rounding noise), the one about u = −1 can. Where the
        # quadratic part of that expansion (convex there) puts x1 much nearer to x0 than to c, and
        # that model holds (|c3 w| ≪ c2), x1 is sought in w = 1 + u.
        pole1 = ((cw[2] > 0) & (w0g <= 0) & (pw >= 0) & (4.0 * (pw - w0g) < onepc - pw)
                 & (4.0 * jnp.abs(cw[3]) * pw < cw[2]))
        zero1, zero2 = jnp.zeros_like(onepc), jnp.zeros_like(onemc)
        t1 = _bracketed_root(_select(pole1, cw, cdn), jnp.where(pole1, zero1, -onepc),
                             jnp.where(pole1, onepc, zero1), 
                             [jnp.where(pole1, onepc + g, g) for g in g1])
        # x2 about c (as −d in the mirrored cubic: an increasing bracket), also near u = +1: the
        # roots crowding it are x2 and x1, on both sides of c, which the expansion about c resolves.
        t2 = _bracketed_root(_flip(cdn), -onemc, zero2, g2)
        d1 = jnp.where(feasible, jnp.where(pole1, t1 - onepc, t1), 0.0)
        d2 = jnp.where(feasible, -t2, 0.0)
        # Last (implicit) Newton steps: about c for d1, d2 (A), then in the pole expansion where the
        # pole is nearer than the centre (relative precision of 1 + x1 and 1 − x2; elsewhere the
        # local form is the worse-conditioned one: another root lies closer to the pole than this).
        d1 = jnp.where(pole1, d1, jnp.clip(_implicit_newton(cdn, d1), -onepc, 0.0))
        d2 = jnp.clip(_implicit_newton(cdn, d2), 0.0, onemc)
        v2 = onemc - d2
        w1 = onepc + d1
        pol = lambda cc, x, hi: jnp.clip(_implicit_newton(cc, jnp.clip(_implicit_newton(cc, x), 0.0, hi)), 0.0, hi)
        v2 = jnp.where(v2 < d2, pol(cv, v2, onemc), v2)
        w1 = jnp.where(pole1 | (w1 < -d1), pol(cw, w1, onepc), w1)
        d1 = jnp.where(pole1, w1 - onepc, d1)
        amp = d2 - d1
        # Third root: from the product of the roots in w, w0 w1 w2 = (R + G)²/(2a) (exact relative
        # precision, no iteration); where 1 + x1 vanishes (a root at u = −1), or for the
        # placeholder, from their sum w0 + w1 + w2 = 2 + Em/a, polished in w.
        w2 = amp + w1
        prod = feasible & (w1 > 1e-150)
        w0p = _safe_div(rpg**2, 2.0 * a * jnp.where(prod, w1 * w2, 1.0))
        w0 = jnp.minimum(_safe_div(Em, a) - w1 + v2, 0.0)
        for _ in range(2):
            w0 = jnp.minimum(_implicit_newton(cw, w0), 0.0)
        w0 = jnp.where(prod, jnp.minimum(w0p, 0.0), w0)
        amp, v2, w1, w0 = _materialize(amp, v2, w1, w0)
        return cls._assemble(R, G, a, a_ok, amp, v2, w1, w1 - w0, w0)

    @classmethod
    def _assemble(cls, R, G, a, a_ok, amp, v2, w1, d10, w0):
        # The constructors put NaN into a for any NaN input; the root searches' selects and clips
        # would turn it into a plausible root, so the roots are NaN there.
        nan_in = jnp.isnan(a)
        amp, v2, w1, d10, w0 = (jnp.where(nan_in, jnp.nan, v) for v in (amp, v2, w1, d10, w0))
        v1 = amp + v2
        x1 = jnp.where(w1 < v1, w1 - 1.0, 1.0 - v1)
        x2 = jnp.where(v2 < amp + w1, 1.0 - v2, amp + w1 - 1.0)
        two_eta = amp + d10
        m = _safe_div(amp, two_eta)
        m1 = jnp.where(two_eta > 0, _safe_div(d10, two_eta), 1.0)
        eta = 0.5 * two_eta
        gamma = _safe_sqrt(-a * eta)
        # False only for a real a ≥ 0 or a real 1 + x1 ≤ 0 (over the top): NaN is not tumbling.
        stabilized = a_ok & ~(w1 <= 0)
        x1, x2, m, m1, gamma = _materialize(x1, x2, m, m1, gamma)
        rf, rd = _k_e_series(m1)
        return cls(R, G, a, x1, x2, w0 - 1.0, amp, v2, w1, d10, w0, m, m1, eta, gamma, rf, rd, a_ok, stabilized)

    @classmethod
    def from_constants(cls, R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> "Oscillation":
        """From the motion constants R, G (s⁻¹), a (s⁻², < 0 restoring) and E (s⁻², eq. 4).

        The libration is searched around the maximum of f on [−1, 1]. Constants admitting no
        motion (f < 0 on [−1, 1]) give a zero-amplitude oscillation at that maximum.
        """
        R, G, a, E = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (R, G, a, E)))
        a = _nan_if_any(a, R, G, E)
        a_ok = ~(a >= 0)  # NaN stays NaN (propagates), never the a ≥ 0 placeholder
        a = jnp.where(a_ok, a, -1.0)
        # Larger root of f′(u) = 6a u² − 4E u + 2(RG − a) (the maximum of f), stable formula.
        qa, qb, qc = 6.0 * a, -4.0 * E, 2.0 * (R * G - a)
        sq = _safe_sqrt(qb * qb - 4.0 * qa * qc)
        q = -0.5 * (qb + jnp.where(qb >= 0, sq, -sq))
        c = jnp.clip(jnp.maximum(_safe_div(q, qa), _safe_div(qc, q)), -1.0, 1.0)
        fc = lambda c: 2.0 * (E - a * c) * (1.0 - c * c) - (R * R + G * G - 2.0 * R * G * c)
        feasible = _SG(fc(c)) > 0
        # Any interior point will do where there is motion: the roots carry their own (implicit)
        # gradients. Where there is none the placeholder sits at c, so c keeps its gradient there.
        c = jnp.where(feasible, _SG(c), c)
        F0 = jnp.where(feasible, fc(c), 0.0)
        F1 = 2.0 * R * G - 2.0 * a * (1.0 - c * c) - 4.0 * c * (E - a * c)
        F2 = 6.0 * a * c - 2.0 * E
        cdn = [F0, F1, F2, 2.0 * a]
        return cls._from_cubic(R, G, a, a_ok, E - a, E + a, cdn, 1.0 - c, 1.0 + c, feasible)

    @classmethod
    def from_initial_state(
        cls, alpha0: Scalar, alpha_dot0: Scalar, omega_perp0: Scalar, R: Scalar, a: Scalar
    ) -> "Oscillation":
        """From α0 (rad), α̇0 (rad/s), ω⊥0 = −ωy sin φ + ωz cos φ (rad/s), R = Jx ωx/Jn, a (s⁻²).

        G = R cos α0 + ω⊥0 sin α0 (docs/physics.md corrected form). The cubic is expanded about
        u0 = cos α0, which lies in [x1, x2]; its coefficients come from the state directly, so
        the amplitude keeps full relative precision however small it is (E is never formed).
        |α0| < 1e-60 rad is taken as 0 (zero gradient in α0 there): its powers underflow in the
        root differences and their derivatives, which gave NaN gradients for states at rest.
        """
        al, ad, wp, R, a = jnp.broadcast_arrays(
            *(jnp.asarray(v, jnp.float64) for v in (alpha0, alpha_dot0, omega_perp0, R, a))
        )
        _check_angle("Oscillation.from_initial_state: alpha0", al)
        al = jnp.where(jnp.abs(al) < 1e-60, 0.0, al)
        a = _nan_if_any(a, al, ad, wp, R)
        a_ok = ~(a >= 0)  # NaN stays NaN (propagates), never the a ≥ 0 placeholder
        a = jnp.where(a_ok, a, -1.0)
        # One sine and cosine of α0/2 give all four (XLA:CPU would otherwise recompute them in
        # every kernel that needs them: _materialize makes them computed once).
        sh, ch = _materialize(*_sincos(0.5 * al))
        s0, u0 = 2.0 * sh * ch, (ch - sh) * (ch + sh)
        onemc, onepc = 2.0 * sh * sh, 2.0 * ch * ch
        G = R * u0 + wp * s0
        kin = 0.5 * (ad * ad + wp * wp + R * R)  # = E − a cos α0
        tw = ad * ad + wp * wp
        # f(u0 + d) = F0 + F1 d + F2 d² + 2a d³ with f(u0) = α̇0² sin²α0 (no cancellation).
        F0 = (ad * s0) ** 2
        F1 = -2.0 * a * s0 * s0 - 2.0 * u0 * tw + 2.0 * R * wp * s0
        F2 = 4.0 * a * u0 - 2.0 * kin
        cdn = [F0, F1, F2, 2.0 * a]
        feasible = jnp.ones_like(a_ok)  # the initial state itself is on the libration
        # R ∓ G and the linear pole coefficients 4(E ∓ a) ∓ 2RG from the state, without the
        # cancellation of R² against R G.
        rmg, rpg = R * onemc - wp * s0, R * onepc + wp * s0
        cv1 = 2.0 * tw - 4.0 * a * onemc + 2.0 * R * rmg
        cw1 = 2.0 * tw + 4.0 * a * onepc + 2.0 * R * rpg
        return cls._from_cubic(R, G, a, a_ok, kin - a * onemc, kin + a * onepc, cdn, onemc, onepc, feasible,
                               rmg, rpg, cv1, cw1)

    @classmethod
    def from_alpha_max(cls, alpha_max: Scalar, R: Scalar, G: Scalar, a: Scalar) -> "Oscillation":
        """From α_max (rad) with R, G, a fixed: E = a x1 + (R² + G² − 2RG x1)/(2 sin²α_max).

        f(u)/(u − x1) is an exact quadratic in d = u − x1, whose roots A and −(x1 − x0) are taken
        in the cancellation-free form. An α_max below the steady-coning angle (f′(x1) < 0: the
        angle would be an α_min) gives zero amplitude there.
        """
        al, R, G, a = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (alpha_max, R, G, a)))
        _check_angle("Oscillation.from_alpha_max: alpha_max", al)
        a = _nan_if_any(a, al, R, G)
        a_ok = ~(a >= 0)  # NaN stays NaN (propagates), never the a ≥ 0 placeholder
        a = jnp.where(a_ok, a, -1.0)
        sh, ch = _sincos(0.5 * al)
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
        r1, r2 = _safe_div(t, a), _safe_div(q0, t)
        amp = jnp.maximum(jnp.maximum(r1, r2), 0.0)
        # x0 ≤ −1 (d10 ≥ 1 + x1 = w1); rounding of the quadratic's root can put it a few ulp above.
        d10 = jnp.maximum(-jnp.minimum(r1, r2), w1)
        Ep = -a * v1 + half_p
        cv = [-((R - G) ** 2), 4.0 * Ep - 2.0 * RG, 4.0 * a - 2.0 * Ep, -2.0 * a]
        v2 = jnp.clip(v1 - amp, 0.0, v1)
        v2 = jnp.clip(_implicit_newton(cv, v2), 0.0, v1)
        return cls._assemble(R, G, a, a_ok, amp, v2, w1, d10, w1 - d10)

    # ------------------------------------------------------------------- properties
    @property
    def alpha_max(self) -> Float[Array, "..."]:
        """α_max (rad); π where not stabilized; NaN for NaN input."""
        v1 = self.amp + self.v2
        al = _half_angle(v1, self.w1)
        return self._nan(jnp.where(self.stabilized, al, jnp.pi))

    @property
    def alpha_min(self) -> Float[Array, "..."]:
        """α_min (rad)."""
        return self._nan(_half_angle(self.v2, self.amp + self.w1))

    @property
    def K(self) -> Float[Array, "..."]:
        """K(m) = R_F(0, m1, 1)."""
        return self.rf

    @property
    def period(self) -> Float[Array, "..."]:
        """Period of α ≥ 0 (and of cos α), T = 2K(m)/γ (s); inf where a ≥ 0.

        For planar motion through α = 0 (G = R) this is half the period of the signed swing.
        """
        T = _safe_div(2.0 * self.K, self.gamma)
        return self._nan(jnp.where(self.restoring & (self.gamma > 0), T, jnp.inf))

    def _nan(self, x):
        # NaN where the inputs were (the constructors mark them in a): the safe square roots
        # and divisions of the formulas would return 0 there.
        return jnp.where(jnp.isnan(self.a), jnp.nan, x)

    def _jacobi(self, t, t0):
        tau = self.gamma * (jnp.asarray(t, jnp.float64) - t0)
        return ellipj(tau, self.m, self.m1)[:3]

    def cos_alpha(self, t: Scalar, t0: Scalar = 0.0) -> Float[Array, "..."]:
        """cos α(t) of eq. (5) (α = α_max at t = t0), as x1 + A m1 sn²τ/dn²τ = x1 + A cn²(τ + K)."""
        sn, _, dn = self._jacobi(t, t0)
        return self.x1 + self.amp * self.m1 * (sn / dn) ** 2

    def alpha(self, t: Scalar, t0: Scalar = 0.0) -> Float[Array, "..."]:
        """α(t) (rad) from eq. (5), with 1 ∓ cos α formed from root differences (exact near 0, π)."""
        sn, cn, dn = self._jacobi(t, t0)
        one_minus = self.v2 + self.amp * (cn / dn) ** 2
        one_plus = self.w1 + self.amp * self.m1 * (sn / dn) ** 2
        return _half_angle(one_minus, one_plus)

    # --------------------------------------------------------------------- averages
    def _theta_nodes(self):
        """Nodes of (1/K)∫₀^{π/2} g(x1 + A cos²θ) dθ/√(1 − m sin²θ): (1 − u, 1 + u, weights)."""
        ex = lambda v: jnp.asarray(v)[..., None]
        one_minus = ex(self.v2) + ex(self.amp) * _SIN2
        one_plus = ex(self.w1) + ex(self.amp) * _COS2
        wt = _THETA_W / jnp.sqrt(ex(self.m1) + ex(self.m) * _COS2)
        return one_minus, one_plus, wt / jnp.sum(wt, axis=-1, keepdims=True)

    def _mapped_nodes(self):
        """Nodes of (1/K)∫₀^{π/2} g(α) dθ/√(1 − m sin²θ) for any fn of α: (1 − u, 1 + u, weights).

        In θ the integrand has complex singularities a distance b0 ≈ √((1 − x2)/A) from θ = 0
        (1 − u = 0: α through 0) and b1 ≈ min(√((1 + x1)/A), √(m1/m)) from θ = π/2 (α through π;
        the weight's branch point near the separatrix). Each half of [0, π/2] is integrated in
        t ∈ (0, 1) with φ = b sinh(μ t), μ = asinh((π/4)/b), φ the distance from the end: this
        moves the singularity to a fixed distance π/(2μ) in t, so Gauss–Legendre converges
        exponentially however close it is (down to b = _B_MIN); for b ≳ 1 the map is near-linear.
        """
        ex = lambda v: jnp.asarray(v)[..., None]
        A = self.amp
        scale = lambda num, den: jnp.clip(jnp.arcsinh(_safe_sqrt(_safe_div(num, jnp.where(den > 0, den, 1.0)))), _B_MIN, 1.0)
        b0 = jnp.where(A > 0, scale(self.v2, A), 1.0)
        b1 = jnp.minimum(jnp.where(A > 0, scale(self.w1, A), 1.0), jnp.where(self.m > 0, scale(self.m1, self.m), 1.0))

        def half(b):
            mu = jnp.arcsinh((np.pi / 4) / ex(b))
            phi = ex(b) * jnp.sinh(mu * _T)
            sp, cp = _sincos(phi)
            return sp * sp, cp * cp, ex(b) * mu * jnp.cosh(mu * _T) * _T_W

        s0, c0, j0 = half(b0)  # θ = φ0
        s1, c1, j1 = half(b1)  # θ = π/2 − φ1: sin²θ = cos²φ1, cos²θ = sin²φ1
        sin2, cos2 = jnp.concatenate([s0, c1], -1), jnp.concatenate([c0, s1], -1)
        one_minus = ex(self.v2) + ex(A) * sin2
        one_plus = ex(self.w1) + ex(A) * cos2
        wt = jnp.concatenate([j0, j1], -1) / jnp.sqrt(ex(self.m1) + ex(self.m) * cos2)
        return one_minus, one_plus, wt / jnp.sum(wt, axis=-1, keepdims=True), cos2

    def mean_cos_powers(self, n: int) -> Float[Array, "... n+1"]:
        """N_i = ⟨cos^i α⟩ over a period, i = 0…n, stacked on a trailing axis (eq. 6); see
        ``_cos_power_list``."""
        return jnp.stack(self._cos_power_list(n), axis=-1)

    def _cos_power_list(self, n: int) -> list:
        """[N_0, …, N_n], N_i = ⟨cos^i α⟩ over a period (eq. 6), as a list of arrays.

        m ≥ ½: the printed h_{2j} recurrence, written as h_{2j} = [(2j−2)(A − (x1 − x0)) h_{2j−2}
        + (2j−3)(x1 − x0) A h_{2j−4}]/(2j−1), h2 = A(1 − R_D/(3R_F)), and the binomial sum of eq. 6.
        m < ½ (recurrence unstable): the binomial sum about the middle of the swing of ⟨cos^j 2θ⟩,
        each a Chebyshev series in m (``_moment_chebyshev``, ~20 terms; no quadrature nodes).
        """
        A, d10 = self.amp, self.d10
        h = [jnp.ones_like(A), A * (1.0 - self.rd / (3.0 * self.rf))]
        for j in range(2, n + 1):
            h.append(((2 * j - 2) * (A - d10) * h[j - 1] + (2 * j - 3) * d10 * A * h[j - 2]) / (2 * j - 1))
        from math import comb

        rec = [sum(comb(i, r) * self.x1**r * h[i - r] for r in range(i + 1)) for i in range(n + 1)]
        # m < ½ (the recurrence is unstable): cos α = xc + (A/2) z about the middle xc of the swing,
        # z = cos 2θ, with ⟨z^j⟩ from Chebyshev series in m; the binomial terms are bounded by
        # (|xc| + A/2)^i ≤ 1, so nothing cancels (about x1 they reach 3^i).
        z = _moments_small_m(self.m, n, True)
        xc, half = self.x1 + 0.5 * A, 0.5 * A
        zs = [jnp.ones_like(A)] + z
        cen = [sum(comb(i, r) * xc ** (i - r) * half**r * zs[r] for r in range(i + 1)) for i in range(n + 1)]
        small = self.m < 0.5
        iso = [1.0 / (i + 1) if i % 2 == 0 else 0.0 for i in range(n + 1)]
        return [jnp.where(self.restoring, jnp.where(small, c, r), s) for c, r, s in zip(cen, rec, iso)]

    def mean_swing_powers(self, n: int) -> Float[Array, "... n+1"]:
        """⟨y^i⟩, i = 0…n, of the normalized swing y = (cos α − x1)/A = cn²(τ + K) ∈ [0, 1] (eq. 5).

        The eq. (6) moments without the x1 offset, so they keep full relative precision at any
        amplitude. m ≥ ½: the h recurrence of `mean_cos_powers` divided by A^j, g_j =
        [(2j−2)(1 − m1/m) g_{j−1} + (2j−3)(m1/m) g_{j−2}]/(2j−1), g1 = 1 − R_D/(3R_F);
        m < ½: the Chebyshev series of `mean_cos_powers`. Placeholder (a ≥ 0): the same formulas.
        """
        r = self.m1 / jnp.where(self.m >= 0.5, self.m, 1.0)
        g = [jnp.ones_like(r), 1.0 - self.rd / (3.0 * self.rf)]
        for j in range(2, n + 1):
            g.append(((2 * j - 2) * (1.0 - r) * g[j - 1] + (2 * j - 3) * r * g[j - 2]) / (2 * j - 1))
        small = self.m < 0.5
        gs = _moments_small_m(self.m, n, False)
        g = [g[0]] + [jnp.where(small, gs[j - 1], g[j]) for j in range(1, n + 1)]
        return jnp.stack(g[: n + 1], axis=-1)

    def mean_swing_value(self, fn: Callable[[Array], Array]) -> Float[Array, "..."]:
        """⟨fn(α) y⟩ with y = (cos α − x1)/A ∈ [0, 1], by the quadrature of `mean_value`."""
        om, op, wt, y = self._mapped_nodes()
        return jnp.sum(wt * fn(_half_angle(om, op)) * y, axis=-1)

    def mean_ballistic_coefficient(self, coeffs: Float[ArrayLike, "n+1"]) -> Float[Array, "..."]:
        """β̄ = Σ a_σi N_i (eq. 6) for β(α) = Σ a_σi cos^i α (eq. 3); coeffs = (a_σ0, …, a_σn)."""
        coeffs = jnp.asarray(coeffs, jnp.float64)
        # A sum of separate arrays, not the stacked moments: XLA:CPU would evaluate the whole
        # moment computation once per column of a stacked (…, n+1) array.
        N = self._cos_power_list(coeffs.shape[-1] - 1)
        return functools.reduce(lambda s, i: s + coeffs[..., i] * N[i], range(1, len(N)), coeffs[..., 0] * N[0])

    def mean_value(self, fn: Callable[[Array], Array]) -> Float[Array, "..."]:
        """Exact period average ⟨fn(α)⟩ of any elementwise function of α (rad), by quadrature.

        (1/K)∫₀^{π/2} fn(α(θ)) dθ/√(1 − m sin²θ), cos α(θ) = x1 + A cos²θ, by 2 × N_MAPPED
        Gauss–Legendre nodes on sinh-mapped halves (see ``_mapped_nodes``). Measured against
        mpmath for fn analytic on [α_min, α_max]: ~1e-15 relative typically; ~1e-13 with
        α_min ~ 1e-7 rad (G − R ~ 1e-7); ~1e-9 with both α_min < 1e-6 rad and α_max within 1e-4 rad
        of π. A kink of fn inside the swing (e.g. |cos α| at 90° for a box) limits this, as any
        rule not split there, to algebraic convergence (~1e-5..1e-8). a ≥ 0: the isotropic
        (tumbling) average ½∫₀^π fn(α) sin α dα.
        """
        om, op, wt, _ = self._mapped_nodes()
        avg = jnp.sum(wt * fn(_half_angle(om, op)), axis=-1)
        al_iso = jnp.pi * (_GL_X + 1.0) / 2.0
        iso = jnp.sum((jnp.pi / 4) * _GL_W * jnp.sin(al_iso) * fn(al_iso))
        return jnp.where(self.restoring, avg, iso)

    def fit_error(self, fn: Callable[[Array], Array], coeffs: Float[ArrayLike, "n+1"]) -> Float[Array, "..."]:
        """Error of eq. (6) on the cos-power fit (eq. 3) of fn: β̄_series − ⟨fn(α)⟩ (same units as fn)."""
        return self.mean_ballistic_coefficient(coeffs) - self.mean_value(fn)

    # ---------------------------------------------------------------------- action
    def _carlson(self):
        """K(m) and E(m) in Carlson form."""
        return self.rf, self.rf - (self.m / 3.0) * self.rd

    def _pi1(self, rf):
        """Π_article(n1, k), n1 = A/(1 − x2) (possibly ∞): "+n" convention, n → m/n for n1 > 1."""
        A, v2, m, m1 = self.amp, self.v2, self.m, self.m1
        big = A > v2
        n1 = _safe_div(A, jnp.where(big, 1.0, v2))
        r = _safe_div(v2, jnp.where(big, A, 1.0))  # 1/n1
        # One R_J serves both forms: its fourth argument is 1 + n1, or 1 + m/n1 after n → m/n.
        rj = elliprj(0.0, m1, 1.0, jnp.where(big, 1.0 + m * r, 1.0 + n1))
        small = rf - (n1 / 3.0) * rj
        large = 0.5 * jnp.pi * _safe_sqrt(_safe_div(r, (1.0 + r) * (1.0 + m * r))) + (m * r / 3.0) * rj
        return jnp.where(big, large, small)

    def _lam_pi2(self, rf):
        """λ Π_article(n2, k), n2 = −A/(1 + x2), λ = 1 + n2 = (1 + x1)/(1 + x2) (→ 0 as √λ)."""
        w2 = self.amp + self.w1
        lam = _safe_div(self.w1, w2)
        ok = lam > 0
        lam = jnp.where(ok, lam, 1.0)
        # elliprj's gradient is NaN for p ≲ 1e-21 (its value is fine). There R_J is evaluated on
        # stopped arguments, and λ R_J gets the gradient of its p → 0 form (3π/2) √(λ/m1), exact
        # in the value and to relative O(√(λ/m1)) in the derivative.
        tiny = lam < 1e-18
        lam_s, m1_s = _SG(lam), _SG(self.m1)
        rj = elliprj(0.0, jnp.where(tiny, m1_s, self.m1), 1.0, jnp.where(tiny, lam_s, lam))
        lam_rj = jnp.where(tiny, lam_s * rj * jnp.sqrt(lam / lam_s) * jnp.sqrt(m1_s / self.m1), lam * rj)
        n2 = -_safe_div(self.amp, w2)
        return jnp.where(ok, lam * rf - (n2 / 3.0) * lam_rj, 0.0)

    def action(self) -> Float[Array, "..."]:
        """Action J = ∫_{α_min}^{α_max} α̇ dα = ∫_{x1}^{x2} √f/(1 − u²) du (eq. 7), s⁻¹; 0 where a ≥ 0.

        Eq. 7 with the article's "+n" Π: J = γ(a11 K + a12 E + a13 Π1 + a14 Π2). Its terms cancel
        to O(A²) at small amplitude, so for A < 0.1 and m < ½ the integral is done by Gauss–
        Legendre in θ of (1/γ)∫ f/(1 − u²) dθ/√(1 − m sin²θ) with f formed from root differences;
        a pole of 1/(1 ∓ u) closer than A is subtracted analytically (Π), which carries the kink
        −(π/2)|G ∓ R|.
        """
        A, v2, w1, d10, w0, eta, m, m1 = self.amp, self.v2, self.w1, self.d10, self.w0, self.eta, self.m, self.m1
        v1, w2 = A + v2, A + w1
        rf, ee = self._carlson()
        pi1 = self._pi1(rf)
        lam_pi2 = self._lam_pi2(rf)
        # a14 Π2 = (w1 w0/η) Π2 = w2 w0/η · λΠ2.
        inner = (
            -2.0 * _safe_div(self.x1 + self.x2, eta) * rf
            + 4.0 * ee
            - v1 * (2.0 + _safe_div(v2, eta)) * pi1
            + _safe_div(w2 * w0, eta) * lam_pi2
        )
        closed = self.gamma * inner
        # Quadrature, s = sin²θ, c = cos²θ: f/(1 − u²) = r P Q.
        ex = lambda v: jnp.asarray(v)[..., None]
        s, c = _SIN2, _COS2
        absa = -self.a
        r = 2.0 * ex(absa) * (ex(d10) + ex(A) * c)
        den1, den2 = ex(v2) + ex(A) * s, ex(w1) + ex(A) * c
        P = _safe_div(ex(A) * s, den1)
        Q = _safe_div(ex(A) * c, den2)
        near1, near2 = A > v2, w1 < A
        Fp = ex(absa * v1 * (v1 + d10))  # (Q r) at the pole s = −(1 − x2)/A
        Fq = ex(absa * (-w0) * w2)  # (r P) at the pole s = 1 + (1 + x1)/A
        g = jnp.where(
            ex(near1),
            Q * r - (Q * r - Fp) * _safe_div(ex(v2), den1),
            jnp.where(ex(near2), P * r - (P * r - Fq) * _safe_div(ex(w1), den2), r * P * Q),
        )
        wt = _THETA_W / jnp.sqrt(ex(m1) + ex(m) * c)
        extra = jnp.where(near1, -Fp[..., 0] * pi1, jnp.where(near2, -Fq[..., 0] * lam_pi2, 0.0))
        quad = _safe_div(jnp.sum(wt * g, axis=-1) + extra, self.gamma)
        J = jnp.where((A < _A_QUAD) & (m < 0.5), quad, closed)
        return jnp.where(self.restoring, J, 0.0)

    # --------------------------------------------------------------------- descent
    def at_altitude(
        self, a_new: Scalar, n_iter: int = 16, alpha_max_guess: Scalar | None = None, action: Scalar | None = None
    ) -> "Oscillation":
        """The oscillation after a changes slowly to ``a_new`` with R, G and J fixed (adiabatic).

        Solves J(α_max; a_new, R, G) = J0 by bracketed Newton in α_max ∈ [0, π) with a fixed trip
        count, started from ``alpha_max_guess`` (rad; e.g. the previous altitude's solution when
        tracking a descent, which needs only a few iterations) or else the planar eq. (8) series;
        ``action`` may pass J0 = self.action() when it is already known. The gradient is implicit
        (last Newton step with stopped derivative). If J0 exceeds the action of every libration at
        a_new (tumbling over 180°), α_max = π and ``stabilized`` is False.
        """
        J0 = self.action() if action is None else jnp.asarray(action, jnp.float64)
        a_new = jnp.asarray(a_new, jnp.float64)
        R, G, J0, a_new, al0, a0 = jnp.broadcast_arrays(self.R, self.G, J0, a_new, self.alpha_max, self.a)
        a_new = _nan_if_any(a_new, J0)
        ok = ~(a_new >= 0)  # NaN propagates (see the constructors)
        a_s = jnp.where(ok, a_new, -1.0)
        hi_al = jnp.pi * (1.0 - 1e-9)
        Rs, Gs, a_ss, J0s = _SG(R), _SG(G), _SG(a_s), _SG(J0)

        def resid_and_slope(al):
            # ∂J/∂E = T/2 at fixed (R, G, a), and f(x1; E) = 0 gives dE/dx1 = −f′(x1)/(2 sin²α_max)
            # with f′(x1) = 2|a| A (x1 − x0); so dJ/dα_max = K |a| A (x1 − x0)/(γ sin α_max) ≥ 0.
            o = Oscillation.from_alpha_max(al, Rs, Gs, a_ss)
            slope = _safe_div(o.rf * (-a_ss) * o.amp * o.d10, o.gamma * _sincos(al)[0])
            return o.action() - J0s, slope

        if alpha_max_guess is None:
            guess = alpha_max_eq8(jnp.minimum(al0, hi_al), a0, a_s, variant="series")
        else:
            guess = jnp.broadcast_to(jnp.asarray(alpha_max_guess, jnp.float64), a_s.shape)

        def body(_, state):
            x, lo, hi = state
            p, dp = resid_and_slope(x)
            # p ≤ 0 moves lo: below the steady-coning angle J is flat at 0, so J0 = 0 converges
            # to that angle (the zero-amplitude libration) rather than to α_max = 0.
            below = p <= 0
            lo = jnp.where(below, x, lo)
            hi = jnp.where(below, hi, x)
            xn = x - _safe_div(p, dp)
            # Inclusive bounds: at convergence xn = x = lo or hi, and bisecting away from a
            # converged root would leave the last iterate off by up to half the bracket.
            inside = (xn >= lo) & (xn <= hi) & (dp > 0)
            return jnp.where(inside, xn, 0.5 * (lo + hi)), lo, hi

        x0 = jnp.clip(_SG(guess), 1e-300, hi_al)
        x, _, _ = jax.lax.fori_loop(0, n_iter, body, (x0, jnp.zeros_like(x0), jnp.full_like(x0, hi_al)))
        x = _SG(x)
        _, dp = resid_and_slope(x)
        p = Oscillation.from_alpha_max(x, R, G, a_s).action() - J0  # with gradients w.r.t. R, G, a_new, J0
        x = jnp.clip(x - _safe_div(p, dp), 0.0, hi_al)
        tumbling = Oscillation.from_alpha_max(jnp.full_like(x, hi_al), Rs, Gs, a_ss).action() < J0s
        new = Oscillation.from_alpha_max(x, R, G, a_s)
        stab = new.stabilized & ok & ~tumbling & self.restoring
        return eqx.tree_at(lambda o: (o.restoring, o.stabilized), new, (ok & self.restoring, stab))


# -------------------------------------------------------------------------- eq. (8)
def _planar_invariant(m, m1):
    """E(k) − k1² K(k) = m (R_F − R_D/3), args (0, m1, 1): no cancellation at small m."""
    rf, rd = _k_e_series(m1)
    return m * (rf - rd / 3.0)


def alpha_max_eq8(
    alpha_max0: Scalar,
    a0: Scalar,
    a_new: Scalar,
    variant: Literal["article", "series", "exact"] = "article",
) -> Float[Array, "..."]:
    """Planar adiabatic α_max after a changes from a0 to a_new (eq. 8), rad.

    D = (E(k0) − k1₀² K(k0)) √(a0/a_new), k0 = sin(α_max0/2) (the corrected I0 of docs/physics.md).
    ``"article"``: α = 2 arcsin √(4D/π − 2D²/π² − D³/π³ − 2.5 D⁴/π⁴) as printed; ``"series"``: the
    exact series reversion (fourth coefficient 1.25); ``"exact"``: solves E(k) − k1²K(k) = D for
    k² (bracketed Newton, implicit gradient). The arcsin argument is clipped to [0, 1]; D ≥ 1
    (over the top) gives π.
    """
    al0, a0, a_new = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (alpha_max0, a0, a_new)))
    sh, ch = _sincos(0.5 * al0)
    D = _planar_invariant(sh * sh, ch * ch) * _safe_sqrt(_safe_div(a0, a_new))
    x = D / jnp.pi
    c4 = 2.5 if variant == "article" else 1.25
    y = jnp.clip(4.0 * x - 2.0 * x**2 - x**3 - c4 * x**4, 0.0, 1.0)
    if variant == "exact":

        def resid(mm, D):
            return _planar_invariant(mm, 1.0 - mm) - D

        def body(_, state):
            mm, lo, hi = state
            p, dp = jax.jvp(lambda t: resid(t, _SG(D)), (mm,), (jnp.ones_like(mm),))
            below = p < 0
            lo, hi = jnp.where(below, mm, lo), jnp.where(below, hi, mm)
            mn = mm - _safe_div(p, dp)
            inside = (mn >= lo) & (mn <= hi)  # inclusive: see Oscillation.at_altitude
            return jnp.where(inside, mn, 0.5 * (lo + hi)), lo, hi

        mm, _, _ = jax.lax.fori_loop(0, 30, body, (_SG(y), jnp.zeros_like(y), jnp.ones_like(y)))
        mm = _SG(mm)
        _, dp = jax.jvp(lambda t: resid(t, _SG(D)), (mm,), (jnp.ones_like(mm),))
        y = jnp.clip(mm - _safe_div(resid(mm, D), _SG(dp)), 0.0, 1.0)
        y = jnp.where(D >= 1.0, 1.0, y)
    return 2.0 * jnp.arcsin(jnp.sqrt(y))


# ------------------------------------------------------------ public thin wrappers
def turning_points(R: Scalar, G: Scalar, a: Scalar, E: Scalar):
    """Roots (x1, x2, x0) of the energy cubic: x1 = cos α_max, x2 = cos α_min, x0 ≤ −1."""
    o = Oscillation.from_constants(R, G, a, E)
    return o.x1, o.x2, o.x0


def alpha_max(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> Float[Array, "..."]:
    """α_max (rad); π where not stabilized (a ≥ 0, or α reaches 180°); NaN for NaN input."""
    return Oscillation.from_constants(R, G, a, E).alpha_max


def period(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> Float[Array, "..."]:
    """Period of α, T = 2K(k)/γ (s); inf where a ≥ 0."""
    return Oscillation.from_constants(R, G, a, E).period


def cos_alpha(R: Scalar, G: Scalar, a: Scalar, E: Scalar, t: Scalar, t0: Scalar = 0.0) -> Float[Array, "..."]:
    """cos α(t) of eq. (5), α = α_max at t = t0 (s)."""
    return Oscillation.from_constants(R, G, a, E).cos_alpha(t, t0)


def mean_cos_powers(R: Scalar, G: Scalar, a: Scalar, E: Scalar, n: int) -> Float[Array, "... n+1"]:
    """N_0…N_n = ⟨cos^i α⟩ (eq. 6), stacked on a trailing axis."""
    return Oscillation.from_constants(R, G, a, E).mean_cos_powers(n)


def mean_ballistic_coefficient(R: Scalar, G: Scalar, a: Scalar, E: Scalar, coeffs) -> Float[Array, "..."]:
    """β̄ = Σ a_σi N_i (eq. 6); coeffs = (a_σ0, …, a_σn) of eq. (3), units of β (m²/kg)."""
    return Oscillation.from_constants(R, G, a, E).mean_ballistic_coefficient(coeffs)


def action_integral(R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> Float[Array, "..."]:
    """Action J of eq. (7), the half-loop ∫α̇ dα (rad/s)."""
    return Oscillation.from_constants(R, G, a, E).action()


def alpha_max_at_altitude(R: Scalar, G: Scalar, a: Scalar, E: Scalar, a_new: Scalar) -> Float[Array, "..."]:
    """α_max (rad) after a changes slowly to a_new with R, G and J fixed; π if it tumbles."""
    return Oscillation.from_constants(R, G, a, E).at_altitude(a_new).alpha_max


SEPARATION_BLOCK = 4096
"""Default block size of :func:`separation_outputs` (elements evaluated together): 32 KiB an array.
Most of the closed form's time on XLA:CPU is its kernels reading and writing intermediate arrays;
4096 was ~10 % faster than 8192 or 2048 for 10⁶ states (2-core machine, same process)."""


def separation_outputs(
    alpha0: Scalar,
    alpha_dot0: Scalar,
    omega_perp0: Scalar,
    R: Scalar,
    a: Scalar,
    coeffs: Float[ArrayLike, "n+1"],
    block: int = SEPARATION_BLOCK,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """(α_max, β̄) of ``Oscillation.from_initial_state(...)`` for a batch, evaluated blockwise.

    The same values as ``o.alpha_max`` (rad) and ``o.mean_ballistic_coefficient(coeffs)`` (the
    units of ``coeffs``, m²/kg), and the same derivatives, but large batches are evaluated in
    blocks of ``block`` elements by a loop: the ~60 kernels of the closed form then work on
    cache-resident arrays instead of streaming every intermediate of the whole batch through
    memory. ``coeffs`` (a_σ0, …, a_σn) must not be batched.

    ``mesh``: a `jax.sharding.Mesh` whose devices share the blocks (`jax.shard_map`; each device
    loops over its own). On a CPU, ``jax.config.update("jax_num_cpu_devices", os.cpu_count())``
    before the first computation gives one device per core, and a mesh over them keeps every
    core busy: ~1.6× the single-device rate on 2 cores, where XLA's threading inside kernels
    uses the second core only part of the time. The values do not depend on the mesh.
    """
    if block < 1:
        raise ValueError(f"block must be a positive number of elements, got {block}")
    coeffs = jnp.asarray(coeffs, jnp.float64)
    xs = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (alpha0, alpha_dot0, omega_perp0, R, a)))
    shape, size = xs[0].shape, xs[0].size

    def one(al, ad, wp, R_, a_, c):
        o = Oscillation.from_initial_state(al, ad, wp, R_, a_)
        return o.alpha_max, o.mean_ballistic_coefficient(c)

    def blocks(*v):
        # Block i reads and writes elements [i·block, (i + 1)·block) in place (no padded copies of
        # the batch); dynamic_slice clamps the last block's start, so it ends at the batch's end,
        # overlapping its predecessor, whose values it rewrites identically.
        *v, c = v
        n = v[0].shape[0]
        if n <= block:
            return one(*v, c)

        def body(i, out):
            start = jnp.minimum(i * block, n - block)
            res = one(*(jax.lax.dynamic_slice(u, (start,), (block,)) for u in v), c)
            return tuple(jax.lax.dynamic_update_slice(o, r, (start,)) for o, r in zip(out, res))

        return jax.lax.fori_loop(0, -(-n // block), body, (jnp.zeros_like(v[0]), jnp.zeros_like(v[0])))

    if mesh is None:
        out = blocks(*(v.ravel() for v in xs), coeffs)
    else:
        # Each device maps the blocks of its own part; the batch is padded (repeating its first
        # state) only to a multiple of the device count.
        pad = -size % mesh.devices.size
        flat = [jnp.concatenate([v.ravel(), jnp.broadcast_to(v.ravel()[:1], (pad,))]) if pad else v.ravel() for v in xs]
        spec = jax.sharding.PartitionSpec(mesh.axis_names)
        out = jax.shard_map(blocks, mesh=mesh, in_specs=(spec,) * 5 + (jax.sharding.PartitionSpec(),),
                            out_specs=(spec, spec))(*flat, coeffs)
    return tuple(o[:size].reshape(shape) for o in out)
