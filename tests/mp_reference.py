"""mpmath helpers of the tests' references, written against both sides of mpmath 1.4's change of
polynomial coefficient order (descending is deprecated there, and 1.3 knows no ``asc``)."""

import inspect

import mpmath

_ASC = "asc" in inspect.signature(mpmath.polyroots).parameters


def polyval(coeffs, x):
    """c[0] x^n + … + c[n] (coefficients highest power first), by Horner."""
    out = 0
    for c in coeffs:
        out = out * x + c
    return out


def polyroots(coeffs, **kw):
    """All roots of the polynomial with coefficients highest power first (`mpmath.polyroots`)."""
    if _ASC:
        return mpmath.polyroots(list(coeffs)[::-1], asc=True, **kw)
    return mpmath.polyroots(coeffs, **kw)


def action(R, G, a, E, u_in):
    """J = ∫ √f/(1 − u²) du (eq. 7) over the interval of [−1, 1] between the roots of
    f(u) = 2(E − a u)(1 − u²) − (R² + G² − 2RGu) that holds ``u_in`` (mpmath numbers; tanh-sinh
    quadrature split at the interval's eighths)."""
    f = lambda u: 2 * (E - a * u) * (1 - u**2) - (R**2 + G**2 - 2 * R * G * u)  # noqa: E731
    roots = [mpmath.re(r) for r in polyroots([2 * a, -2 * E, 2 * R * G - 2 * a, 2 * E - R**2 - G**2],
                                             maxsteps=400, extraprec=400) if abs(mpmath.im(r)) < mpmath.mpf(10) ** -20]
    lo = max([r for r in roots if r <= u_in] + [mpmath.mpf(-1)])
    hi = min([r for r in roots if r >= u_in] + [mpmath.mpf(1)])
    g = lambda u: mpmath.sqrt(max(f(u), 0)) / (1 - u**2)  # noqa: E731
    return mpmath.quad(g, mpmath.linspace(lo, hi, 9))
