"""Multi-fidelity Monte Carlo: the closed form on N draws as a control variate for the full model on n ≪ N.

The closed form (`monte_carlo.separation_outputs`: the article's model, flow fixed, no gravity
gradient) costs ~2·10⁻⁶ s a sample on one loaded CPU device; the full model
(`full_model.separation_outputs`: the rigid body on its orbit over a horizon) ~4–7·10⁻³ s at 10
orbits (benchmarks/bench_multifidelity.py). Both are evaluated on the same draws X_1, …, X_N: the
closed form Y_c on all N, the full model Y_f on the first n. For any output g,

    μ̂_λ = mean_n(Y_f) + λ (mean_N(Y_c) − mean_n(Y_c))

is an unbiased estimate of E[Y_f] for every fixed λ (both closed-form means estimate E[Y_c]).

**Variance.** The n draws are a subset of the N, so mean_N(Y_c) and mean_n(Y_c) are correlated;
writing mean_N = r mean_n + (1 − r) mean_rest (r = n/N, the rest independent of the pairs),

    Var μ̂_λ = [σ_f² − (1 − r)(2λ σ_fc − λ² σ_c²)] / n
            = [r σ_f² + (1 − r) Var(Y_f − Y_c)] / n         (λ = 1),
            = σ_f² (1 − (1 − r) ρ²) / n                     (λ* = σ_fc/σ_c²),

with σ_f², σ_c², σ_fc the (co)variances of the pair and ρ their correlation. The standard errors
here plug in the sample (co)variances of the n pairs. Plain full-model Monte Carlo on n draws has
variance σ_f²/n; the ratio of the two is the *variance reduction*, at most N/n.

**Weights.** ``weight="difference"`` (λ = 1, the default) is exactly unbiased, its standard error
has no estimated weight in it, and it is the weight of the CDF and percentile estimates and of
the smoothed gradient form below, so P(α_max ≤ α*) = F̂_f(α*) and the percentiles invert that
same F̂_f. It loses to plain Monte Carlo only when Var(Y_f − Y_c) > σ_f², i.e. where the models
correlate poorly (ρ < σ_c/(2σ_f)): every `Estimate` carries λ* and the variance reduction it
would give, so such a case shows. ``weight="optimal"`` uses λ̂* = s_fc/s_c² from the pairs: never
worse than plain Monte Carlo to first order, with a bias O(1/n) (the estimated λ̂* correlates
with mean_n(Y_c)) below the O(n^−1/2) sampling error for n of a few hundred, and a plug-in
standard error that is low by O(1/n).

**Probabilities** P(α_max ≤ α*) are means of the indicators 1{Y ≤ α*} (the same estimator).
**Percentiles** invert the control-variate CDF estimate

    F̂_f(x) = F_N,c(x) + mean_n(1{Y_f ≤ x} − 1{Y_c ≤ x}),

monotonised (its running maximum, clipped to [0, 1]), as q̂_p = inf{x : F̂_f(x) ≥ p}; with n = N
this is the plain order statistic (numpy's ``inverted_cdf``). Standard error by the delta method:
SE(q̂_p) = SE(F̂_f(q̂_p)) / f̂_f(q̂_p), where SE(F̂_f) is the λ = 1 formula on the indicators at q̂_p
and 1/f̂_f the Siddiqui–Bloch–Gastwirth difference quotient of the monotonised quantile function,
(q̂(p + d) − q̂(p − d))/(2d), with the Hall–Sheather width d at the effective sample size
p(1 − p)/Var F̂_f(q̂_p).

**Gradients** (`smoothed_probability`). Indicators have no useful derivative, so for design
gradients the correction term is smoothed with a logistic kernel of bandwidth h (rad),

    P̂_h = P̂_c + mean_n(σ((α* − Y_f)/h) − σ((α* − Y_c)/h)),

P̂_c the library's smooth conditional estimator of the closed form's P on all N draws
(`probability.probability_samples`, unbiased for the closed form). E[σ((α* − Y)/h)] is the CDF
of Y convolved with a logistic law of variance π²h²/3, F(α*) + (π²h²/6) F″(α*) + O(h⁴), so the
bias of P̂_h is (π²h²/6)(f_f′ − f_c′)(α*) + O(h⁴): only the *difference* of the models' density
slopes enters. At the default h = 1° ≈ 0.0175 rad that is ~5·10⁻⁴ · (f_f′ − f_c′) with the
densities in 1/rad — ≲ 10⁻³ for the α_max laws here, well below the sampling error of a few
hundred pairs; a smaller h lowers the bias but raises the variance of the gradient, which
averages over the ~n h f pairs near α* (∝ 1/(n h)). The full model is differentiable in forward
mode only (`jax.jvp`; its step loop is a ``while_loop``, which reverse mode cannot traverse). For
a design, `design.full_model_probability` wraps this estimate, and `optimise.optimise(...,
grad_mode="forward")` optimises it.

Draws: `separation_estimates` draws the N states with `monte_carlo.sample_block` (blocks of
`monte_carlo.BLOCK` keyed ``fold_in(key, block)``), so its draws, and its closed-form numbers,
are those of `monte_carlo.separation_study` with the same key and N.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from . import _checks, full_model, monte_carlo, probability
from .ballistic import BallisticModel
from .full_model import FullModel
from .probability import RateNoise
from .sampling import AbstractRates, SeparationSampler, SeparationStates

if TYPE_CHECKING:
    from .atmosphere import Atmosphere
    from .satellite import Satellite

__all__ = [
    "DEFAULT_BANDWIDTH",
    "WEIGHTS",
    "Estimate",
    "SeparationEstimates",
    "cdf",
    "evaluate_closed",
    "evaluate_full",
    "mean",
    "probability_estimate",
    "quantile",
    "separation_estimates",
    "smoothed_probability",
]

WEIGHTS = ("difference", "optimal")
"""The control-variate weights: λ = 1 (exactly unbiased, default) or λ̂* = s_fc/s_c² (O(1/n) bias)."""

DEFAULT_BANDWIDTH = math.radians(1.0)
"""Logistic-kernel bandwidth h of `smoothed_probability`, rad (1°; bias (π²h²/6)(f_f′ − f_c′))."""


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A multi-fidelity estimate of a full-model quantity and what it cost in samples.

    Attributes:
        value: the estimate (in the quantity's unit).
        se: its standard error.
        plain_se: the standard error of plain full-model Monte Carlo on the same n draws.
        closed_value: the closed form alone on all N draws (what the correction corrects).
        correlation: correlation of the paired full/closed outputs (indicators for P and
            percentiles).
        weight: λ used. lambda_optimal: λ̂* = s_fc/s_c² of the pairs.
        variance_reduction: plain_se²/se², the factor of full-model samples saved at equal SE.
        n, N: full-model and closed-form sample counts.
    """

    value: float
    se: float
    plain_se: float
    closed_value: float
    correlation: float
    weight: float
    lambda_optimal: float
    variance_reduction: float
    n: int
    N: int

    def cost_ratio(self, full_cost: float, closed_cost: float) -> float:
        """Wall time of plain full-model Monte Carlo at this standard error over this estimate's.

        Plain Monte Carlo needs n · variance_reduction full-model samples; this estimate took n
        full-model and N closed-form samples. Costs in s per sample.
        """
        plain = self.variance_reduction * self.n * full_cost
        return plain / (self.n * full_cost + self.N * closed_cost)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# ------------------------------------------------------------------------- input checks
