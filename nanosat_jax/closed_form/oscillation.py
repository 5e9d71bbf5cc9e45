"""The `Oscillation` pytree: one libration of u = cos α between cos α_max and cos α_min (eqs. 4, 5).

Conventions (docs/physics.md). With u = cos α the energy integral (eq. 4) reads

    u̇² = f(u) = 2(E − a u)(1 − u²) − (R² + G² − 2 R G u) = 2|a| (u − x1)(x2 − u)(u − x0),

x0 ≤ −1 ≤ x1 ≤ x2 ≤ 1 for a restoring torque (a < 0). Parameter m = k² = (x2 − x1)/(x2 − x0)
(scipy's convention), m1 = 1 − m, η = (x2 − x0)/2, γ = √(−a η), period T = 2K(m)/γ, and (eq. 5)

    cos α(t) = x1 + A cn²(γ(t − t0) + K; m) = x1 + A m1 sn²(τ)/dn²(τ),  τ = γ(t − t0), A = x2 − x1.

The object stores the roots and their exact differences (`roots`), and delegates the period
averages to `moments` and the action to `action`. Given only E, the amplitude is
ill-conditioned below ~1e-3 rad (E carries it as a difference of order a α²): use
`Oscillation.from_initial_state` or `Oscillation.from_alpha_max` there, which never form E.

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
"""

from __future__ import annotations

import functools
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from .._numerics import nan_if_any, quotient, safe_div, safe_sqrt
from .._xla_cpu import half_angle, materialize, sincos
from ..elliptic import ellipj, k_e_series
from . import action as _action
from . import moments
from .roots import libration_roots, roots_from_alpha_max

__all__ = ["Oscillation", "Scalar"]

Scalar = Float[ArrayLike, "..."]

