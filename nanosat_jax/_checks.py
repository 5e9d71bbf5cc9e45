"""Shared validation of user input: one-line errors naming the field, the value and the range.

Every public entry point checks its inputs with these helpers before computing, so bad input
gives a clear ``ValueError`` (``TypeError`` never: callers catch one exception type), never a
plausible number. Checks run on concrete values only; inside ``jit``/``grad`` the values are
tracers and were validated where the user built them.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Collection

import jax
import numpy as np

from .constants import MIN_ORBIT_ALTITUDE

__all__ = ["check_altitude", "check_descent_altitudes", "check_count", "check_real", "check_choice", "check_float64", "require_x64", "is_concrete"]


def is_concrete(x: object) -> bool:
    """True if ``x`` holds a value known now (not a tracer inside jit/grad/vmap)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(x))


def _fmt(value) -> str:
    return repr(value) if isinstance(value, (str, bool)) or value is None else f"{value!r}"


def check_count(name: str, value: object, lo: int = 1, hi: int | None = None) -> int:
    """``value`` as an int in [lo, hi], else ValueError. bool and float are refused (``n = true``
    or ``n = 1e6`` is a mistake, not a count); numpy integers are accepted."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {_fmt(value)} ({type(value).__name__})")
    value = int(value)
    if value < lo or (hi is not None and value > hi):
        allowed = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be an integer in {allowed}, got {value}")
    return value


def check_real(
    name: str,
    value: object,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a finite float in the interval, else ValueError (bool and str are refused)."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(value, (numbers.Real, np.ndarray, jax.Array)):
        raise ValueError(f"{name} must be a real number, got {_fmt(value)} ({type(value).__name__})")
    arr = np.asarray(value)
    if arr.shape != () or not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name} must be a real scalar, got {_fmt(value)}")
    v = float(arr)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        left = "(" if lo_open or lo == -math.inf else "["
        right = ")" if hi_open or hi == math.inf else "]"
        u = f" {unit}" if unit else ""
        got = f" {unit.split()[0]}" if unit else ""
        raise ValueError(f"{name} must be finite and in {left}{lo:g}, {hi:g}{right}{u}, got {v!r}{got}")
    return v


def check_altitude(name: str, value: object, atmosphere: object = None) -> float:
    """``value`` as an orbital altitude in metres: finite, at least `MIN_ORBIT_ALTITUDE` and
    within ``atmosphere``'s range [h_min, h_max] where one is given, else ValueError."""
    lo, hi, unit = MIN_ORBIT_ALTITUDE, math.inf, "m (an orbital altitude, in metres)"
    if atmosphere is not None:
        lo, hi = max(lo, float(atmosphere.h_min)), float(atmosphere.h_max)
        unit = "m (an orbital altitude in metres, within the atmosphere's range)"
    return check_real(name, value, lo, hi, unit=unit)


def check_descent_altitudes(where: str, H: object, H_star: object) -> None:
    """``H`` and ``H_star`` (either None: not checked) as orbital altitudes (`check_altitude`),
    named ``{where}H`` and ``{where}H_star``, with H_star ≤ H: the descent only goes down."""
    H = None if H is None else check_altitude(f"{where}H", H)
    H_star = None if H_star is None else check_altitude(f"{where}H_star", H_star)
    if H is not None and H_star is not None and not H_star <= H:
        raise ValueError(f"{where}H_star must lie at or below the separation altitude H (the descent only goes down), "
                         f"got H_star = {H_star:g} m > H = {H:g} m")


def check_choice(name: str, value: object, choices: Collection[str]) -> str:
    """``value`` if it is one of ``choices``, else ValueError listing them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {_fmt(value)}")
    return value


def require_x64(where: str) -> None:
    """RuntimeError unless JAX computes in float64 (``jax_enable_x64``), which the physics needs.

    Importing nanosat_jax turns it on; turning it off afterwards would make every study silently
    compute in float32.
    """
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{where}: JAX float64 is off (jax_enable_x64 = False); nanosat_jax needs it: call "
            "jax.config.update('jax_enable_x64', True) (importing nanosat_jax does) and do not turn it off"
        )


def check_float64(name: str, tree: object) -> None:
    """ValueError if a floating-point leaf of ``tree`` is not float64.

    An array made before ``import nanosat_jax`` (or with x64 off) is float32: its values were
    already rounded to 7 digits, which float64 arithmetic afterwards cannot undo.
    """
    for leaf in jax.tree.leaves(tree):
        dtype = getattr(leaf, "dtype", None)
        if dtype is not None and np.issubdtype(dtype, np.floating) and dtype != np.float64:
            raise ValueError(
                f"{name} holds a {dtype} array: nanosat_jax computes in float64; build it after "
                "`import nanosat_jax` (which enables x64) or convert it with jnp.asarray(x, jnp.float64)"
            )
