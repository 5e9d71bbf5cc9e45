"""XLA:CPU workarounds, each with a plain-jnp fallback behind one switch.

Why: XLA:CPU evaluates ``sin``, ``cos`` and ``atan2`` by scalar libm calls that do not vectorize, and it fuses a cheap-looking producer into every consumer kernel, so a
shared intermediate is recomputed (with everything it depends on) in each of them. The closed
form spends much of its time on those two effects (benchmarks/bench_averaging.py measures them). This module holds the replacements:

- `sincos`: (sin x, cos x) by Cody–Waite reduction and Cephes' minimax polynomials (~1 ulp),
  vectorizable;
- `half_angle`: 2 arctan2(√om, √op) by Cephes' rational arctangent (~1 ulp), vectorizable;
- `materialize`: computes arrays once (a fusion barrier XLA:CPU keeps: it drops
  ``lax.optimization_barrier`` there); values and derivatives are the identity's.

XLA:CPU also lets LLVM contract a product and the sum it feeds, a + b·c, into one FMA (one
rounding instead of two) wherever instruction selection finds the pattern, and whether it does
depends on the generated code, so on the shape of the arrays: on (n, 3) arrays the scalar loop of
a small batch contracts every component of ω_rel + n e_N, the vectorized loop of a larger one
only some. The last bit of a sum of products then depends on the batch it was computed in. So:

- `uncontracted`: arrays rounded on their own (the same barrier) before they are summed;
- `cross`: a × b with each product rounded before the difference.

These two are not behind the switch: they keep numbers independent of the batch shape.

Switch: the environment variable ``NANOSAT_JAX_XLA_CPU=0``, read once at import, selects the
plain jnp versions (``jnp.sin``/``jnp.cos``, ``jnp.arctan2``, the identity). Results agree to
~1e-15 either way (tests/test_xla_cpu.py runs the closed form both ways in two processes): no
number of the library may depend on the switch or on how XLA fuses the computation.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ._numerics import horner_desc, safe_div, safe_sqrt

__all__ = ["ENABLED", "cross", "half_angle", "materialize", "sincos", "uncontracted"]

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


def _materialize_loop(*xs):
    # A loop's results are materialized: ``xs`` pass through two trips of a loop whose body XLA
    # cannot prove to be the identity (a select on the trip index).
    body = lambda i, c: tuple(jnp.where(i >= 0, v, -v) for v in c)  # noqa: E731
    return jax.lax.fori_loop(0, 2, body, tuple(jnp.asarray(v) for v in xs))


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
