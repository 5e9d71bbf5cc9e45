"""XLA:CPU workarounds, each with a plain-jnp fallback behind one switch.

Why: XLA:CPU evaluates ``sin``, ``cos`` and ``atan2`` by scalar libm calls that do not vectorize, and it fuses a cheap-looking producer into every consumer kernel, so a
shared intermediate is recomputed (with everything it depends on) in each of them. The closed
form spends much of its time on those two effects (benchmarks/bench_averaging.py measures them). This module holds the replacements:

- `sincos`: (sin x, cos x) by Cody–Waite reduction and Cephes' minimax polynomials (~1 ulp),
  vectorizable;
- `half_angle`: 2 arctan2(√om, √op) by Cephes' rational arctangent (~1 ulp), vectorizable;
- `materialize`: computes arrays once (a fusion barrier XLA:CPU keeps: it drops
  ``lax.optimization_barrier`` there); values and derivatives are the identity's;
- `erf_inv` and `normal`: ``lax.erf_inv`` and `jax.random.normal` in float64, the same bits at
  about half the cost (XLA's erf_inv selects each Horner coefficient among three branches for
  every element);
- `first_true`: ``jnp.nonzero(mask, size=k)`` by ``top_k``, the same indices in a few compiled
  kernels instead of about twenty (each kernel costs XLA:CPU a fixed ~10–20 ms to compile).

XLA:CPU also lets LLVM contract a product and the sum it feeds, a + b·c, into one FMA (one
rounding instead of two) wherever instruction selection finds the pattern, and whether it does
depends on the generated code, so on the shape of the arrays: on (n, 3) arrays the scalar loop of
a small batch contracts every component of ω_rel + n e_N, the vectorized loop of a larger one
only some. The last bit of a sum of products then depends on the batch it was computed in. So:

- `uncontracted`: arrays rounded on their own (the same barrier) before they are summed;
- `cross`: a × b with each product rounded before the difference.

These two are not behind the switch: they keep numbers independent of the batch shape.

Switch: the environment variable ``NANOSAT_JAX_XLA_CPU=0``, read once at import, selects the
plain jnp versions (``jnp.sin``/``jnp.cos``, ``jnp.arctan2``, the identity, ``lax.erf_inv``,
`jax.random.normal`). Results agree to
~1e-15 either way (tests/test_xla_cpu.py runs the closed form both ways in two processes): no
number of the library may depend on the switch or on how XLA fuses the computation.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ._numerics import horner_desc, safe_div, safe_sqrt

__all__ = ["ENABLED", "cross", "erf_inv", "first_true", "half_angle", "materialize", "normal", "sincos",
           "uncontracted"]

ENABLED: bool = os.environ.get("NANOSAT_JAX_XLA_CPU", "1") != "0"
"""Whether the vectorizable replacements are used (``NANOSAT_JAX_XLA_CPU=0`` at import: plain jnp)."""

# Cephes sin.c (minimax on |r| ≤ π/4, ~1e-16 relative) and atan.c (rational on |x| ≤ 0.66).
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
# Giles (2010), "Approximating the erfinv function", double precision, the central branch
# w = −ln(1 − x²) < 6.25 in t = w − 3.125, highest power first: XLA's own f64 erf_inv expansion,
# whose operations `_erf_inv_central` repeats one for one (so its bits are XLA's).
_ERFINV_CENTRAL = (
    -3.6444120640178196996e-21, -1.685059138182016589e-19, 1.2858480715256400167e-18, 1.115787767802518096e-17,
    -1.333171662854620906e-16, 2.0972767875968561637e-17, 6.6376381343583238325e-15, -4.0545662729752068639e-14,
    -8.1519341976054721522e-14, 2.6335093153082322977e-12, -1.2975133253453532498e-11, -5.4154120542946279317e-11,
    1.051212273321532285e-09, -4.1126339803469836976e-09, -2.9070369957882005086e-08, 4.2347877827932403518e-07,
    -1.3654692000834678645e-06, -1.3882523362786468719e-05, 0.0001867342080340571352, -0.00074070253416626697512,
    -0.0060336708714301490533, 0.24015818242558961693, 1.6536545626831027356)
_ERFINV_W_CENTRAL = 6.25
_NORMAL_LO = float(np.nextafter(-1.0, 0.0))
"""`jax.random.normal` draws its uniforms on [nextafter(−1, 0), 1)."""
_ERFINV_ROW = 16
"""`erf_inv` gathers the elements outside its central branch in rows of this many."""


def _identity_trip(i, c):
    # A select on the trip index: XLA cannot prove the body to be the identity. One function for
    # every call, so that an eager (unjitted) call finds its loop in JAX's caches instead of
    # tracing and compiling a new one each time.
    return tuple(jnp.where(i >= 0, v, -v) for v in c)


def _materialize_loop(*xs):
    # A loop's results are materialized: ``xs`` pass through two trips of `_identity_trip`.
    return jax.lax.fori_loop(0, 2, _identity_trip, tuple(jnp.asarray(v) for v in xs))


def materialize(*xs):
    """The arrays ``xs`` unchanged, computed once (a fusion barrier on XLA:CPU); a tuple."""
    if not xs:
        return xs
    return _materialize_loop(*xs) if ENABLED else tuple(jnp.asarray(v) for v in xs)


def uncontracted(*xs):
    """The arrays ``xs`` unchanged, each rounded in a kernel of its own (a tuple): a product passed
    through here is not contracted into an FMA with the sum it feeds, in any batch shape."""
    return _materialize_loop(*xs) if xs else xs


def cross(a: ArrayLike, b: ArrayLike) -> Array:
    """a × b over the last axis (length 3), every product rounded (`uncontracted`): the same bits
    as ``jnp.cross`` without FMA, whatever the batch shape."""
    a1, a2 = jnp.roll(a, -1, -1), jnp.roll(a, -2, -1)  # (a_y, a_z, a_x), (a_z, a_x, a_y)
    b1, b2 = jnp.roll(b, -1, -1), jnp.roll(b, -2, -1)
    p, q = uncontracted(a1 * b2, a2 * b1)
    return p - q


@jax.custom_jvp
def _sincos_poly(x):
    x = jnp.asarray(x, jnp.float64)
    j = jnp.round(x * (2.0 / np.pi))
    r = ((x - j * _PIO2_1) - j * _PIO2_2) - j * _PIO2_3
    r = jnp.clip(r, -0.8, 0.8)  # only ever active where |x| is too large to reduce (finite output)
    z = r * r
    s = r + r * z * horner_desc(_SIN_P, z)
    c = 1.0 - 0.5 * z + z * z * horner_desc(_COS_P, z)
    q = j - 4.0 * jnp.floor(0.25 * j)  # quadrant 0…3
    odd, neg_s = (q == 1.0) | (q == 3.0), q >= 2.0
    neg_c = (q == 1.0) | (q == 2.0)
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    return jnp.where(neg_s, -sin, sin), jnp.where(neg_c, -cos, cos)


@_sincos_poly.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_poly(x)
    return (s, c), (c * dx, -s * dx)


def sincos(x: ArrayLike) -> tuple[Array, Array]:
    """(sin x, cos x), x in rad: ~1 ulp for |x| < 1e8, finite for every finite x; derivatives exact."""
    if not ENABLED:
        x = jnp.asarray(x, jnp.float64)
        return jnp.sin(x), jnp.cos(x)
    return _sincos_poly(x)


def half_angle(om: ArrayLike, op: ArrayLike) -> Array:
    """2 arctan2(√om, √op) for om, op ≥ 0 (α from 1 − cos α and 1 + cos α), rad, in [0, π]."""
    s, c = safe_sqrt(om), safe_sqrt(op)
    if not ENABLED:
        return 2.0 * jnp.arctan2(s, c)
    swap = s > c  # θ = π/2 − arctan(c/s)
    lo, hi = jnp.where(swap, c, s), jnp.where(swap, s, c)  # selects, not min/max: exact ties
    mid = lo > _TAN_PI8 * hi  # arctan(lo/hi) = π/4 + arctan((lo − hi)/(lo + hi))
    x = safe_div(jnp.where(mid, lo - hi, lo), jnp.where(mid, lo + hi, hi))
    z = x * x
    t = x + x * (z * horner_desc(_ATAN_P, z) / horner_desc(_ATAN_Q, z))
    t = jnp.where(mid, (np.pi / 4 + 0.5 * _MOREBITS) + t, t)
    return 2.0 * jnp.where(swap, (np.pi / 2 - t) + _MOREBITS, t)


def first_true(mask: ArrayLike, k: int) -> Array:
    """Indices of the first ``k`` (static) True elements of the 1-d ``mask``, in order, then 0s:
    ``jnp.nonzero(mask, size=k, fill_value=0)[0]``, by `jax.lax.top_k` of n − i at the True
    elements (float32: exact up to n = 2^24, beyond which nonzero itself is used).

    Why: XLA:CPU compiles nonzero's cumulative sum and scatter into about twenty kernels, top_k
    (a runtime call for float32) into a few, and each kernel costs a fixed ~10–20 ms to compile
    (the compaction runs inside the loops of `erf_inv` and the descent's constant-action solve).
    It runs about as fast (a sort would be ~8× slower).
    """
    mask = jnp.asarray(mask, bool)
    n = mask.shape[0]
    if not ENABLED or n > 2**24:
        return jnp.nonzero(mask, size=k, fill_value=0)[0]
    _, order = jax.lax.top_k(jnp.where(mask, jnp.arange(n, 0, -1, dtype=jnp.float32), 0.0), k)
    return jnp.where(jnp.arange(k) < jnp.sum(mask), order, 0)


def _erf_inv_central(x):
    """(erf⁻¹ x for w = −ln(1 − x²) < 6.25, whether w < 6.25): XLA's operations on that branch."""
    w = -jnp.log1p(x * -x)
    t = w + (-3.125)
    p = jnp.full_like(x, _ERFINV_CENTRAL[0])
    for c in _ERFINV_CENTRAL[1:]:
        p = c + p * t
    return p * x, w < _ERFINV_W_CENTRAL


@jax.jit
def erf_inv(x: ArrayLike) -> Array:
    """``lax.erf_inv(x)`` for float64 x ∈ [−1, 1]: the same bits (tests/test_xla_cpu.py).

    Why: XLA's float64 erf_inv evaluates one Horner chain of 23 terms whose every coefficient is
    selected among its three branches per element: two thirds of the cost of a normal draw on
    XLA:CPU. The central branch alone holds every x but |x| > 0.99903 (1 in 1000 uniform
    draws): it is evaluated on its own, and the rows of `_ERFINV_ROW` elements that hold one of
    the others by ``lax.erf_inv``, gathered (as many trips as needed), so an element's value
    never depends on the rest of the array. Compiled by itself, as ``lax.erf_inv`` is one fused
    operation: run op by op, the Horner chain would round each product apart where the fused
    kernel contracts some of them into FMAs (1 ulp in ~7 % of the draws).
    """
    x = jnp.asarray(x, jnp.float64)
    if not ENABLED:
        return jax.lax.erf_inv(x)
    shape, size = x.shape, x.size
    rows = -(-size // _ERFINV_ROW)
    x = jnp.pad(x.reshape(-1), (0, rows * _ERFINV_ROW - size)).reshape(rows, _ERFINV_ROW)
    value, central = _erf_inv_central(x)
    k = max(1, min(rows, max(8, rows // 32)))  # ~1.5 % of rows of uniform draws hold a tail one

    def trip(state):
        value, todo = state
        idx = first_true(todo, k)
        at = jnp.where(jnp.arange(k) < jnp.sum(todo), idx, rows)  # out of range: dropped
        value = value.at[at].set(jax.lax.erf_inv(x[idx]), mode="drop")
        return value, todo.at[at].set(False, mode="drop")

    value, _ = jax.lax.while_loop(lambda s: jnp.any(s[1]), trip, (value, ~jnp.all(central, axis=1)))
    return value.reshape(-1)[:size].reshape(shape)


@functools.partial(jax.jit, static_argnums=1)
def normal(key: ArrayLike, shape: tuple[int, ...]) -> Array:
    """``jax.random.normal(key, shape)`` in float64, the same bits: √2 erf⁻¹(u) of its uniforms
    u on [nextafter(−1, 0), 1), by `erf_inv`; compiled by itself, as jax.random.normal is."""
    if not ENABLED:
        return jax.random.normal(key, shape, jnp.float64)
    return np.sqrt(2.0) * erf_inv(jax.random.uniform(key, shape, jnp.float64, _NORMAL_LO, 1.0))
