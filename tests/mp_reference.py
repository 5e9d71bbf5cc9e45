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