def _sample_arrays(full, closed) -> tuple[np.ndarray, np.ndarray]:
    yf = np.asarray(full, dtype=np.float64)
    yc = np.asarray(closed, dtype=np.float64)
    if yf.ndim != 1 or yc.ndim != 1:
        raise ValueError(f"full and closed must be 1-D sample arrays, got shapes {yf.shape} and {yc.shape}")
    _checks.check_count("N (closed-form samples)", yc.size, 2)
    _checks.check_count("n (full-model samples)", yf.size, 2, yc.size)
    for name, y in (("full", yf), ("closed", yc)):
        if not np.all(np.isfinite(y)):
            raise ValueError(f"{name} holds {int(np.sum(~np.isfinite(y)))} non-finite samples; all must be finite")
    return yf, yc


def _check_weight(weight) -> str:
    return _checks.check_choice("weight", weight, WEIGHTS)


def _check_alpha_star(alpha_star) -> float:
    return _checks.check_real("alpha_star", alpha_star, 0.0, math.pi, lo_open=True, hi_open=True, unit="rad")


def _check_percentile(p) -> float:
    return _checks.check_real("percentiles", p, 0.0, 100.0, lo_open=True, hi_open=True, unit="%")


# ------------------------------------------------------------------------- estimators
def _moments(yf, yc):
    """Sample variances and covariance (ddof = 1) of the pairs."""
    n = yf.size
    df, dc = yf - yf.mean(), yc - yc.mean()
    return df @ df / (n - 1), dc @ dc / (n - 1), df @ dc / (n - 1)