_SG = jax.lax.stop_gradient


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

    Fields (SI units, s⁻¹ and s⁻²): the constants ``R``, ``G``, ``a``, ``E``; the roots ``x1``, ``x2``,
    ``x0`` and their exact differences ``amp`` = x2 − x1, ``v2`` = 1 − x2, ``w1`` = 1 + x1,
    ``d10`` = x1 − x0, ``w0`` = 1 + x0 (≤ 0); the parameter ``m`` = k², ``m1`` = 1 − m, ``eta``,
    ``gamma`` = √(−a η), ``rf`` = R_F(0, m1, 1) = K(m) and ``rd`` = R_D(0, m1, 1) (computed once,
    shared by the period, averages and action), ``restoring`` (a < 0), ``stabilized`` (a < 0
    and α_max < π) and ``converged`` (the roots passed `roots.ROOT_RESIDUAL`;
    always True for `from_alpha_max`, whose roots are closed-form; False for NaN input). Where
    a ≥ 0 the other fields describe a placeholder oscillation computed with a = −1.
    """

    R: Float[Array, "..."]
    G: Float[Array, "..."]
    a: Float[Array, "..."]
    E: Float[Array, "..."]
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
    converged: Bool[Array, "..."]

    # ----------------------------------------------------------------- constructors
    @classmethod
    def _from_cubic(cls, R, G, a, E, a_ok, *args, **kwargs):
        """From the cubic expanded about an interior point (`roots.libration_roots` arguments)."""
        amp, v2, w1, w0, converged = libration_roots(R, G, a, *args, **kwargs)
        return cls._assemble(R, G, a, E, a_ok, amp, v2, w1, w1 - w0, w0, converged)

    @classmethod
    def _assemble(cls, R, G, a, E, a_ok, amp, v2, w1, d10, w0, converged):
        # The constructors put NaN into a for any NaN input; the root searches' selects and clips
        # would turn it into a plausible root, so the roots are NaN there.
        nan_in = jnp.isnan(a)
        amp, v2, w1, d10, w0 = (jnp.where(nan_in, jnp.nan, v) for v in (amp, v2, w1, d10, w0))
        v1 = amp + v2
        x1 = jnp.where(w1 < v1, w1 - 1.0, 1.0 - v1)
        x2 = jnp.where(v2 < amp + w1, 1.0 - v2, amp + w1 - 1.0)
        two_eta = amp + d10
        m = safe_div(amp, two_eta)
        m1 = jnp.where(two_eta > 0, safe_div(d10, two_eta), 1.0)
        eta = 0.5 * two_eta
        gamma = safe_sqrt(-a * eta)
        # False only for a real a ≥ 0 or a real 1 + x1 ≤ 0 (over the top): NaN is not tumbling.
        stabilized = a_ok & ~(w1 <= 0)
        x1, x2, m, m1, gamma = materialize(x1, x2, m, m1, gamma)
        # K and R_D computed once: their ~80 multiply-adds would otherwise be fused again into
        # every kernel that reads them (the period, the moments, the action and its slope).
        rf, rd = materialize(*k_e_series(m1))
        return cls(R, G, a, E, x1, x2, w0 - 1.0, amp, v2, w1, d10, w0, m, m1, eta, gamma, rf, rd, a_ok, stabilized,
                   converged & ~nan_in)

    @classmethod
    def from_constants(cls, R: Scalar, G: Scalar, a: Scalar, E: Scalar) -> "Oscillation":
        """From the motion constants R, G (s⁻¹), a (s⁻², < 0 restoring) and E (s⁻², eq. 4).

        The libration is searched around the maximum of f on [−1, 1]. Constants admitting no
        motion (f < 0 on [−1, 1]) give a zero-amplitude oscillation at that maximum.
        """
        R, G, a, E = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (R, G, a, E)))
        a = nan_if_any(a, R, G, E)
        a_ok = ~(a >= 0)  # NaN stays NaN (propagates), never the a ≥ 0 placeholder
        a = jnp.where(a_ok, a, -1.0)
        # Larger root of f′(u) = 6a u² − 4E u + 2(RG − a) (the maximum of f), stable formula.
        qa, qb, qc = 6.0 * a, -4.0 * E, 2.0 * (R * G - a)
        sq = safe_sqrt(qb * qb - 4.0 * qa * qc)
        q = -0.5 * (qb + jnp.where(qb >= 0, sq, -sq))
        # The larger root, clipped into [−1, 1], by selects: lax.max/min (jnp.maximum, jnp.clip)
        # differentiate as g·[x is the result], so an infinite tangent on the side not taken
        # gives 0·inf = NaN. qc/q has one where f′ has no real root (a·qc > 0: sq = 0, q = 2E)
        # and |E| ≲ 1e-154: its derivative (dqc − (qc/q) dq)/q overflows. For R·G = a, qc is 0
        # eagerly but the rounding residual of R·G under jit (XLA contracts R·G − a into an
        # FMA). Same values as the maximum and the clip, NaN included.
        c_lo, c_hi = safe_div(q, qa), quotient(qc, q)  # q may be ~1e-200
        c = jnp.where((c_hi > c_lo) | jnp.isnan(c_hi), c_hi, c_lo)
        c = jax.lax.clamp(-1.0, c, 1.0)
        fc = lambda c: 2.0 * (E - a * c) * (1.0 - c * c) - (R * R + G * G - 2.0 * R * G * c)
        feasible = _SG(fc(c)) > 0
        # Any interior point will do where there is motion: the roots carry their own (implicit)
        # gradients. Where there is none the placeholder sits at c, so c keeps its gradient there.
        c = jnp.where(feasible, _SG(c), c)
        F0 = jnp.where(feasible, fc(c), 0.0)
        F1 = 2.0 * R * G - 2.0 * a * (1.0 - c * c) - 4.0 * c * (E - a * c)
        F2 = 6.0 * a * c - 2.0 * E
        cdn = [F0, F1, F2, 2.0 * a]
        return cls._from_cubic(R, G, a, E, a_ok, E - a, E + a, cdn, 1.0 - c, 1.0 + c, feasible)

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
        a = nan_if_any(a, al, ad, wp, R)
        a_ok = ~(a >= 0)  # NaN stays NaN (propagates), never the a ≥ 0 placeholder
        a = jnp.where(a_ok, a, -1.0)
        # One sine and cosine of α0/2 give all four (XLA:CPU would otherwise recompute them in
        # every kernel that needs them: _materialize makes them computed once).
        sh, ch = materialize(*sincos(0.5 * al))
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
        return cls._from_cubic(R, G, a, kin + a * u0, a_ok, kin - a * onemc, kin + a * onepc, cdn, onemc, onepc, feasible,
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
        a = nan_if_any(a, al, R, G)
        a_ok = ~(a >= 0)  # NaN stays NaN (propagates), never the a ≥ 0 placeholder
        a = jnp.where(a_ok, a, -1.0)
        sh, ch = sincos(0.5 * al)
        amp, v2, w1, d10, Ep = roots_from_alpha_max(sh, ch, R, G, a)
        return cls._assemble(R, G, a, Ep + a, a_ok, amp, v2, w1, d10, w1 - d10, jnp.ones_like(a_ok))

    # ------------------------------------------------------------------- properties
    @property
    def alpha_max(self) -> Float[Array, "..."]:
        """α_max (rad); π where not stabilized; NaN for NaN input."""
        v1 = self.amp + self.v2
        al = half_angle(v1, self.w1)
        return self._nan(jnp.where(self.stabilized, al, jnp.pi))

    @property
    def alpha_min(self) -> Float[Array, "..."]:
        """α_min (rad)."""
        return self._nan(half_angle(self.v2, self.amp + self.w1))

    @property
    def K(self) -> Float[Array, "..."]:
        """K(m) = R_F(0, m1, 1)."""
        return self.rf

    @property
    def period(self) -> Float[Array, "..."]:
        """Period of α ≥ 0 (and of cos α), T = 2K(m)/γ (s); inf where a ≥ 0.

        For planar motion through α = 0 (G = R) this is half the period of the signed swing.
        """
        T = safe_div(2.0 * self.K, self.gamma)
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
        return half_angle(one_minus, one_plus)

    # --------------------------------------------------------------------- averages
    def mean_cos_powers(self, n: int) -> Float[Array, "... n+1"]:
        """N_i = ⟨cos^i α⟩ over a period, i = 0…n (n ≤ `moments.MAX_POWER`), on a trailing axis (eq. 6)."""
        return jnp.stack(moments.cos_powers(self, n), axis=-1)

    def mean_swing_powers(self, n: int) -> Float[Array, "... n+1"]:
        """⟨y^i⟩, i = 0…n, of the normalized swing y = (cos α − x1)/A = cn²(τ + K) ∈ [0, 1] (eq. 5)."""
        return jnp.stack(moments.swing_powers(self, n), axis=-1)

    def mean_swing_value(self, fn: Callable[[Array], Array], kinks: tuple[float, ...] = ()) -> Float[Array, "..."]:
        """⟨fn(α) y⟩ with y = (cos α − x1)/A ∈ [0, 1] (fn of α in rad; ``kinks`` as in `mean_value`)."""
        return moments.mean_swing_value(self, fn, kinks)

    def mean_ballistic_coefficient(self, coeffs: Float[ArrayLike, "n+1"]) -> Float[Array, "..."]:
        """β̄ = Σ a_σi N_i (eq. 6) for β(α) = Σ a_σi cos^i α (eq. 3); coeffs = (a_σ0, …, a_σn), m²/kg."""
        coeffs = jnp.asarray(coeffs, jnp.float64)
        # A sum of separate arrays, not the stacked moments: XLA:CPU would evaluate the whole
        # moment computation once per column of a stacked (…, n+1) array.
        N = moments.cos_powers(self, coeffs.shape[-1] - 1)
        return functools.reduce(lambda s, i: s + coeffs[..., i] * N[i], range(1, len(N)), coeffs[..., 0] * N[0])

    def mean_value(self, fn: Callable[[Array], Array], kinks: tuple[float, ...] = ()) -> Float[Array, "..."]:
        """Exact period average ⟨fn(α)⟩ of an elementwise function of α (rad), by quadrature.

        ``kinks``: static angles (rad, in (0, π)) where fn has a kink; the rule is split at those
        inside the swing (`moments.mean_value`)."""
        return moments.mean_value(self, fn, kinks)

    def fit_error(self, fn: Callable[[Array], Array], coeffs: Float[ArrayLike, "n+1"]) -> Float[Array, "..."]:
        """Error of eq. (6) on the cos-power fit (eq. 3) of fn: β̄_series − ⟨fn(α)⟩ (same units as fn)."""
        return self.mean_ballistic_coefficient(coeffs) - self.mean_value(fn)

    def action(self) -> Float[Array, "..."]:
        """Action J = ∫_{α_min}^{α_max} α̇ dα (eq. 7), s⁻¹; 0 where a ≥ 0 (`action.action`)."""
        return _action.action(self)

    def action_partials(self) -> tuple[Array, Array, Array, Array]:
        """(∂J/∂α_max, ∂J/∂R, ∂J/∂G, ∂J/∂a) at fixed α_max (s⁻¹ per rad, s⁻¹, s⁻¹, s⁻²), in
        closed form (`action.action_partials`): the implicit derivative of a constant-action solve."""
        return _action.action_partials(self)
