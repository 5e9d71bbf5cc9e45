"""Eqs. (1) + (2) for heyoka (Taylor integrator, LLVM-compiled), the brute-force engine the
Monte Carlo benchmark compares with besides this project's diffrax integrator.

The model is the library's, term for term: eq. (1) in the non-singular form of `motion`
(the branch on cos α ≥ 0 becomes a heyoka ``select``), β(α) = Σ a_σi cosⁱα, circular-orbit
V(H), g(H), and the smooth USSA76 density — the C¹ Hermite interpolant of log ρ, written as a
chain of ``select`` over the knots that a descent between ``H_low`` and ``H_high`` can reach.
So heyoka and diffrax integrate the same equations and their α_max can be compared to the
tolerance. heyoka is optional (``pip install heyoka``); `available()` says whether it imports.
"""

import numpy as np

from nanosat_jax.atmosphere import _USSA76_KNOTS, _USSA76_LOG_RHO, _USSA76_SLOPES
from nanosat_jax.constants import MU_EARTH, R_EARTH

try:
    import heyoka as hy
except ImportError:  # pragma: no cover - optional engine
    hy = None


MEGAMETRE = 1e6


def available() -> bool:
    return hy is not None


def _log_density(H, H_low, H_high):
    """log ρ(H) of `USSA76(smooth=True)` on the knot intervals covering [H_low, H_high]."""
    knots, values, slopes = _USSA76_KNOTS, _USSA76_LOG_RHO, _USSA76_SLOPES
    first = max(int(np.searchsorted(knots, H_low, side="right")) - 1, 0)
    last = min(int(np.searchsorted(knots, H_high, side="right")) - 1, knots.size - 2)
    expr = None
    for i in range(last, first - 1, -1):  # innermost: the highest interval
        dx = knots[i + 1] - knots[i]
        m0, m1 = slopes[i], slopes[i + 1]
        secant = (values[i + 1] - values[i]) / dx
        t = (H - knots[i]) / dx
        piece = values[i] + dx * t * (m0 + t * ((3 * secant - 2 * m0 - m1) + t * (m0 + m1 - 2 * secant)))
        expr = piece if expr is None else hy.select(hy.lt(H, knots[i + 1]), piece, expr)
    return expr


def _centrifugal(alpha, R, G):
    """`motion._centrifugal`: (G − R cos α)(R − G cos α)/sin³α without the 0/0 at α = 0, π."""
    c, s3, half = hy.cos(alpha), hy.sin(alpha) ** 3, 0.5 * alpha
    near_zero = -((G - R) ** 2) * c / s3 + R * G * hy.sin(half) / (2.0 * hy.cos(half) ** 3)
    near_pi = -((G + R) ** 2) * c / s3 + R * G * hy.cos(half) / (2.0 * hy.sin(half) ** 3)
    return hy.select(hy.gte(c, 0.0), near_zero, near_pi)


def descent_integrator(satellite, H_low: float, H_high: float, tol: float):
    """A `heyoka.taylor_adaptive` of state (α, α̇, H / 1000 km) with parameters (R, G), rad/s.

    heyoka's error control is absolute below and relative above a state norm of 1, the norm
    taken over the whole state: H in metres (~4e5) would loosen α's error 4e5-fold, H in
    megametres keeps every component O(1).

    Eq. (1): α̈ = a(H) sin α − centrifugal; eq. (2): Ḣ = −2 β(α) q V / g = −β(α) ρ √(μ r),
    r = R_E + H; a(H) = m0 ρ V² S l / (2 Jn) = m0 S l ρ μ / (2 Jn r).
    """
    alpha, alpha_dot, h = hy.make_vars("alpha", "alpha_dot", "h")
    R, G = hy.par[0], hy.par[1]
    H = MEGAMETRE * h
    rho = hy.exp(_log_density(H, H_low, H_high))
    r = R_EARTH + H
    c = hy.cos(alpha)
    coeffs = [float(x) for x in np.asarray(satellite.ballistic_coeffs)]
    beta = coeffs[-1]
    for k in coeffs[-2::-1]:
        beta = beta * c + k
    k_a = float(satellite.m0 * satellite.S * satellite.l / (2.0 * satellite.Jn)) * MU_EARTH
    a = k_a * rho / r
    system = [
        (alpha, alpha_dot),
        (alpha_dot, a * hy.sin(alpha) - _centrifugal(alpha, R, G)),
        (h, -beta * rho * hy.sqrt(MU_EARTH * r) / MEGAMETRE),
    ]
    return hy.taylor_adaptive(system, [0.1, 0.0, H_high / MEGAMETRE], tol=tol, pars=[0.0, 0.0], compact_mode=True)