def _combine(yf, yc_n, mean_N, N, weight) -> tuple[float, float, float, float, float, float]:
    """(value, se, plain_se, correlation, λ, λ*) of μ̂_λ from the pairs and the N-mean."""
    n = yf.size
    r = n / N
    sf, sc, sfc = _moments(yf, yc_n)
    lam_opt = sfc / sc if sc > 0 else 0.0
    lam = 1.0 if weight == "difference" else lam_opt
    value = yf.mean() + lam * (mean_N - yc_n.mean())
    var = (sf - (1.0 - r) * (2.0 * lam * sfc - lam * lam * sc)) / n
    rho = sfc / math.sqrt(sf * sc) if sf > 0 and sc > 0 else (1.0 if np.array_equal(yf, yc_n) else 0.0)
    return float(value), math.sqrt(max(var, 0.0)), math.sqrt(sf / n), float(rho), float(lam), float(lam_opt)


def _estimate(yf, yc, weight) -> Estimate:
    n, N = yf.size, yc.size
    mean_N = float(yc.mean())
    value, se, plain, rho, lam, lam_opt = _combine(yf, yc[:n], mean_N, N, weight)
    vr = plain**2 / se**2 if se > 0 else (1.0 if plain == 0 else math.inf)
    return Estimate(value, se, plain, mean_N, rho, lam, lam_opt, float(vr), n, N)


def mean(full: Float[ArrayLike, " n"], closed: Float[ArrayLike, " N"], weight: str = "difference") -> Estimate:
    """E[Y_f] from the full model on the first n draws and the closed form on all N (n ≤ N).

    ``full[i]`` and ``closed[i]`` (i < n) are the two models on the same draw. ``weight``:
    ``"difference"`` (λ = 1) or ``"optimal"`` (λ̂*), see the module docstring.
    """
    yf, yc = _sample_arrays(full, closed)
    return _estimate(yf, yc, _check_weight(weight))


def probability_estimate(full: Float[ArrayLike, " n"], closed: Float[ArrayLike, " N"], alpha_star: float,
                         weight: str = "difference") -> Estimate:
    """P(Y_f ≤ α*) (e.g. α_max ≤ α*, α* in rad) as the control-variate mean of the indicators.

    Unbiased; not clipped to [0, 1] (clipping would bias it), so within about one standard error
    of 0 or 1 it can step outside.
    """
    yf, yc = _sample_arrays(full, closed)
    alpha_star = _check_alpha_star(alpha_star)
    return _estimate((yf <= alpha_star).astype(np.float64), (yc <= alpha_star).astype(np.float64), _check_weight(weight))


