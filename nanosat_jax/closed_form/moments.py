"""Period averages over the libration: ⟨cos^i α⟩ (eq. 6), the swing moments, and any ⟨fn(α)⟩.

With cos α(θ) = x1 + A cos²θ the period average of g is (1/K)∫₀^{π/2} g dθ/√(1 − m sin²θ).

- m ≥ ½: the printed h_{2j} recurrence, written as h_{2j} = [(2j−2)(A − (x1 − x0)) h_{2j−2}
  + (2j−3)(x1 − x0) A h_{2j−4}]/(2j−1), h2 = A(1 − R_D/(3R_F)), and the binomial sum of eq. 6.
- m < ½ (the recurrence is unstable there): the binomial sum about the middle of the swing of
  ⟨cos^j 2θ⟩, each a polynomial in t = 4m − 1 (frozen tables, `_moment_tables.py`).
- any fn(α): Gauss–Legendre on sinh-mapped halves of θ ∈ [0, π/2] (`mean_value`).

The tables: ⟨y^j⟩ = (½)_j/j! · F(j + 1)/F(1), y = cos²θ, F(c) = ₂F₁(½, ½; c; m), summed termwise
(positive terms) in long double at 64 Chebyshev points of m ∈ [0, ½], ⟨z^j⟩ (z = cos 2θ = 2y − 1)
by the binomial sum, interpolated by the discrete cosine transform, coefficients below 1e-17
dropped (the singularity at m = 1 makes them fall by ≈ 5.8 a degree), then converted to monomials
in long double: the monomial coefficients' absolute sum equals the Chebyshev one to 1 %, so
Horner's rule is as well conditioned as Clenshaw's. `generate_tables` recomputes them (long
double is plain float64 on some platforms: that is why they are frozen); a test checks the
frozen values against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import comb
from typing import TYPE_CHECKING, Callable

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._numerics import safe_div, safe_sqrt
from .._xla_cpu import half_angle, sincos
from ._moment_tables import CENTRED, SWING

if TYPE_CHECKING:
    from .oscillation import Oscillation

__all__ = [
    "MAX_POWER",
    "N_MAPPED",
    "check_kinks",
    "cos_powers",
    "generate_tables",
    "mean_value",
    "mean_swing_value",
    "swing_powers",
]

MAX_POWER = len(CENTRED)
"""Highest power i of ⟨cos^i α⟩ (and of the swing moments) the frozen tables serve."""
N_MAPPED = 32
"""Gauss–Legendre nodes on each half of θ ∈ [0, π/2] (sinh-mapped) for averages of any fn(α)."""
B_MIN = 1e-6
"""Smallest resolved distance (rad) of a singularity from the end of θ ∈ [0, π/2]; a closer one
(1 − cos α_min < ~1e-12 A) leaves an error of order its distance squared."""

_GLM_X, _GLM_W = np.polynomial.legendre.leggauss(N_MAPPED)
_T, _T_W = 0.5 * (_GLM_X + 1.0), 0.5 * _GLM_W  # Gauss–Legendre on t ∈ (0, 1)
_GL_ISO_X, _GL_ISO_W = np.polynomial.legendre.leggauss(32)


def generate_tables(n: int, centred: bool, dps: int = 40) -> tuple[tuple[float, ...], ...]:
    """Monomial coefficients (highest power of t = 4m − 1 first) of ⟨z^j⟩ (``centred``) or ⟨y^j⟩, j = 1…n.

    The computation behind `_moment_tables.py` (see the module docstring), in mpmath at ``dps``
    digits: ⟨y^j⟩ = (½)_j/j! · ₂F₁(½, ½; j + 1; m)/₂F₁(½, ½; 1; m) at 64 Chebyshev points of
    m ∈ [0, ½], ⟨z^j⟩ by the binomial sum (its cancellation, ~3^j, is far below ``dps``),
    Chebyshev interpolation, coefficients below 1e-17 dropped, conversion to monomials.
    """
    import mpmath as mp

    pts = 64
    with mp.workdps(dps):
        theta = [mp.pi * (k + mp.mpf(1) / 2) / pts for k in range(pts)]
        ms = [(mp.cos(th) + 1) / 4 for th in theta]
        f1 = [mp.hyp2f1(0.5, 0.5, 1, m) for m in ms]
        y = [[mp.mpf(1)] * pts]
        for j in range(1, n + 1):
            pref = mp.rf(mp.mpf(1) / 2, j) / mp.factorial(j)
            y.append([pref * mp.hyp2f1(0.5, 0.5, j + 1, m) / f for m, f in zip(ms, f1)])
        if centred:
            y = [[sum(comb(j, r) * 2**r * (-1) ** (j - r) * y[r][p] for r in range(j + 1)) for p in range(pts)]
                 for j in range(n + 1)]
        rows = []
        for v in y[1:]:
            c = [2 * sum(v[p] * mp.cos(k * theta[p]) for p in range(pts)) / pts for k in range(pts)]
            c[0] /= 2
            keep = max(k for k in range(pts) if abs(c[k]) > mp.mpf("1e-17")) + 1
            # Monomials of Σ c_k T_k(t), with T_{k+1} = 2t T_k − T_{k−1} (coefficients lowest first).
            poly = [mp.mpf(0)] * keep
            t_prev, t_cur = [mp.mpf(1)], [mp.mpf(0), mp.mpf(1)]
            for k in range(keep):
                tk = t_prev if k == 0 else t_cur
                for i, b in enumerate(tk):
                    poly[i] += c[k] * b
                if k >= 1:
                    nxt = [mp.mpf(0)] + [2 * b for b in t_cur]
                    for i, b in enumerate(t_prev):
                        nxt[i] -= b
                    t_prev, t_cur = t_cur, nxt
            rows.append(tuple(float(v) for v in poly[::-1]))
    return tuple(rows)


def _small_m(m, n: int, table) -> list:
    """[⟨·^1⟩ … ⟨·^n⟩] for m ∈ [0, ½] by Horner's rule in t = 4m − 1 (finite for any m)."""
    if n > MAX_POWER:
        raise ValueError(f"moments of power {n} requested: the tables serve powers up to {MAX_POWER}")
    t = jnp.clip(4.0 * m - 1.0, -1.0, 1.0)
    out = []
    for row in table[:n]:
        p = jnp.full_like(t, row[0])
        for ck in row[1:]:
            p = p * t + ck
        out.append(p)
    return out


