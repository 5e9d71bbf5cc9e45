"""The main job at reduced size: its cross-check, its gradient and its outputs."""

import equinox as eqx
import jax
import matplotlib
import numpy as np

matplotlib.use("Agg")

from nanosat_jax import demo, presets, probability  # noqa: E402
from nanosat_jax.atmosphere import USSA76  # noqa: E402
from nanosat_jax.sampling import NormalRates, SeparationSampler  # noqa: E402


def test_demo_small():
    n, sub = 512, 8
    summary, samples, fig = demo.run(n=n, subsample=sub, sigma_deg=0.05, orbits=1.0, H_end_km=330.0, progress=False)
    # Eq. (1) integrated directly reproduces the closed form on the draws it shares with it.
    np.testing.assert_allclose(samples["alpha_max_eq1_subsample"], samples["alpha_max"][:sub], atol=1e-7)
    assert summary["cross_check"]["eq1_minus_closed_form_max_abs_rad"] < 1e-7
    # At 380 km the full model swings wider on average than the closed form (|a|/n² = 3).
    assert np.mean(samples["alpha_max_full_subsample"]) > np.mean(samples["alpha_max"][:sub])
    assert "warning" in summary["separation"]["validity"]
    # P(α_max > limit) as counted on the samples the demo writes.
    above = summary["separation"]["probability_alpha_max_above_deg"]
    assert 0 < above["30.0"] < 1 and all(p == np.mean(samples["alpha_max"] > np.deg2rad(float(x))) for x, p in above.items())
    # dP/d(Δ/l) against central differences on the same draws.
    sat, atm = presets.samsat_qb50_like(), USSA76()
    sampler = SeparationSampler(NormalRates.article(float(np.deg2rad(0.05))), alpha0=float(np.deg2rad(1.0)))
    draws = probability.RateNoise.draw(sampler, jax.random.fold_in(jax.random.PRNGKey(0), 1), n)
    P = lambda margin: float(probability.stabilization_probability(eqx.tree_at(lambda s: s.m0, sat, -2.0 * margin), draws,
                                                     sampler.rates, np.deg2rad(90.0), 380e3, atm)[0])
    r = summary["requirement"]
    h = 1e-4
    fd = (P(r["static_margin"] + h) - P(r["static_margin"] - h)) / (2 * h)
    np.testing.assert_allclose(r["dP_d_static_margin"], fd, rtol=1e-5)
    np.testing.assert_allclose(r["P_alpha_max_le_alpha_star"], P(r["static_margin"]), rtol=1e-12)
    assert samples["lifetime"].shape == (n,) and np.all(samples["lifetime"] > 0)
    assert len(fig.axes) == 3