def _cdf_steps(yf, yc):
    """The jump points u and the monotonised F̂_f at them (running maximum, clipped to [0, 1])."""
    n, N = yf.size, yc.size
    x = np.concatenate([yc, yf, yc[:n]])
    w = np.concatenate([np.full(N, 1.0 / N), np.full(n, 1.0 / n), np.full(n, -1.0 / n)])
    u, inv = np.unique(x, return_inverse=True)
    F = np.cumsum(np.bincount(inv.ravel(), weights=w, minlength=u.size))
    F = np.clip(F, 0.0, 1.0)
    return u, 0.5 * (np.maximum.accumulate(F) + np.minimum.accumulate(F[::-1])[::-1])


def cdf(full: Float[ArrayLike, " n"], closed: Float[ArrayLike, " N"], x: Float[ArrayLike, "..."]) -> np.ndarray:
    """The control-variate CDF estimate F̂_f(x) = F_N,c(x) + mean_n(1{Y_f ≤ x} − 1{Y_c ≤ x}), raw
    (not monotonised: unbiased at every x)."""
    yf, yc = _sample_arrays(full, closed)
    x = np.asarray(x, dtype=np.float64)
    n = yf.size
    ecdf = lambda y: np.searchsorted(np.sort(y), x, side="right") / y.size  # noqa: E731
    return ecdf(yc) + ecdf(yf) - ecdf(yc[:n])


_TIE = 1e-12  # F̂ sums ~N steps of 1/N: "F̂ ≥ p" is read with this rounding allowance


def _invert(u, F, p):
    i = np.searchsorted(F, p - _TIE, side="left")
    return u[min(int(i), u.size - 1)]


def _hall_sheather(p, n_eff, level=0.05):
    """The Hall–Sheather width d (probability units) for a sparsity estimate at p from n_eff samples."""
    from statistics import NormalDist

    nd = NormalDist()
    z, zc = nd.inv_cdf(p), nd.inv_cdf(1 - level / 2)
    return n_eff ** (-1 / 3) * zc ** (2 / 3) * (1.5 * nd.pdf(z) ** 2 / (2 * z * z + 1)) ** (1 / 3)


def quantile(full: Float[ArrayLike, " n"], closed: Float[ArrayLike, " N"], percentile: float) -> Estimate:
    """The ``percentile`` (in (0, 100)) of Y_f by inverting the monotonised control-variate CDF.

    Standard error by the delta method (module docstring). ``closed_value`` is the plain
    closed-form quantile on N, ``correlation`` that of the indicators at the estimate,
    ``plain_se`` the asymptotic SE √(p(1 − p)/n)/f̂ of the plain order statistic with the same
    density estimate; ``weight`` is 1 (the CDF form).
    """
    yf, yc = _sample_arrays(full, closed)
    p = _check_percentile(percentile) / 100.0
    n, N = yf.size, yc.size
    u, F = _cdf_steps(yf, yc)
    q = float(_invert(u, F, p))
    If, Ic = (yf <= q).astype(np.float64), (yc <= q).astype(np.float64)
    _, se_F, _, rho, _, lam_opt = _combine(If, Ic[:n], float(Ic.mean()), N, "difference")
    var_F = se_F**2
    n_eff = min(p * (1 - p) / var_F, float(N)) if var_F > 0 else float(N)
    d = _hall_sheather(p, n_eff)
    lo, hi = max(p - d, 0.5 / N), min(p + d, 1.0 - 0.5 / N)
    sparsity = (float(_invert(u, F, hi)) - float(_invert(u, F, lo))) / (hi - lo)
    se = math.sqrt(var_F) * sparsity
    plain = math.sqrt(p * (1 - p) / n) * sparsity
    vr = p * (1 - p) / (n * var_F) if var_F > 0 else math.inf
    closed_q = float(np.quantile(yc, p, method="inverted_cdf"))
    return Estimate(q, se, plain, closed_q, rho, 1.0, lam_opt, float(vr), n, N)