def cos_powers(osc: "Oscillation", n: int) -> list[Array]:
    """[N_0, …, N_n], N_i = ⟨cos^i α⟩ over a period (eq. 6), as a list of arrays.

    The isotropic-tumbling values 1/(i + 1) (i even), 0 (i odd) where a ≥ 0.
    """
    A, d10 = osc.amp, osc.d10
    h = [jnp.ones_like(A), A * (1.0 - osc.rd / (3.0 * osc.rf))]
    for j in range(2, n + 1):
        h.append(((2 * j - 2) * (A - d10) * h[j - 1] + (2 * j - 3) * d10 * A * h[j - 2]) / (2 * j - 1))
    rec = [sum(comb(i, r) * osc.x1**r * h[i - r] for r in range(i + 1)) for i in range(n + 1)]
    # m < ½: cos α = xc + (A/2) z about the middle xc of the swing, z = cos 2θ; the binomial terms
    # are bounded by (|xc| + A/2)^i ≤ 1, so nothing cancels (about x1 they reach 3^i).
    z = _small_m(osc.m, n, CENTRED)
    xc, half = osc.x1 + 0.5 * A, 0.5 * A
    zs = [jnp.ones_like(A)] + z
    cen = [sum(comb(i, r) * xc ** (i - r) * half**r * zs[r] for r in range(i + 1)) for i in range(n + 1)]
    small = osc.m < 0.5
    iso = [1.0 / (i + 1) if i % 2 == 0 else 0.0 for i in range(n + 1)]
    return [jnp.where(osc.restoring, jnp.where(small, c, r), s) for c, r, s in zip(cen, rec, iso)]