def ensemble_grid(ta, R, G, alpha0, alpha_dot0, H0, grid):
    """Propagate one copy of ``ta`` per sample over ``grid`` (s, starting at 0) with heyoka's
    thread-parallel ensemble; returns α and H on the grid, shape (n, len(grid))."""
    R, G, alpha0, alpha_dot0 = (np.asarray(x, dtype=float) for x in (R, G, alpha0, alpha_dot0))

    def gen(ta, i):
        ta.time = 0.0
        ta.state[:] = [alpha0[i], alpha_dot0[i], H0 / MEGAMETRE]
        ta.pars[:] = [R[i], G[i]]
        return ta

    runs = hy.ensemble_propagate_grid(ta, np.asarray(grid, dtype=float), R.size, gen)
    for run in runs:
        if run[1] != hy.taylor_outcome.time_limit:
            raise RuntimeError(f"heyoka stopped early: {run[1]}")
    states = np.stack([run[-1] for run in runs])
    return states[:, :, 0], MEGAMETRE * states[:, :, 2]


class _Extremes:
    """Non-terminal event callback: the running min and max of e_Vx at the stationary points of
    e_Vx, read from heyoka's dense output at the event time."""

    def __init__(self):
        self.lo, self.hi = np.inf, -np.inf

    def __call__(self, ta, time, d_sgn):
        ta.update_d_output(time)
        c = ta.d_output[3]
        self.lo, self.hi = min(self.lo, c), max(self.hi, c)


def full_model_integrator(model, beta_coeffs, t1: float, tol: float, compact_mode: bool = False):
    """A `heyoka.taylor_adaptive` of the full model: `rigid_body.RigidBodyModel.components`
    term for term (state ω, e_V, e_R in body axes, absolute rates) plus b with ḃ = β(e_Vx)/t1, so
    b(t1) = β̄ stays O(1) in heyoka's mixed absolute/relative error norm. The extremes of
    cos α = e_Vx are found by a non-terminal event on d(e_Vx)/dt = 0 (`_Extremes`)."""
    wx, wy, wz, vx, vy, vz, rx, ry, rz, b = hy.make_vars("wx", "wy", "wz", "vx", "vy", "vz", "rx", "ry", "rz", "b")
    a, n = float(model.a), float(model.orbital_rate)
    d = float(model.asymmetry)
    Jx, Jy, Jz = float(model.inertia_ratio), 1.0 + d, 1.0 - d
    tx = (Jy - Jz) * wy * wz
    ty = (Jz - Jx) * wz * wx + a * vz
    tz = (Jx - Jy) * wx * wy - a * vy
    if model.gravity_gradient:
        g = 3.0 * n**2
        tx = tx + g * (Jz - Jy) * ry * rz
        ty = ty + g * (Jx - Jz) * rz * rx
        tz = tz + g * (Jy - Jx) * rx * ry
    px = n * (ry * vz - rz * vy) - wx
    py = n * (rz * vx - rx * vz) - wy
    pz = n * (rx * vy - ry * vx) - wz
    beta = float(beta_coeffs[-1])
    for k in beta_coeffs[-2::-1]:
        beta = beta * vx + float(k)
    rhs = [tx / Jx, ty / Jy, tz / Jz, py * vz - pz * vy, pz * vx - px * vz, px * vy - py * vx,
           py * rz - pz * ry, pz * rx - px * rz, px * ry - py * rx, beta / t1]
    system = list(zip([wx, wy, wz, vx, vy, vz, rx, ry, rz, b], rhs))
    event = hy.nt_event(rhs[3], _Extremes())
    return hy.taylor_adaptive(system, [0.0] * 10, tol=tol, nt_events=[event], compact_mode=compact_mode)


def full_model_ensemble(ta, y0, t1: float):
    """Propagate one copy of ``ta`` per initial state ``y0`` = (ω, e_V, e_R), each (n, 3), over
    [0, t1] (s) with heyoka's thread-parallel ensemble; returns α_max, α_min (rad) and β̄."""
    state = np.concatenate([np.asarray(x, dtype=float) for x in y0], axis=1)

    def gen(ta, i):
        ta.time = 0.0
        ta.state[:] = np.concatenate([state[i], [0.0]])
        ta.nt_events[0].callback.lo = ta.nt_events[0].callback.hi = state[i, 3]
        return ta

    runs = hy.ensemble_propagate_until(ta, t1, state.shape[0], gen)
    lo, hi, bb = (np.empty(state.shape[0]) for _ in range(3))
    for i, run in enumerate(runs):
        if run[1] != hy.taylor_outcome.time_limit:
            raise RuntimeError(f"heyoka stopped early: {run[1]}")
        cb = run[0].nt_events[0].callback
        c1 = run[0].state[3]
        lo[i], hi[i], bb[i] = min(cb.lo, c1), max(cb.hi, c1), run[0].state[9]
    return np.arccos(np.clip(lo, -1, 1)), np.arccos(np.clip(hi, -1, 1)), bb