# ------------------------------------------------------------------ smoothed (gradients)
def smoothed_probability(
    satellite: Satellite,
    draws: RateNoise,
    psi0: Float[ArrayLike, " N"],
    rates: AbstractRates,
    alpha_star: Float[ArrayLike, ""],
    H: Float[ArrayLike, ""],
    atmosphere: Atmosphere,
    *,
    n: int,
    model: FullModel = FullModel(),
    bandwidth: float = DEFAULT_BANDWIDTH,
    ballistic: BallisticModel | None = None,
) -> tuple[Array, Array]:
    """Smoothed multi-fidelity P(α_max ≤ α*) under the full model and its standard error.

    P̂_h = mean_N(p_i) + mean_n(σ((α* − Y_f)/h) − σ((α* − Y_c)/h)): p_i the closed form's
    conditional probabilities on all N ``draws`` (`probability.probability_samples`), Y_f the
    full model and Y_c the closed form's α_max (rad) on the first ``n`` draws, σ the logistic
    function, h = ``bandwidth`` (rad). Bias (π²h²/6)(f_f′ − f_c′)(α*) (module docstring).

    The separation states are ``draws.states(rates)`` with the zenith azimuths ``psi0`` (rad,
    shape (N,), e.g. ``sampler.sample(key, N).psi0`` for the sampler ``draws`` came from), rates
    relative to the orbital frame. α* in rad, H in m. Forward-differentiable in the satellite,
    the rate parameters and α* (`jax.jvp`, `jax.jacfwd`; not reverse mode). Standard error:
    s_p²/N + s_d²/n + 2 s_pd/N under the root (the n corrections share their draws with the N).
    """
    N = draws.alpha0.shape[0]
    if _checks.is_concrete(alpha_star) and np.ndim(alpha_star) == 0:
        _check_alpha_star(alpha_star)
    _checks.check_count("N (closed-form samples)", N, 2)
    n = _checks.check_count("n (full-model samples)", n, 2, N)
    _checks.check_real("bandwidth", bandwidth, 0.0, lo_open=True, unit="rad")
    if np.shape(psi0) != (N,):
        raise ValueError(f"psi0 must have shape (N,) = ({N},), got {np.shape(psi0)}")
    alpha_star = jnp.asarray(alpha_star, jnp.float64)
    p = probability.probability_samples(satellite, draws, rates, alpha_star, H, atmosphere)
    sub = jax.tree.map(lambda x: x[:n], draws)
    states = SeparationStates(sub.omega(rates), sub.alpha0, sub.phi0, jnp.asarray(psi0, jnp.float64)[:n])
    y_f = full_model.separation_outputs(satellite, states, H, atmosphere, ballistic, model)["alpha_max"]
    y_c = probability.oscillations(satellite, sub, rates, H, atmosphere).alpha_max
    d = jax.nn.sigmoid((alpha_star - y_f) / bandwidth) - jax.nn.sigmoid((alpha_star - y_c) / bandwidth)
    value = jnp.mean(p) + jnp.mean(d)
    pc, dc = p - jnp.mean(p), d - jnp.mean(d)
    var = jnp.sum(pc**2) / ((N - 1) * N) + jnp.sum(dc**2) / ((n - 1) * n) + 2.0 * jnp.sum(pc[:n] * dc) / ((n - 1) * N)
    return value, jnp.sqrt(jnp.maximum(var, 0.0))


# ----------------------------------------------------------------------- the two models
@eqx.filter_jit
def _closed_outputs(satellite, states, H, atmosphere, ballistic):
    out = monte_carlo.separation_outputs(satellite, states, H, atmosphere, ballistic)
    return {k: out[k] for k in ("alpha_max", "beta_bar")}


@eqx.filter_jit
def _full_outputs(satellite, states, H, atmosphere, ballistic, model):
    out = full_model.separation_outputs(satellite, states, H, atmosphere, ballistic, model)
    return {k: out[k] for k in ("alpha_max", "alpha_min", "beta_bar", "steps")}