def swing_powers(osc: "Oscillation", n: int) -> list[Array]:
    """[⟨y^0⟩, …, ⟨y^n⟩] of the normalized swing y = (cos α − x1)/A = cn²(τ + K) ∈ [0, 1].

    The eq. (6) moments without the x1 offset (full relative precision at any amplitude). m ≥ ½:
    g_j = [(2j−2)(1 − m1/m) g_{j−1} + (2j−3)(m1/m) g_{j−2}]/(2j−1), g1 = 1 − R_D/(3R_F); m < ½:
    the tables. Placeholder (a ≥ 0): the same formulas.
    """
    r = osc.m1 / jnp.where(osc.m >= 0.5, osc.m, 1.0)
    g = [jnp.ones_like(r), 1.0 - osc.rd / (3.0 * osc.rf)]
    for j in range(2, n + 1):
        g.append(((2 * j - 2) * (1.0 - r) * g[j - 1] + (2 * j - 3) * r * g[j - 2]) / (2 * j - 1))
    small = osc.m < 0.5
    gs = _small_m(osc.m, n, SWING)
    return [g[0]] + [jnp.where(small, gs[j - 1], g[j]) for j in range(1, n + 1)]


def _end_scales(osc: "Oscillation"):
    """(b0, b1): the distances of the integrand's singularities from θ = 0 and θ = π/2 (`_mapped_nodes`)."""
    A = osc.amp
    scale = lambda num, den: jnp.clip(jnp.arcsinh(safe_sqrt(safe_div(num, jnp.where(den > 0, den, 1.0)))), B_MIN, 1.0)  # noqa: E731
    b0 = jnp.where(A > 0, scale(osc.v2, A), 1.0)
    b1 = jnp.minimum(jnp.where(A > 0, scale(osc.w1, A), 1.0), jnp.where(osc.m > 0, scale(osc.m1, osc.m), 1.0))
    return b0, b1


def _mapped_nodes(osc: "Oscillation"):
    """Nodes of (1/K)∫₀^{π/2} g(α) dθ/√(1 − m sin²θ) for any fn of α: (1 − u, 1 + u, weights, cos²θ).

    In θ the integrand has complex singularities a distance b0 ≈ √((1 − x2)/A) from θ = 0
    (α through 0) and b1 ≈ min(√((1 + x1)/A), √(m1/m)) from θ = π/2 (α through π; the weight's
    branch point near the separatrix). Each half of [0, π/2] is integrated in t ∈ (0, 1) with
    φ = b sinh(μ t), μ = asinh((π/4)/b), φ the distance from the end: the singularity moves to a
    fixed distance π/(2μ) in t, so Gauss–Legendre converges exponentially however close it is
    (down to b = B_MIN); for b ≳ 1 the map is near-linear.
    """
    ex = lambda v: jnp.asarray(v)[..., None]  # noqa: E731
    A = osc.amp
    b0, b1 = _end_scales(osc)

    def half(b):
        mu = jnp.arcsinh((np.pi / 4) / ex(b))
        phi = ex(b) * jnp.sinh(mu * _T)
        sp, cp = sincos(phi)
        return sp * sp, cp * cp, ex(b) * mu * jnp.cosh(mu * _T) * _T_W

    s0, c0, j0 = half(b0)  # θ = φ0
    s1, c1, j1 = half(b1)  # θ = π/2 − φ1: sin²θ = cos²φ1, cos²θ = sin²φ1
    sin2, cos2 = jnp.concatenate([s0, c1], -1), jnp.concatenate([c0, s1], -1)
    one_minus = ex(osc.v2) + ex(A) * sin2
    one_plus = ex(osc.w1) + ex(A) * cos2
    wt = jnp.concatenate([j0, j1], -1) / jnp.sqrt(ex(osc.m1) + ex(osc.m) * cos2)
    return one_minus, one_plus, wt / jnp.sum(wt, axis=-1, keepdims=True), cos2


