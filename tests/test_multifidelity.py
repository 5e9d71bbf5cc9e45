"""Multi-fidelity estimates: statistics on synthetic pairs (numpy), the full model against plain
full-model Monte Carlo on independent draws, forward-mode gradients against central differences.

The full-model tests share one compiled shape (chunks of 256, one `FullModel`), so the model
compiles once for the module; a coarse step is fine there: both sides of every comparison use
the same model.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import nanosat_jax as nj
from nanosat_jax import design as D
from nanosat_jax import monte_carlo
from nanosat_jax import multifidelity as mf
from nanosat_jax import probability as P
from nanosat_jax.full_model import FullModel
from nanosat_jax.presets import samsat_qb50_like


# ------------------------------------------------------------------ synthetic pairs
def _pairs(rng, N):
    """Correlated, non-linearly related pairs with known means: E[Y_f] = 0.3, E[Y_c] = 0.3,
    Y_f ~ N(0.3, 1.2² + 0.4²)."""
    x = rng.standard_normal(N)
    return 1.2 * x + 0.3 + 0.4 * rng.standard_normal(N), x + 0.3 * x**2


def test_difference_estimator_is_unbiased_even_at_tiny_n():
    rng = np.random.default_rng(0)
    R, N, n = 4000, 400, 5
    diff, opt = [], []
    for _ in range(R):
        yf, yc = _pairs(rng, N)
        yf = yf + 0.5 * (yc - 0.3) ** 2  # E[Y_f] = 0.3 + 0.5 Var(Y_c) = 0.3 + 0.5 (1 + 2·0.09)
        diff.append(mf.mean(yf[:n], yc).value)
        opt.append(mf.mean(yf[:n], yc, weight="optimal").value)
    truth = 0.3 + 0.5 * (1.0 + 2 * 0.09)
    diff = np.asarray(diff)
    assert abs(diff.mean() - truth) < 3.5 * diff.std() / math.sqrt(R)
    # The estimated weight correlates with the pairs' mean: at n = 5 its O(1/n) bias shows.
    opt = np.asarray(opt)
    assert abs(opt.mean() - truth) > 3.5 * opt.std() / math.sqrt(R)


@pytest.mark.parametrize("weight", mf.WEIGHTS)
def test_standard_errors_match_the_spread_over_replications(weight):
    rng = np.random.default_rng(1)
    R, N, n = 3000, 600, 60
    values, ses, pv, pse = [], [], [], []
    for _ in range(R):
        yf, yc = _pairs(rng, N)
        e = mf.mean(yf[:n], yc, weight)
        values.append(e.value), ses.append(e.se)
        ep = mf.probability_estimate(yf[:n], yc, 1.0, weight)  # P(Y_f ≤ 1 rad)
        pv.append(ep.value), pse.append(ep.se)
    # The spread of a standard deviation over R replications is ~1/√(2R) ≈ 1.3 %; the plug-in
    # SE of the estimated weight is low by O(1/n).
    for v, s in ((values, ses), (pv, pse)):
        ratio = math.sqrt(np.mean(np.square(s))) / np.std(v)
        assert 0.95 < ratio < 1.05, ratio
    # λ = 1 is unbiased; λ̂*'s O(1/n) bias stays well below one estimate's sampling error.
    tol = 4 / math.sqrt(R) if weight == "difference" else 0.25
    assert abs(np.mean(values) - 0.3) < tol * np.std(values)
    assert abs(np.mean(pv) - stats.norm.cdf(0.7 / math.hypot(1.2, 0.4))) < tol * np.std(pv)


def test_standard_error_accounts_for_the_shared_draws():
    # Identical models: μ̂ = mean_N(Y_c) exactly, so the SE is that of N samples, not n.
    rng = np.random.default_rng(2)
    y = rng.standard_normal(1000)
    e = mf.mean(y[:100], y)
    assert e.value == pytest.approx(y.mean(), abs=1e-15)
    assert e.se == pytest.approx(y[:100].std(ddof=1) / math.sqrt(1000), rel=1e-12)
    assert e.correlation == pytest.approx(1.0) and e.variance_reduction == pytest.approx(10.0)


def test_cdf_and_quantile_against_direct_counts():
    rng = np.random.default_rng(3)
    yf, yc = _pairs(rng, 500)
    yf = yf[:50]
    x = np.linspace(-3, 4, 71)
    direct = (yc[None, :] <= x[:, None]).mean(1) + (yf[None, :] <= x[:, None]).mean(1) - (yc[None, :50] <= x[:, None]).mean(1)
    np.testing.assert_allclose(mf.cdf(yf, yc, x), direct, atol=1e-14)
    # n = N: the CDF is the full model's ECDF, the quantile its order statistic.
    full = rng.standard_normal(301)
    for p in (1, 10, 50, 90, 99.5):
        q = mf.quantile(full, full + 1.0, p)  # the closed form has no weight at n = N
        assert q.value == np.quantile(full, p / 100, method="inverted_cdf")


@pytest.mark.parametrize("p", [50, 90])
def test_quantile_against_the_true_quantile_and_its_se_against_the_spread(p):
    rng = np.random.default_rng(4 + p)
    R, N, n = 800, 2000, 200
    qs, ses = [], []
    for _ in range(R):
        yf, yc = _pairs(rng, N)
        e = mf.quantile(yf[:n], yc, p)
        qs.append(e.value), ses.append(e.se)
    truth = 0.3 + math.hypot(1.2, 0.4) * stats.norm.ppf(p / 100)
    assert abs(np.mean(qs) - truth) < 0.1 * np.std(qs)  # unbiased to O(1/n)
    # Delta method with a difference-quotient density: asymptotic, and conservative by the
    # ~5–10 % bias of the sparsity estimate at n_eff ~ 500.
    ratio = math.sqrt(np.mean(np.square(ses))) / np.std(qs)
    assert 0.95 < ratio < 1.2, ratio


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: mf.mean(np.zeros(11), np.zeros(10)), "n"),
        (lambda: mf.mean(np.zeros(1), np.zeros(10)), "n"),
        (lambda: mf.mean(np.zeros(5), np.zeros(10), weight="best"), "weight"),
        (lambda: mf.probability_estimate(np.zeros(5), np.zeros(10), 0.0), "alpha_star"),
        (lambda: mf.probability_estimate(np.zeros(5), np.zeros(10), math.pi), "alpha_star"),
        (lambda: mf.probability_estimate(np.zeros(5), np.zeros(10), -0.5), "alpha_star"),
        (lambda: mf.quantile(np.zeros(5), np.zeros(10), 0.0), "percentiles"),
        (lambda: mf.quantile(np.zeros(5), np.zeros(10), 100.0), "percentiles"),
        (lambda: mf.quantile(np.zeros(5), np.zeros(10), 150.0), "percentiles"),
        (lambda: mf.mean(np.array([0.0, np.nan]), np.zeros(10)), "full"),
    ],
)
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ValueError, match=field):
        call()


SAT = samsat_qb50_like()
ATM = nj.USSA76()
SAMPLER = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.05)))
MODEL = FullModel(orbits=2, step=0.5)
H = 380e3


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"N": 100, "n": 101}, "n"),
        ({"N": 100, "n": 1}, "n"),
        ({"N": 100, "n": 10, "alpha_star": 0.0}, "alpha_star"),
        ({"N": 100, "n": 10, "alpha_star": [0.5, 3.5]}, "alpha_star"),
        ({"N": 100, "n": 10, "percentiles": (50, 100)}, "percentiles"),
        ({"N": 100, "n": 10, "percentiles": (-1,)}, "percentiles"),
        ({"N": 100, "n": 10, "model": "full"}, "model"),
    ],
)
def test_separation_estimates_refuses_bad_input_before_computing(kwargs, field):
    args = {"H": H, "atmosphere": ATM, "alpha_star": 0.5, **kwargs}
    with pytest.raises(ValueError, match=field):
        mf.separation_estimates(SAT, SAMPLER, jax.random.key(0), **args)


# ------------------------------------------------------------- against the full model
def _rank_se(y, p):
    """Distribution-free SE of the sample p-quantile: half the order-statistic interval at
    ranks n p ± √(n p (1 − p)) (the binomial rank error)."""
    y = np.sort(y)
    n = y.size
    half = math.sqrt(n * p * (1 - p))
    lo, hi = int(max(0, math.floor(n * p - half))), int(min(n - 1, math.ceil(n * p + half)))
    return 0.5 * (y[hi] - y[lo])


@pytest.fixture(scope="module")
def runs():
    out = []
    for seed in (0, 1, 2):
        key = jax.random.key(seed)
        est = mf.separation_estimates(SAT, SAMPLER, key, N=8192, n=256, H=H, atmosphere=ATM, model=MODEL,
                                      alpha_star=np.deg2rad(40.0), percentiles=(90,))
        plain, _ = mf.evaluate_full(SAT, SAMPLER.sample(jax.random.fold_in(key, 10**6), 256), H, ATM, MODEL)
        out.append((key, est, plain))
    return out


def test_estimates_agree_with_plain_full_model_monte_carlo(runs):
    alpha_star = np.deg2rad(40.0)
    for _, est, plain in runs:
        n = plain["alpha_max"].size
        ind = (plain["alpha_max"] <= alpha_star).astype(float)
        checks = [
            (est.probability[alpha_star], ind.mean(), ind.std(ddof=1) / math.sqrt(n)),
            (est.beta_bar, plain["beta_bar"].mean(), plain["beta_bar"].std(ddof=1) / math.sqrt(n)),
            (est.alpha_max_mean, plain["alpha_max"].mean(), plain["alpha_max"].std(ddof=1) / math.sqrt(n)),
            (est.percentiles[90.0], np.quantile(plain["alpha_max"], 0.9, method="inverted_cdf"),
             _rank_se(plain["alpha_max"], 0.9)),
        ]
        for e, value, se in checks:
            assert abs(e.value - value) < 3 * math.hypot(e.se, se), (e, value, se)
    # The test can fail: at 380 km the closed form alone is far off the full model.
    _, est, plain = runs[0]
    gap = abs(est.alpha_max_mean.closed_value - plain["alpha_max"].mean())
    assert gap > 5 * math.hypot(est.alpha_max_mean.se, plain["alpha_max"].std() / 16)


def test_draws_are_those_of_the_separation_study(runs):
    key, est, _ = runs[0]
    study = monte_carlo.separation_study(SAT, SAMPLER, key, n=8192, H=H, atmosphere=ATM, progress=False)
    np.testing.assert_allclose(est.samples["closed"]["alpha_max"], study.samples["alpha_max"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.samples["closed"]["beta_bar"], study.samples["beta_bar"], rtol=1e-12)
    # The full model ran on the study's first n draws.
    first, _ = mf.evaluate_full(SAT, monte_carlo.sample_block(SAMPLER, key, 0, 256), H, ATM, MODEL)
    np.testing.assert_array_equal(est.samples["full"]["alpha_max"], first["alpha_max"])


def test_costs_and_ratios_are_consistent(runs):
    _, est, _ = runs[0]
    c_f, c_c = est.cost["full"]["s_per_sample"], est.cost["closed"]["s_per_sample"]
    assert c_f > 0 and c_c > 0 and est.cost["full"]["samples_evaluated"] == 256
    e = est.beta_bar
    assert e.variance_reduction == pytest.approx(e.plain_se**2 / e.se**2)
    plain_time = e.variance_reduction * e.n * c_f  # plain MC samples for the same SE, times their cost
    assert est.cost_ratio(e) == pytest.approx(plain_time / (256 * c_f + 8192 * c_c))
    assert est.summary()["beta_bar_m2_kg"]["cost_ratio_at_equal_se"] == pytest.approx(est.cost_ratio(e))


def test_confirm_under_the_full_model_agrees_with_plain_full_model_monte_carlo():
    # A shuttlecock design at 380 km, where P ≈ 0.5 under the closed form.
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.3)), alpha0_range=(0.0, np.deg2rad(10)))
    req = D.Requirement(np.deg2rad(45), 0.9, H, sampler, ATM)
    design = D.CubeSatDesign(cm_x=0.0, feather_length=0.2, feather_cant=0.35, num=31)
    key = jax.random.key(5)
    out = D.confirm(design, req, key, n=8192, model=MODEL, n_full=256)
    plain, _ = mf.evaluate_full(design.satellite(), sampler.sample(jax.random.key(6), 256), H, ATM, MODEL)
    hit = (plain["alpha_max"] <= req.alpha_star).astype(float)
    assert abs(out["p"] - hit.mean()) < 3 * math.hypot(out["p_se"], hit.std(ddof=1) / 16)
    assert abs(out["beta"] - plain["beta_bar"].mean()) < 3 * math.hypot(out["beta_se"], plain["beta_bar"].std(ddof=1) / 16)
    assert 0.1 < out["p"] < 0.9 and out["n_full"] == 256 and out["estimator"].startswith("multi-fidelity")
    with pytest.raises(ValueError, match="H_star"):
        D.confirm(design, D.Requirement(np.deg2rad(45), 0.9, H, sampler, ATM, H_star=300e3), key, n=8192,
                  model=MODEL, n_full=256)


# ------------------------------------------------------------------------- gradients
def test_smoothed_probability_forward_gradient_against_central_differences():
    # A fine step: the step count is piecewise constant in the parameters, and at step 0.05 a
    # change of it moves α_max by ~1e-9 rad, far below what the differences resolve. One
    # direction in (m0, Jn, σ) at once: the forward-mode program compiles for minutes.
    model = FullModel(orbits=1, step=0.05)
    rates = SAMPLER.rates
    key = jax.random.key(7)
    N, n = 512, 32
    draws = P.RateNoise.draw(SAMPLER, key, N)
    psi0 = SAMPLER.sample(key, N).psi0
    np.testing.assert_array_equal(draws.omega(rates), SAMPLER.sample(key, N).omega)  # the same draws
    direction = jnp.array([1.0, -0.5, 0.7])

    def estimate(s):
        x = s * direction
        sat = eqx.tree_at(lambda t: (t.m0, t.Jn), SAT, (SAT.m0 * (1 + x[0]), SAT.Jn * (1 + x[1])))
        r = jax.tree.map(lambda v: v * (1 + x[2]), rates)
        return mf.smoothed_probability(sat, draws, psi0, r, np.deg2rad(40.0), H, ATM, n=n, model=model)[0]

    value_and_slope = jax.jit(lambda s: jax.jvp(estimate, (s,), (jnp.ones((), jnp.float64),)))
    at = lambda s: value_and_slope(jnp.asarray(s, jnp.float64))  # noqa: E731  (one dtype: one compile)
    value, slope = at(0.0)
    assert 0.05 < float(value) < 0.95
    eps = 1e-4
    fd = (at(eps)[0] - at(-eps)[0]) / (2 * eps)
    assert float(slope) == pytest.approx(float(fd), rel=1e-4, abs=1e-7)
    assert abs(float(slope)) > 1e-2  # P depends on the restoring moment and the rates


def test_smoothed_probability_agrees_with_the_indicator_estimate_on_the_same_draws():
    # Same draws, same model: the smoothed and indicator corrections differ by the O(h²) kernel
    # bias and their sampling noise, not by the ~10° offset between the models at 380 km.
    key = jax.random.key(8)
    N, n = 8192, 256
    draws = P.RateNoise.draw(SAMPLER, key, N)
    states = SAMPLER.sample(key, N)
    alpha_star = np.deg2rad(40.0)
    value, se = jax.jit(lambda: mf.smoothed_probability(SAT, draws, states.psi0, SAMPLER.rates, alpha_star, H, ATM,
                                                        n=n, model=MODEL))()
    full, _ = mf.evaluate_full(SAT, jax.tree.map(lambda x: np.asarray(x)[:n], states), H, ATM, MODEL)
    closed = eqx.filter_jit(P.oscillations)(SAT, draws, SAMPLER.rates, H, ATM).alpha_max  # one program, not eager
    ind = mf.probability_estimate(full["alpha_max"], closed, alpha_star)
    assert abs(float(value) - ind.value) < 3 * max(float(se), ind.se)
    assert abs(ind.value - ind.closed_value) > 3 * ind.se  # the correction matters here
