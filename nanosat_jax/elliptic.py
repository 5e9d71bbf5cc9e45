"""Elliptic integrals and Jacobi elliptic functions as differentiable JAX functions.

Conventions follow scipy / Abramowitz–Stegun / DLMF chapter 19 and 22:

- the parameter is ``m = k²``; every complete function also accepts the complementary parameter
  ``m1 = 1 − m``. Pass it whenever you know it more accurately than ``1 − m`` (near the separatrix
  the physics gets ``m1`` from root differences; forming ``1 − m`` there would lose all of it);
- ``Π(n | m) = ∫₀^{π/2} dθ / ((1 − n sin²θ) √(1 − m sin²θ))`` ("−n" sign, as scipy and mpmath);
  :func:`ellippi_article` gives the article's (and GSL's) "+n" form.

Everything is built on Carlson's symmetric integrals R_F, R_D, R_J (DLMF 19.16), computed by the
duplication algorithm (DLMF 19.36.1) with a *fixed* number of steps, and on the descending Landen
(AGM) scheme for the Jacobi functions (DLMF 22.20), also with a fixed number of steps. Fixed trip
counts make every function jit-, vmap-, grad-, jacfwd- and hessian-safe: derivatives are taken
through the iterations, which are exact identities (each duplication step leaves R_F, R_D, R_J
unchanged), so they are as accurate as the values.

Supported domain (full double precision, ≈ 1e-15 relative; see tests/test_elliptic.py):
arguments x, y, z ≥ 0 with at most one of them zero, p > 0, and the ratio of the smallest nonzero
argument to the largest ≥ 1e-300; hence 1 − m ≥ 1e-300 for K, E, Π and the Jacobi functions.
R_J additionally needs p ≤ 1e4 max(x, y, z) and at most one of x, y, z below 1e-100 max(x, y, z):
the duplication does not mix p into λ, so a large p converges only by a factor 4 per step (Π only
ever calls it with p ≤ 2, z = 1).
A partial derivative with respect to an argument that is exactly 0 is infinite (a √ branch point);
hold such an argument constant, as the complete integrals here do. As for ``jnp.sqrt`` at 0, pushing
a forward-mode tangent through a zero argument gives NaN.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._numerics import horner_desc, safe_sqrt

__all__ = [
    "elliprf",
    "elliprd",
    "elliprj",
    "elliprj_complete",
    "ellipk",
    "ellipe",
    "ellip_e_minus_m1k",
    "k_e_series",
    "ellippi",
    "ellippi_article",
    "ellipj",
]

# Duplication steps. Each step shrinks the spread of the arguments by 4 once they are comparable;
# a spread of 1e-300 first needs ~9 square-rooting steps to become comparable. With the degree-5
# Taylor tail (error ~ spread⁶) 14 steps reach double precision at ratio 1e-300; two spare steps.
_N_DUPLICATION = 16
# Landen/AGM steps for the Jacobi functions: AGM(1, √m1) with m1 = 1e-300 converges in 13.
_N_LANDEN = 16
# Bulirsch cel steps for the complete R_J: quadratic in every p > 0; 12 reach ~3e-16 at m1 = 1e-300.
_N_CEL = 12
# |t − 1| below which R_C(1, t) is summed as a series (17 terms: error < 1e-18).
_RC_SERIES_RADIUS = 0.1
_RC_SERIES_TERMS = 17


def _as_float_arrays(*args):
    return jnp.broadcast_arrays(*(jnp.asarray(a, dtype=jnp.float64) for a in args))


def _complement(m, m1):
    """Broadcast (m, m1); m1 defaults to 1 − m (exact to rounding only when m is not near 1)."""
    if m1 is None:
        (m,) = _as_float_arrays(m)
        return m, 1.0 - m
    return tuple(_as_float_arrays(m, m1))


def _rd_tail(X, Y, Z, P):
    """Taylor tail shared by R_D and R_J (DLMF 19.36.2, Carlson 1995 eq. 2.19): P = Z for R_D."""
    e2 = X * Y + X * Z + Y * Z - 3 * P**2
    e3 = X * Y * Z + 2 * e2 * P + 4 * P**3
    e4 = (2 * X * Y * Z + e2 * P + 3 * P**3) * P
    e5 = X * Y * Z * P**2
    return (
        1
        - 3 * e2 / 14
        + e3 / 6
        + 9 * e2**2 / 88
        - 3 * e4 / 22
        - 9 * e2 * e3 / 52
        + 3 * e5 / 26
    )


def _rc_one(t):
    """R_C(1, t) for t > 0 (DLMF 19.2.18–19), smooth through t = 1 and accurate as t → 0."""
    e = t - 1
    near_one = jnp.abs(e) < _RC_SERIES_RADIUS
    # Σ (−e)^k / (2k + 1): the Taylor series of both closed forms about t = 1, by Horner.
    series = jnp.zeros_like(e)
    for k in reversed(range(_RC_SERIES_TERMS)):
        series = 1 / (2 * k + 1) - e * series
    e_safe = jnp.where(near_one, 1.0, e)  # keeps the unused branches finite under AD
    s = jnp.sqrt(jnp.abs(e_safe))
    above = jnp.arctan(s) / s
    t_below = jnp.where(e_safe < 0, t, 0.5)
    below = jnp.log((1 + s) / jnp.sqrt(t_below)) / s  # = artanh(s)/s without forming 1 − s
    return jnp.where(near_one, series, jnp.where(e_safe > 0, above, below))


def elliprf(
    x: Float[ArrayLike, "..."], y: Float[ArrayLike, "..."], z: Float[ArrayLike, "..."]
) -> Float[Array, "..."]:
    """Carlson's R_F(x, y, z) = ½ ∫₀^∞ dt / √((t + x)(t + y)(t + z))  (DLMF 19.16.1).

    x, y, z ≥ 0, at most one of them zero. Same argument order and values as scipy.special.elliprf.
    """
    return _rf_rd(*_as_float_arrays(x, y, z))[0]


def elliprd(
    x: Float[ArrayLike, "..."], y: Float[ArrayLike, "..."], z: Float[ArrayLike, "..."]
) -> Float[Array, "..."]:
    """Carlson's R_D(x, y, z) = (3/2) ∫₀^∞ dt / (√((t + x)(t + y)) (t + z)^{3/2})  (DLMF 19.16.5).

    x, y ≥ 0 (not both zero), z > 0. Symmetric in x, y only; as scipy.special.elliprd.
    """
    return _rf_rd(*_as_float_arrays(x, y, z))[1]


def _rf_rd_step(j, carry):
    """One duplication step of `_rf_rd` (at module level, as the other loop bodies: an unjitted call
    finds its loop in JAX's caches instead of compiling it again)."""
    x, y, z, a_f, a_d, rd_sum, scale = carry
    sx, sy, sz = jnp.sqrt(x), jnp.sqrt(y), jnp.sqrt(z)
    lam = sx * sy + sy * sz + sz * sx
    rd_sum = rd_sum + scale / (sz * (z + lam))
    quarter = lambda v: (v + lam) / 4  # the duplication theorem, DLMF 19.26.18
    return quarter(x), quarter(y), quarter(z), quarter(a_f), quarter(a_d), rd_sum, scale / 4


def _rf_rd(x, y, z):
    """R_F(x, y, z) and R_D(x, y, z) from one duplication sequence (both use the same steps).

    The first step is taken outside the loop: a constant zero argument, as in K = R_F(0, m1, 1),
    then stays a constant, whereas a loop carry would give it a zero tangent and √0 turns that
    into 0·∞ = NaN under differentiation.
    """
    a_f = (x + y + z) / 3
    a_d = (x + y + 3 * z) / 5
    # Deviations scaled by 4^-j stay exact differences of the *initial* arguments (Carlson 1995).
    dx_f, dy_f = a_f - x, a_f - y
    dx_d, dy_d = a_d - x, a_d - y

    carry = _rf_rd_step(0, (x, y, z, a_f, a_d, jnp.zeros_like(x), jnp.ones_like(x)))
    _, _, _, a_f, a_d, rd_sum, scale = jax.lax.fori_loop(1, _N_DUPLICATION, _rf_rd_step, carry)
    X, Y = scale * dx_f / a_f, scale * dy_f / a_f
    Z = -(X + Y)
    e2, e3 = X * Y - Z**2, X * Y * Z
    rf = (1 - e2 / 10 + e3 / 14 + e2**2 / 24 - 3 * e2 * e3 / 44) / jnp.sqrt(a_f)
    X, Y = scale * dx_d / a_d, scale * dy_d / a_d
    Z = -(X + Y) / 3
    rd = 3 * rd_sum + scale * _rd_tail(X, Y, Z, Z) / (a_d * jnp.sqrt(a_d))
    return rf, rd


def _rj_step(j, carry):
    """One duplication step of `elliprj`."""
    x, y, z, p, a, rj_sum, scale = carry
    # √ with a zero derivative at 0: an argument that is a constant 0 (x of the complete
    # integrals) enters the loop carry with a zero tangent, which √'s infinite slope would
    # turn into NaN. The loop then holds every step (a step before it, on the constant, would
    # be a second copy of the step for XLA to compile).
    sx, sy, sz = safe_sqrt(x), safe_sqrt(y), safe_sqrt(z)
    lam = sx * sy + sy * sz + sz * sx
    # Carlson's (1979) R_C(alpha, beta) term, alpha = root², beta = p (p + λ)²: both are sums of
    # positive terms, so beta/alpha keeps full precision even where it is ~1e-30 (p far below
    # x, y, z), and working with root = √alpha avoids underflow down to p ~ 1e-300.
    root = p * (sx + sy + sz) + sx * sy * sz
    ratio = (jnp.sqrt(p) * (p + lam) / root) ** 2
    rj_sum = rj_sum + scale * _rc_one(ratio) / root
    quarter = lambda v: (v + lam) / 4
    return quarter(x), quarter(y), quarter(z), quarter(p), quarter(a), rj_sum, scale / 4


def elliprj(
    x: Float[ArrayLike, "..."],
    y: Float[ArrayLike, "..."],
    z: Float[ArrayLike, "..."],
    p: Float[ArrayLike, "..."],
) -> Float[Array, "..."]:
    """Carlson's R_J(x, y, z, p) = (3/2) ∫₀^∞ dt / ((t + p) √((t + x)(t + y)(t + z)))  (DLMF 19.16.2).

    x, y, z ≥ 0 with at most one zero, and p > 0 (the Cauchy principal value for p < 0 is not
    implemented; :func:`ellippi` reaches n > 1 through a transformation instead). As scipy's elliprj.
    """
    x, y, z, p = _as_float_arrays(x, y, z, p)
    a = (x + y + z + 2 * p) / 5
    dx, dy, dz = a - x, a - y, a - z

    carry = (x, y, z, p, a, jnp.zeros_like(x), jnp.ones_like(x))
    _, _, _, _, a, rj_sum, scale = jax.lax.fori_loop(0, _N_DUPLICATION, _rj_step, carry)
    X, Y, Z = scale * dx / a, scale * dy / a, scale * dz / a
    P = -(X + Y + Z) / 2
    return 3 * rj_sum + scale * _rd_tail(X, Y, Z, P) / (a * jnp.sqrt(a))


def elliprj_complete(y: Float[ArrayLike, "..."], p: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """The complete R_J(0, y, 1, p) (DLMF 19.16.2) for 0 < y ≤ 1, p > 0: 3 cel(√y, p, 0, 1).

    Bulirsch's general complete integral cel(k_c, p, a, b) = ∫₀^{π/2} (a cos²θ + b sin²θ) dθ /
    ((cos²θ + p sin²θ) √(cos²θ + k_c² sin²θ)) (Bulirsch 1969, Numer. Math. 13, 305; the
    iteration of Numerical Recipes §6.11) converges quadratically for every p > 0, so
    ``_N_CEL`` = 12 fixed steps (a few divisions and one √ each) give ≈ 1e-15 relative from
    y = 1e-300 and p = 1e-30 to p ~ 1e3 (tests/test_elliptic.py). With a = 0, b = 1 the integrand
    is sin²θ/((1 + n sin²θ)√(1 − m sin²θ)) = (K − Π_article(n))/n, p = 1 + n, m = 1 − y, which is
    R_J/3 without the cancellation of K − Π at small n. An order of magnitude cheaper than the
    duplication of `elliprj` (whose every step evaluates R_C), and differentiable through the steps.
    """
    y, p = _as_float_arrays(y, p)
    qc = jnp.sqrt(y)
    e, em = qc, jnp.ones_like(qc)
    sp = jnp.sqrt(p)
    a, b = jnp.zeros_like(qc), 1.0 / sp
    for _ in range(_N_CEL):
        f = a
        a = a + b / sp
        g = e / sp
        b = 2.0 * (b + f * g)
        sp = g + sp
        g = em
        em = em + qc
        qc = 2.0 * jnp.sqrt(e)
        e = qc * em
    return (1.5 * jnp.pi) * (b + a * em) / (em * (em + sp))


def ellipk(m: Float[ArrayLike, "..."], m1: Float[ArrayLike, "..."] | None = None) -> Float[Array, "..."]:
    """Complete elliptic integral of the first kind K(m) = ∫₀^{π/2} dθ / √(1 − m sin²θ).

    K = R_F(0, m1, 1) (DLMF 19.25.1) depends on m1 = 1 − m alone; when ``m1`` is given, ``m`` only
    sets the broadcast shape. m ≤ 1 (m < 0 allowed); K(1) = inf. As scipy.special.ellipk(m).
    """
    m, m1 = _complement(m, m1)
    return _k_e_carlson(m1)[0]


def _k_e_carlson(m1):
    """R_F(0, m1, 1) and R_D(0, m1, 1), the Carlson forms of K and E (DLMF 19.25.1)."""
    return _rf_rd(jnp.zeros_like(m1), m1, jnp.ones_like(m1))


# Monomial coefficients (highest power first) in t = 4y − 1, y ∈ [0, ½], of (1) K(y) = R_F(0, 1 − y, 1),
# (2) R_D(0, 1 − y, 1), (3) K(1 − y) + ln(y) K(y)/π and (4) E(1 − y) + y ln(y) R_D(0, 1 − y, 1)/(3π):
# all four analytic on the disc |y| < 1 (DLMF 19.12.1–2: the logarithmic parts of K and E about m = 1
# are −ln(m1) K(m1)/π and −m1 ln(m1) R_D(0, 1 − m1, 1)/(3π)). Chebyshev interpolants at 64 points
# in 40-digit mpmath, truncated below 2e-18 relative, converted to monomials (every coefficient is
# positive: Horner stays well conditioned). Regenerated and checked in tests/test_elliptic.py.
_KE_K = (
    4.150370768551672e-12, 1.269430287293583e-11, 1.7132785192378066e-11, 5.619364400272212e-11,
    2.3316774838931674e-10, 7.382342479369763e-10, 2.286393381281406e-09, 7.348016036002721e-09,
    2.3776754886743042e-08, 7.717381015043952e-08, 2.521623921231211e-07, 8.306601114575585e-07,
    2.7628465012402813e-06, 9.299104123728903e-06, 3.1769955236896595e-05, 0.00011066757357677989,
    0.00039573817098694875, 0.001468987169359888, 0.005775663647201184, 0.025095277399417987,
    0.1354329621533201, 1.685750354812596,
)
_KE_RD = (
    1.2245253617272358e-11, 3.7422428173609233e-11, 5.034971088080186e-11, 1.649811532624432e-10,
    6.846797730633065e-10, 2.1648650869547487e-09, 6.69331639127669e-09, 2.147450935478494e-08,
    6.935342065290845e-08, 2.2459406798850369e-07, 7.318936367053984e-07, 2.403301814489293e-06,
    7.962791255737724e-06, 2.6673210000988187e-05, 9.057710142954458e-05, 0.00031302100494662473,
    0.0011072616860033772, 0.0040462181842304485, 0.015521860397751967, 0.0645433240423965,
    0.31546667300082765, 2.6194577456780266,
)
_KE_PK = (
    1.5088012035629774e-12, 4.928475821599519e-12, 9.420557526868313e-12, 3.2786929040460856e-11,
    1.2758485160389042e-10, 4.422270024760375e-10, 1.5387103468270277e-09, 5.4872068107442435e-09,
    1.9895329555965983e-08, 7.352554358328578e-08, 2.7837579962642066e-07, 1.086647130556316e-06,
    4.413518694948363e-06, 1.89148770852866e-05, 8.751988228613213e-05, 0.00045571015470283167,
    0.0029122812677871857, 0.028876927342018157, 1.4126425650163983,
)
_KE_PE = (
    1.5725654672593424e-12, 5.149955463653885e-12, 9.911331847199138e-12, 3.461041283331037e-11,
    1.3498004824744944e-10, 4.700321801379058e-10, 1.644725085147916e-09, 5.90328632110585e-09,
    2.1572214902833322e-08, 8.050214245821604e-08, 3.08584262966449e-07, 1.2242990246906105e-06,
    5.08456991477847e-06, 2.2506890040518304e-05, 0.00010959592320432119, 0.0006256681764514964,
    0.004937794546575309, 0.11913507630971892, 1.1147317556030956,
)


def k_e_series(m1: Float[ArrayLike, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """R_F(0, m1, 1) and R_D(0, m1, 1) (K and 3(K − E)/m, DLMF 19.25.1) by polynomials, 0 ≤ m1 ≤ 1.

    The fast form of ``(elliprf(0, m1, 1), elliprd(0, m1, 1))`` for the complementary parameter
    m1 = 1 − m (dimensionless; K = R_F, E = R_F − (m/3) R_D). With the four polynomials (1)–(4)
    in y ∈ [0, ½] (interpolants of 40-digit mpmath values; their definition and coefficients are
    in the module source): m ≤ ½: (1), (2) in y = m. m > ½: y = m1, K = (3) − ln(m1) (1)/π,
    E = (4) − m1 ln(m1) (2)/(3π) (DLMF 19.12.1–2) and R_D = 3(K − E)/m (no cancellation for
    m ≥ ½). About 80 multiply-adds, one logarithm and one division, with no loop: the same
    values as the Carlson duplication (`elliprf`, `elliprd`) to ~2e-15 relative (against mpmath:
    ≤ 3e-16 for R_F, ≤ 1.2e-15 for R_D; tests), and a quarter of the time of an AGM on XLA:CPU,
    whose 13 loop trips move all its state through memory.
    m1 = 0 gives inf for both. Derivatives are those of the polynomials (~4e-15 relative).
    """
    m1 = jnp.asarray(m1, jnp.float64)
    large = m1 < 0.5  # m > ½
    y = jnp.where(large, m1, 1.0 - m1)
    t = 4.0 * y - 1.0
    kc, dc = horner_desc(_KE_K, t), horner_desc(_KE_RD, t)
    pk, pe = horner_desc(_KE_PK, t), horner_desc(_KE_PE, t)
    ok = m1 > 0
    lg = jnp.log(jnp.where(large & ok, y, 1.0))
    k_l = pk - lg * kc / jnp.pi
    e_l = pe - y * lg * dc / (3.0 * jnp.pi)
    rd_l = 3.0 * (k_l - e_l) / jnp.where(large, 1.0 - m1, 1.0)
    rf = jnp.where(large, jnp.where(ok, k_l, jnp.inf), kc)
    rd = jnp.where(large, jnp.where(ok, rd_l, jnp.inf), dc)
    return rf, rd


def _along_unit_line(dm, dm1):
    """The change of m along m + m1 = 1 from the tangents of both.

    E = R_F − (m/3) R_D has partials of order 1/m1 in m1 that cancel to O(log m1) along the line,
    so the derivative rules below use the closed forms (DLMF 19.4.1–2) in m instead. For
    consistent inputs dm1 = −dm and this is just dm.
    """
    return (dm - dm1) / 2


@jax.custom_jvp
def _ellipe(m, m1):
    rf, rd = _k_e_carlson(m1)
    return rf - m * rd / 3


@_ellipe.defjvp
def _ellipe_jvp(primals, tangents):
    m, m1 = primals
    rf, rd = _k_e_carlson(m1)
    # dE/dm = (E − K)/(2m) = −R_D(0, m1, 1)/6, finite at m = 0.
    return rf - m * rd / 3, -rd / 6 * _along_unit_line(*tangents)


@jax.custom_jvp
def _ellip_e_minus_m1k(m, m1):
    rf, rd = _k_e_carlson(m1)
    return m * (rf - rd / 3)


@_ellip_e_minus_m1k.defjvp
def _ellip_e_minus_m1k_jvp(primals, tangents):
    m, m1 = primals
    rf, rd = _k_e_carlson(m1)
    # d(E − m1 K)/dm = K/2 (from DLMF 19.4.1–2).
    return m * (rf - rd / 3), rf / 2 * _along_unit_line(*tangents)


def ellipe(m: Float[ArrayLike, "..."], m1: Float[ArrayLike, "..."] | None = None) -> Float[Array, "..."]:
    """Complete elliptic integral of the second kind E(m) = ∫₀^{π/2} √(1 − m sin²θ) dθ.

    E = R_F(0, m1, 1) − (m/3) R_D(0, m1, 1) (DLMF 19.25.1). m ≤ 1. As scipy.special.ellipe(m).
    Derivatives assume m + m1 = 1: dE/dm = (E − K)/(2m) (DLMF 19.4.2), applied to (dm − dm1)/2.
    """
    return _ellipe(*_complement(m, m1))


def ellip_e_minus_m1k(
    m: Float[ArrayLike, "..."], m1: Float[ArrayLike, "..."] | None = None
) -> Float[Array, "..."]:
    """E(m) − (1 − m) K(m) = m (R_F − R_D/3), Carlson arguments (0, m1, 1), without cancellation.

    The difference is O(m) as m → 0 (≈ π m / 4) and the two-term form loses all digits there; this
    form is exact. It also gives dK/dm = (E − m1 K)/(2 m m1) (DLMF 19.4.1) at small m.
    Derivatives assume m + m1 = 1: d(E − m1 K)/dm = K/2, applied to (dm − dm1)/2.
    """
    return _ellip_e_minus_m1k(*_complement(m, m1))


def ellippi(
    n: Float[ArrayLike, "..."],
    m: Float[ArrayLike, "..."],
    m1: Float[ArrayLike, "..."] | None = None,
) -> Float[Array, "..."]:
    """Complete elliptic integral of the third kind Π(n | m) = ∫₀^{π/2} dθ / ((1 − n sin²θ) √(1 − m sin²θ)).

    "−n" convention of Abramowitz–Stegun, scipy and mpmath; m ≤ 1, any real n ≠ 1; for n > 1 the
    integral is a Cauchy principal value (as mpmath.ellippi). For |n| ≤ 1,
    Π = R_F(0, m1, 1) + (n/3) R_J(0, m1, 1, 1 − n) (DLMF 19.25.2). For |n| > 1 that sum cancels
    (Π ~ π/(2√−n) as n → −∞), so with n' = m/n (DLMF 19.7.9 and its principal-value form 19.6.5):
    Π(n | m) = −(n'/3) R_J(0, m1, 1, 1 − n') + [n < −1] π / (2 √((1 − n)(1 − n'))).
    """
    m, m1 = _complement(m, m1)
    n, m, m1 = _as_float_arrays(n, m, m1)
    transform = jnp.abs(n) > 1
    n_eff = jnp.where(transform, m / jnp.where(transform, n, 2.0), n)
    zeros, ones = jnp.zeros_like(m1), jnp.ones_like(m1)
    tail = n_eff / 3 * elliprj(zeros, m1, ones, 1 - n_eff)
    below = n < -1
    radicand = jnp.where(below, (1 - n) * (1 - n_eff), 1.0)  # negative for n > 1: keep out of AD
    circular = jnp.where(below, jnp.pi / (2 * jnp.sqrt(radicand)), 0.0)
    k = _k_e_carlson(m1)[0]
    return jnp.where(transform, circular - tail, k + tail)


def ellippi_article(
    n: Float[ArrayLike, "..."],
    m: Float[ArrayLike, "..."],
    m1: Float[ArrayLike, "..."] | None = None,
) -> Float[Array, "..."]:
    """The article's (and GSL's) "+n" Π: ∫₀^{π/2} dθ / ((1 + n sin²θ) √(1 − m sin²θ)), m = k².

    Π_article(n, k) = Π(−n | k²) = R_F(0, 1 − k², 1) − (n/3) R_J(0, 1 − k², 1, 1 + n); see
    docs/physics.md, eq. 7. Regular for n > −1; large n > 1 (α passing near 0) uses the n → m/n form.
    """
    return ellippi(-jnp.asarray(n, dtype=jnp.float64), m, m1)


def _landen_descend(carry, _):
    """One descending Landen step of `ellipj`: (a, b, c)_n → (a, b, c)_{n+1}, with (a_n, c_n/a_n, b_n/a_n)."""
    a, b, c = carry
    a_next = (a + b) / 2
    # c_{n+1} = (a_n − b_n)/2 = c_n²/(4 a_{n+1}); (c_n/a_n)² + (b_n/a_n)² = 1 exactly.
    return (a_next, jnp.sqrt(a * b), c**2 / (4 * a_next)), (a, c / a, b / a)


def _landen_ascend(phi, modulus):
    """φ_{n−1} = (φ_n + arcsin(r sin φ_n))/2 (DLMF 22.20.2), r = c_n/a_n, s = b_n/a_n = √(1 − r²).

    As r → 1 (m → 1) and sin φ → ±1, arcsin(r sin φ) is ill-conditioned; with φ = jπ + ψ,
    |ψ| ≤ π/2 and θ = arcsin(r sin ψ), the small angle δ = ψ − θ is formed from sums of positive
    terms instead: sin δ ∝ s² sin ψ, cos δ ∝ cos ψ cos θ + r sin²ψ, with cos θ = √(cos²ψ + s² sin²ψ).
    """
    r, s = modulus
    j = jnp.round(phi / jnp.pi)
    psi = phi - j * jnp.pi
    sin_psi, cos_psi = jnp.sin(psi), jnp.cos(psi)
    cos_theta = jnp.sqrt(cos_psi**2 + (s * sin_psi) ** 2)
    delta = jnp.arctan2(
        s**2 * sin_psi, (cos_theta + r * cos_psi) * (cos_psi * cos_theta + r * sin_psi**2)
    )
    even = jnp.mod(j, 2) == 0
    return j * jnp.pi / 2 + jnp.where(even, psi - delta / 2, delta / 2), None


def ellipj(
    u: Float[ArrayLike, "..."],
    m: Float[ArrayLike, "..."],
    m1: Float[ArrayLike, "..."] | None = None,
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Jacobi elliptic functions (sn, cn, dn, am)(u | m), as scipy.special.ellipj(u, m).

    Descending Landen transformation / AGM (DLMF 22.20.1–2) started from b₀ = √m1, so m → 1 keeps
    all the digits carried by m1 (scipy's ellipj, given m only, is wrong by O(1) at 1 − m ~ 1e-13).
    0 ≤ m ≤ 1 with m1 ≥ 1e-300 (m < 0 also works). dn = √(m1 + m cn²) avoids 1 − m sn² cancelling.
    sn, cn, dn have absolute error ~1e-16 (times |u| for large |u|); near a zero of cn the
    relative error of cn is that absolute error divided by |cn|.
    """
    m, m1 = _complement(m, m1)
    u, m, m1 = _as_float_arrays(u, m, m1)
    b = jnp.sqrt(m1)
    # a₁, b₁, c₁ from a₀ = 1, b₀ = √m1; c₁ = (1 − √m1)/2 written without cancellation at small m.
    a, b, c = (1 + b) / 2, jnp.sqrt(b), m / (2 * (1 + b))

    _, (means, cosines, sines) = jax.lax.scan(_landen_descend, (a, b, c), None, length=_N_LANDEN)
    # At level N the modulus c_N/a_N is ~0, where am(v) = v with v = 2^N a_N u.
    phi = 2.0**_N_LANDEN * means[-1] * u
    am, _ = jax.lax.scan(_landen_ascend, phi, (cosines, sines), reverse=True)
    sn, cn = jnp.sin(am), jnp.cos(am)
    return sn, cn, jnp.sqrt(m1 + m * cn**2), am