def check_kinks(kinks: float | Sequence[float], where: str = "kinks") -> tuple[float, ...]:
    """``kinks`` (angles in rad where fn(α) has a kink) as a sorted tuple of distinct floats.

    ValueError naming ``where`` unless they are static (concrete) finite angles in (0, π): a kink at
    0 or π is an end of every swing, never inside it.
    """
    try:
        k = np.atleast_1d(np.asarray(kinks, dtype=np.float64))
    except (TypeError, ValueError):  # a tracer, a string, a ragged list
        raise ValueError(f"{where} must be static angles in (0, π) rad (Python floats), got {kinks!r}") from None
    if k.ndim != 1:
        raise ValueError(f"{where} must be a flat sequence of angles in (0, π) rad, got shape {k.shape}")
    bad = ~np.isfinite(k) | (k <= 0.0) | (k >= np.pi)
    if np.any(bad):
        raise ValueError(f"{where} must be finite angles in (0, π) rad, got {k[bad].tolist()}")
    return tuple(sorted({float(v) for v in k}))


def _split_nodes(osc: "Oscillation", kinks: tuple[float, ...]):
    """The nodes of `_mapped_nodes` with each sinh-mapped half split, in its variable t ∈ (0, 1),
    at every kink it holds: (any kink inside the swing, 1 − u, 1 + u, weights, cos²θ).

    cos α_k = x1 + A cos²θ_k, so θ_k = arctan2(√(x2 − cos α_k), √(cos α_k − x1)) (the differences
    from the roots' exact ones, 1 ∓ cos α_k by half angles), φ_k = θ_k in the half at θ = 0 and
    π/2 − θ_k in the other, t_k = asinh(φ_k/b)/μ clipped to [0, 1]: a kink outside a half gives an
    empty piece. Each of the len(kinks) + 1 pieces of a half gets N_MAPPED Gauss–Legendre nodes
    (a sub-interval's Bernstein ellipse through the ends' singularities is never smaller, so the
    split keeps the exponential convergence and restores it for a β kinked inside the swing).
    """
    ex = lambda v: jnp.asarray(v)[..., None]  # noqa: E731
    A = osc.amp
    b0, b1 = _end_scales(osc)
    ks = np.asarray(kinks, dtype=np.float64)
    s_half, c_half = np.sin(0.5 * ks), np.cos(0.5 * ks)
    # x2 − cos α_k = (1 − cos α_k) − (1 − x2), cos α_k − x1 = (1 + cos α_k) − (1 + x1); (..., n_k).
    above = 2.0 * s_half * s_half - ex(osc.v2)
    below = 2.0 * c_half * c_half - ex(osc.w1)
    inside = jnp.any((above > 0) & (below > 0), axis=-1)
    phi0 = 0.5 * half_angle(above, below)  # θ_k (0 where the kink is above x2: α_k < α_min)
    phi1 = 0.5 * half_angle(below, above)  # π/2 − θ_k

    def half(b, phik):
        mu = jnp.arcsinh((np.pi / 4) / ex(b))
        tk = jnp.sort(jnp.clip(jnp.arcsinh(phik / ex(b)) / mu, 0.0, 1.0), axis=-1)
        edges = jnp.concatenate([jnp.zeros_like(tk[..., :1]), tk, jnp.ones_like(tk[..., :1])], -1)
        lo, width = edges[..., :-1, None], (edges[..., 1:] - edges[..., :-1])[..., None]
        t = (lo + width * _T).reshape(*lo.shape[:-2], -1)
        tw = (width * _T_W).reshape(t.shape)
        phi = ex(b) * jnp.sinh(mu * t)
        sp, cp = sincos(phi)
        return sp * sp, cp * cp, ex(b) * mu * jnp.cosh(mu * t) * tw

    s0, c0, j0 = half(b0, phi0)  # θ = φ0
    s1, c1, j1 = half(b1, phi1)  # θ = π/2 − φ1
    sin2, cos2 = jnp.concatenate([s0, c1], -1), jnp.concatenate([c0, s1], -1)
    one_minus = ex(osc.v2) + ex(A) * sin2
    one_plus = ex(osc.w1) + ex(A) * cos2
    wt = jnp.concatenate([j0, j1], -1) / jnp.sqrt(ex(osc.m1) + ex(osc.m) * cos2)
    return inside, one_minus, one_plus, wt / jnp.sum(wt, axis=-1, keepdims=True), cos2