def _timed(fn, batches) -> tuple[list, dict]:
    """Outputs of ``fn`` on every batch of equal shape, and the warm wall time per evaluated sample.

    The first call may compile: the run time is taken from the later calls (the first one is
    rerun when it is the only one), and compile_s is what the first call took beyond it.
    """
    outs, times = [], []
    for args in batches:
        t0 = time.perf_counter()
        outs.append(jax.block_until_ready(fn(*args)))
        times.append(time.perf_counter() - t0)
    if len(times) > 1:
        warm = float(np.mean(times[1:]))
    else:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*batches[0]))
        warm = time.perf_counter() - t0
    size = int(batches[0][1].alpha0.shape[0])
    return outs, {"compile_s": max(times[0] - warm, 0.0), "run_s": warm * len(times),
                  "samples_evaluated": size * len(times), "s_per_sample": warm / size}


def evaluate_full(satellite: Satellite, states: SeparationStates, H: Float[ArrayLike, ""], atmosphere: Atmosphere, model: FullModel = FullModel(),
                  *, ballistic: BallisticModel | None = None, chunk: int = 256) -> tuple[dict[str, np.ndarray], dict]:
    """The full model on ``states`` in chunks of ``chunk`` samples (the last padded): per-sample
    ``alpha_max``, ``alpha_min`` (rad), ``beta_bar`` (m²/kg), ``steps``, and the timing
    {compile_s, run_s, samples_evaluated, s_per_sample} (wall clock, s)."""
    chunk = _checks.check_count("chunk", chunk, 1)
    n = int(states.alpha0.shape[0])
    padded = monte_carlo._pad(states, -(-n // chunk) * chunk)
    H = jnp.asarray(H, jnp.float64)
    batches = [(satellite, jax.tree.map(lambda x: x[i : i + chunk], padded), H, atmosphere, ballistic, model)
               for i in range(0, n, chunk)]
    outs, timing = _timed(_full_outputs, batches)
    return {k: np.concatenate([np.asarray(o[k]) for o in outs])[:n] for k in outs[0]}, timing


def evaluate_closed(
    satellite: Satellite,
    sampler: SeparationSampler,
    key: PRNGKeyArray,
    N: int,
    H: Float[ArrayLike, ""],
    atmosphere: Atmosphere,
    ballistic: BallisticModel | None = None,
) -> tuple[dict[str, np.ndarray], dict, list[SeparationStates]]:
    """The closed form on the first N draws of the studies' block stream (`monte_carlo.sample_block`).

    Returns (outputs {alpha_max (rad), beta_bar (m²/kg)} of shape (N,), timing as `evaluate_full`,
    the states of the first block, truncated to N). Beyond one block every block is evaluated at
    the full `monte_carlo.BLOCK` (one compiled shape) and the last one truncated.
    """
    N = _checks.check_count("N (closed-form samples)", N, 2)
    blocks = math.ceil(N / monte_carlo.BLOCK)
    size = monte_carlo.BLOCK if blocks > 1 else N
    H = jnp.asarray(H, jnp.float64)
    states = [monte_carlo.sample_block(sampler, key, b, size) for b in range(blocks)]
    outs, timing = _timed(_closed_outputs, [(satellite, s, H, atmosphere, ballistic) for s in states])
    out = {k: np.concatenate([np.asarray(o[k]) for o in outs])[:N] for k in outs[0]}
    return out, timing, states


# --------------------------------------------------------------------- the high level
@dataclasses.dataclass
class SeparationEstimates:
    """Full-model estimates at separation (`separation_estimates`).

    Attributes:
        probability: {α* (rad): `Estimate` of P(α_max ≤ α*)}.
        beta_bar: `Estimate` of E[β̄] over the horizon, m²/kg.
        alpha_max_mean: `Estimate` of E[α_max], rad.
        percentiles: {p (%): `Estimate` of the α_max percentile, rad}.
        cost: wall-clock timing of each model ({"closed", "full"}: compile_s, run_s,
            samples_evaluated, s_per_sample).
        samples: {"closed": outputs on N, "full": outputs on the first n} (numpy, SI units).
        weight: the control-variate weight of the means and probabilities.
    """

    probability: dict
    beta_bar: Estimate
    alpha_max_mean: Estimate
    percentiles: dict
    cost: dict
    samples: dict
    weight: str

    def cost_ratio(self, estimate: Estimate) -> float:
        """Plain full-model Monte Carlo's wall time at ``estimate``'s SE over this estimate's."""
        return estimate.cost_ratio(self.cost["full"]["s_per_sample"], self.cost["closed"]["s_per_sample"])

    def summary(self) -> dict:
        """JSON-ready: every estimate with its cost ratio at equal SE, and the timing."""
        row = lambda e: {**e.as_dict(), "cost_ratio_at_equal_se": self.cost_ratio(e)}  # noqa: E731
        return {
            "weight": self.weight,
            "probability_alpha_max_le": {f"{math.degrees(a):g}deg": row(e) for a, e in self.probability.items()},
            "beta_bar_m2_kg": row(self.beta_bar),
            "alpha_max_mean_rad": row(self.alpha_max_mean),
            "alpha_max_percentiles_rad": {f"{p:g}": row(e) for p, e in self.percentiles.items()},
            "cost": self.cost,
        }


def separation_estimates(
    satellite: Satellite,
    sampler: SeparationSampler,
    key: PRNGKeyArray,
    *,
    N: int,
    n: int,
    H: float,
    atmosphere: Atmosphere,
    model: FullModel = FullModel(),
    alpha_star: float | Sequence[float] = (),
    percentiles: Sequence[float] = (50.0, 90.0),
    ballistic: BallisticModel | None = None,
    weight: str = "difference",
    chunk: int = 256,
) -> SeparationEstimates:
    """Full-model P(α_max ≤ α*), E[β̄], E[α_max] and α_max percentiles at separation, multi-fidelity.

    Draws N states with `monte_carlo.sample_block` (the studies' stream for ``key``), evaluates
    the closed form on all N and the full model (``model``, in chunks of ``chunk``) on the first
    n, and combines them (module docstring). α* in rad (each in (0, π)), ``percentiles`` in
    (0, 100), H in m. ``weight``: "difference" (λ = 1, default) or "optimal" for the means and
    probabilities (percentiles always invert the λ = 1 CDF). ``cost`` holds each model's measured
    wall time per sample; `SeparationEstimates.cost_ratio` turns it into the cost ratio at equal
    standard error against plain full-model Monte Carlo.
    """
    _checks.require_x64("separation_estimates")
    N = _checks.check_count("N (closed-form samples)", N, 2)
    n = _checks.check_count("n (full-model samples)", n, 2, N)
    stars = [alpha_star] if np.ndim(alpha_star) == 0 else list(alpha_star)
    stars = [_check_alpha_star(a) for a in stars]
    pcts = [_check_percentile(p) for p in percentiles]
    weight = _check_weight(weight)
    if not isinstance(model, FullModel):
        raise ValueError(f"model must be a full_model.FullModel, got {type(model).__name__}")
    monte_carlo._check_study_inputs("separation_estimates", satellite, sampler, key, N, atmosphere, ballistic, None,
                                    {"H": H})
    closed, t_closed, blocks = evaluate_closed(satellite, sampler, key, N, H, atmosphere, ballistic)
    first = jax.tree.map(lambda *x: jnp.concatenate(x)[:n], *blocks[: math.ceil(n / blocks[0].alpha0.shape[0])])
    full, t_full = evaluate_full(satellite, first, H, atmosphere, model, ballistic=ballistic, chunk=chunk)
    return SeparationEstimates(
        probability={a: probability_estimate(full["alpha_max"], closed["alpha_max"], a, weight) for a in stars},
        beta_bar=mean(full["beta_bar"], closed["beta_bar"], weight),
        alpha_max_mean=mean(full["alpha_max"], closed["alpha_max"], weight),
        percentiles={p: quantile(full["alpha_max"], closed["alpha_max"], p) for p in pcts},
        cost={"closed": t_closed, "full": t_full, "model": model.describe()},
        samples={"closed": closed, "full": full},
        weight=weight,
    )