def _isotropic(fn, kinks: tuple[float, ...]):
    """½∫₀^π fn(α) sin α dα by 32-node Gauss–Legendre on each piece of [0, π] between the kinks."""
    edges = np.concatenate([[0.0], np.asarray(kinks, dtype=np.float64), [np.pi]])
    lo, width = edges[:-1, None], np.diff(edges)[:, None]
    al = jnp.asarray((lo + 0.5 * width * (_GL_ISO_X + 1.0)).ravel())
    w = jnp.asarray((0.25 * width * _GL_ISO_W).ravel())
    return jnp.sum(w * jnp.sin(al) * fn(al))


def mean_value(osc: "Oscillation", fn: Callable[[Array], Array], kinks: tuple[float, ...] = ()) -> Array:
    """Exact period average ⟨fn(α)⟩ of an elementwise function of α (rad), by quadrature.

    2 × N_MAPPED Gauss–Legendre nodes on sinh-mapped halves (`_mapped_nodes`). Against mpmath
    for fn analytic on [α_min, α_max]: ~1e-15 relative typically; ~1e-13 with α_min ~ 1e-7 rad;
    ~1e-9 with both α_min < 1e-6 rad and α_max within 1e-4 rad of π. A kink of fn inside the
    swing (e.g. |cos α| at 90° for a box) limits this, as any rule not split there, to algebraic
    convergence (~1e-5..1e-8): declare it in ``kinks`` (static angles in (0, π), rad) and, where
    one lies strictly inside [α_min, α_max], each half is split there (`_split_nodes`, N_MAPPED
    nodes a piece; accuracy as for analytic fn). Where none does, the result is the unsplit
    rule's, bitwise (both are computed, then selected). a ≥ 0: the isotropic average
    ½∫₀^π fn(α) sin α dα (split at every kink).
    """
    kinks = check_kinks(kinks)
    om, op, wt, _ = _mapped_nodes(osc)
    avg = jnp.sum(wt * fn(half_angle(om, op)), axis=-1)
    if kinks:
        inside, om_k, op_k, wt_k, _ = _split_nodes(osc, kinks)
        avg = jnp.where(inside, jnp.sum(wt_k * fn(half_angle(om_k, op_k)), axis=-1), avg)
        iso = _isotropic(fn, kinks)
    else:
        al_iso = jnp.pi * (_GL_ISO_X + 1.0) / 2.0
        iso = jnp.sum((jnp.pi / 4) * _GL_ISO_W * jnp.sin(al_iso) * fn(al_iso))
    return jnp.where(osc.restoring, avg, iso)


def mean_swing_value(osc: "Oscillation", fn: Callable[[Array], Array], kinks: tuple[float, ...] = ()) -> Array:
    """⟨fn(α) y⟩ with y = (cos α − x1)/A ∈ [0, 1], by the quadrature of `mean_value` (split at
    the ``kinks`` inside the swing as there; bitwise the unsplit rule where none is)."""
    kinks = check_kinks(kinks)
    om, op, wt, y = _mapped_nodes(osc)
    out = jnp.sum(wt * fn(half_angle(om, op)) * y, axis=-1)
    if kinks:
        inside, om_k, op_k, wt_k, y_k = _split_nodes(osc, kinks)
        out = jnp.where(inside, jnp.sum(wt_k * fn(half_angle(om_k, op_k)) * y_k, axis=-1), out)
    return out
