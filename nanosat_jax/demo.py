"""The main job, end to end on the embedded defaults: the mission of the SamSat-QB50-like preset.

1. Separation at ``altitude_km``: α_max and β̄ of ``n`` random separations by the closed form.
2. A brute-force cross-check on the first ``subsample`` of the same draws: eq. (1) integrated
   directly (the closed form's own model, which it must reproduce) and the full model (flow turning
   with the orbit, gravity gradient: what flies), with |a|/n² and the closed form's validity warning.
3. The descent to ``H_end_km``: α_max(H), β̄(H) and the lifetime of the n samples.
4. P(α_max ≤ α*) at separation by the conditional Monte Carlo estimator, and its gradient with
   respect to the static stability margin Δ/l (m0 = −2Δ/l for the box body).

`run` returns the summary (JSON-serialisable), the samples and the figure; the CLI's ``demo`` writes
them. Units: SI and radians in the samples, degrees in the summary where named ``_deg``.
"""

from __future__ import annotations

import time
import warnings
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import numpy as np

from . import full_model, integrate, monte_carlo, presets, probability, provenance, statistics
from .atmosphere import USSA76
from .sampling import NormalRates, SeparationSampler

if TYPE_CHECKING:  # matplotlib is imported when the figure is drawn
    from matplotlib.figure import Figure

__all__ = ["run"]


def _percentiles_deg(x) -> dict:
    x = np.rad2deg(np.asarray(x))
    return {"mean": float(x.mean()), "p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90)),
            "p99": float(np.percentile(x, 99))}


def run(
    *,
    n: int = 10_000,
    subsample: int = 200,
    sigma_deg: float = 0.2,
    alpha0_deg: float = 1.0,
    altitude_km: float = 380.0,
    H_end_km: float = 230.0,
    alpha_star_deg: float = 90.0,
    orbits: float = 10.0,
    seed: int = 0,
    progress: bool = True,
) -> tuple[dict, dict[str, np.ndarray], Figure]:
    """Run the demo; returns (summary dict, samples dict of numpy arrays, matplotlib figure).

    Args:
        n: closed-form samples. subsample: draws (the first ones) integrated directly by eq. (1) and
            by the full model. sigma_deg: σ of ωy, ωz in deg/s (σx = σ/3). alpha0_deg: α0, deg.
        altitude_km: separation altitude, km. H_end_km: end of the descent, km.
        alpha_star_deg: the requirement's α*, deg. orbits: horizon of the direct integrations, in
            orbital periods. seed: PRNG seed. progress: show progress bars.
    """
    start = time.perf_counter()
    satellite, atmosphere = presets.samsat_qb50_like(), USSA76()
    sigma = float(np.deg2rad(sigma_deg))
    sampler = SeparationSampler(NormalRates.article(sigma), alpha0=float(np.deg2rad(alpha0_deg)))
    key = jax.random.PRNGKey(seed)
    H = altitude_km * 1e3
    timings = {}

    # 1. Separation by the closed form (it warns where |a|/n² is small: the cross-check shows why).
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # reported in the summary and printed by the CLI
        sep = monte_carlo.separation_study(satellite, sampler, key, n, H=H, atmosphere=atmosphere, progress=progress)
    timings["separation_closed_form_s"] = time.perf_counter() - t

    # 2. Brute force on the first draws: eq. (1) (same model) and the full model (what flies).
    t = time.perf_counter()
    states = monte_carlo.sample_block(sampler, key, 0, subsample)
    t1 = float(full_model.horizon(H, orbits))
    eq1 = integrate.simulate_separation(
        satellite, states.omega, states.alpha0, states.phi0, H, t1, atmosphere,
        save=integrate.SaveExtremes(num=8192), rtol=1e-9, atol=1e-11,
    )  # fmt: skip
    timings["eq1_direct_s"] = time.perf_counter() - t
    t = time.perf_counter()
    full = jax.jit(lambda st: full_model.separation_outputs(satellite, st, H, atmosphere, None, full_model.FullModel(orbits)))(states)
    timings["full_model_s"] = time.perf_counter() - t
    cf_sub = sep.samples["alpha_max"][:subsample]
    # Eq. (1) continues α past π on a swing over the top; the angle of attack then reaches π.
    eq1_max = np.minimum(np.asarray(eq1.alpha_max), np.pi)
    full_max = np.asarray(full["alpha_max"])
    below = cf_sub < np.deg2rad(178.0)

    # 3. Descent by the averaged (drag-coupled adiabatic) path.
    t = time.perf_counter()
    dH = 10e3
    report = (H, H_end_km * 1e3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the same validity warning as the separation's
        des = monte_carlo.descent_study(satellite, sampler, key, n, H0=H, H_end=H_end_km * 1e3, dH=dH,
                                        report_heights=report, atmosphere=atmosphere, progress=progress)
    timings["descent_s"] = time.perf_counter() - t

    # 4. P(α_max ≤ α*) and its derivative with respect to the static margin Δ/l (m0 = −2Δ/l).
    t = time.perf_counter()
    draws = probability.RateNoise.draw(sampler, jax.random.fold_in(key, 1), n)
    alpha_star = float(np.deg2rad(alpha_star_deg))

    def p_of_margin(margin):
        sat = eqx.tree_at(lambda s: s.m0, satellite, -2.0 * margin)
        return probability.stabilization_probability(sat, draws, sampler.rates, alpha_star, H, atmosphere)

    margin = -0.5 * satellite.m0
    (p, p_se), dp = jax.jit(lambda m: (p_of_margin(m), jax.grad(lambda x: p_of_margin(x)[0])(m)))(margin)
    timings["probability_and_gradient_s"] = time.perf_counter() - t

    life = des.samples["lifetime"] / 86400.0
    summary = {
        "separation": {
            "altitude_km": altitude_km, "n": n, "model": "closed form (eqs. 4–6)",
            "alpha_max_deg": {k: sep.summary["alpha_max"][k] for k in ("mean", "std")}
            | {"p90": sep.summary["alpha_max"]["percentiles"]["90"]},
            "beta_bar_mean_m2_kg": sep.summary["beta_bar"]["mean"],
            # α reaches 180° only on a set of measure zero of 3-D rates: how far the draws swing
            # from the flow is told by P(α_max > limit).
            "fraction_not_stabilized": sep.summary["fraction_not_stabilized"],
            "probability_alpha_max_above_deg": sep.summary["probability_alpha_max_above_deg"],
            "validity": sep.summary["validity"],
        },
        "cross_check": {
            "subsample": subsample, "horizon_orbits": orbits,
            "closed_form_alpha_max_deg": _percentiles_deg(cf_sub),
            "eq1_direct_alpha_max_deg": _percentiles_deg(eq1_max),
            # Near 180° the direct integration meets the stiff centrifugal barrier (G ≈ −R) and
            # loses digits; the closed form does not. The agreement is stated below 178°.
            "eq1_minus_closed_form_max_abs_rad": float(np.max(np.abs(eq1_max - cf_sub)[below], initial=0.0)),
            "eq1_compared_below_178_deg": int(below.sum()),
            "full_model_alpha_max_deg": _percentiles_deg(full_max),
            "full_model_beta_bar_mean_m2_kg": float(np.mean(full["beta_bar"])),
        },
        "descent": {
            "H_end_km": H_end_km,
            "alpha_max_deg_at_H_end": des.summary["at_height"][f"{H_end_km:g}km"]["alpha_max"]["mean"],
            "lifetime_days": {"p5": float(np.percentile(life, 5)), "p50": float(np.percentile(life, 50)),
                              "p95": float(np.percentile(life, 95))},
        },
        "requirement": {
            "alpha_star_deg": alpha_star_deg, "P_alpha_max_le_alpha_star": float(p), "standard_error": float(p_se),
            "static_margin": float(margin), "dP_d_static_margin": float(dp), "estimator": "conditional Monte Carlo, closed form",
        },
        "timings_s": timings | {"total": time.perf_counter() - start},
    }
    summary["provenance"] = provenance.record(
        command="demo", n=n, subsample=subsample, seed=seed, sigma_deg_per_s=sigma_deg, sigma_x_deg_per_s=sigma_deg / 3,
        alpha0_deg=alpha0_deg, altitude_km=altitude_km, H_end_km=H_end_km, alpha_star_deg=alpha_star_deg, orbits=orbits,
        satellite=satellite.describe(), atmosphere=atmosphere.describe(), sampler=sampler.describe(),
        full_model=full_model.FullModel(orbits).describe(),
        eq1_integrator="diffrax Dopri8, PID rtol=1e-9 atol=1e-11, SaveExtremes(8192)",
    )
    samples = {
        "alpha_max": sep.samples["alpha_max"], "beta_bar": sep.samples["beta_bar"],
        "alpha_max_eq1_subsample": eq1_max, "alpha_max_full_subsample": full_max,
        "beta_bar_full_subsample": np.asarray(full["beta_bar"]),
        "heights": des.samples["heights"], "mean_beta_bar_vs_height": des.samples["beta_bar"].mean(axis=0),
        "lifetime": des.samples["lifetime"],
    }
    return summary, samples, _figure(summary, samples, sigma_deg, altitude_km)


def _figure(summary, samples, sigma_deg, altitude_km):
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.2))
    for x, label, style in (
        (samples["alpha_max"], f"closed form, {samples['alpha_max'].size} samples", "-"),
        (samples["alpha_max_eq1_subsample"], f"eq. (1) integrated, first {samples['alpha_max_eq1_subsample'].size}", "--"),
        (samples["alpha_max_full_subsample"], "full model (orbit rotation, gravity gradient)", "-"),
    ):
        xs, ps = statistics.ecdf(np.rad2deg(x))
        ax1.step(xs, ps, style, where="post", label=label)
    ratio = summary["separation"]["validity"]["abs_a_over_n2"]
    ax1.set(xlabel="α_max, deg", ylabel="P(α_max ≤ α)",
            title=f"separation at {altitude_km:g} km, σ = {sigma_deg}°/s (|a|/n² = {ratio:.2g})")
    ax1.legend(fontsize=8)
    ax2.plot(samples["heights"] / 1e3, samples["mean_beta_bar_vs_height"])
    ax2.invert_xaxis()
    ax2.set(xlabel="altitude, km", ylabel="mean β̄, m²/kg", title="averaged descent")
    xs, ps = statistics.ecdf(samples["lifetime"] / 86400.0)
    ax3.step(xs, ps, where="post")
    ax3.set(xlabel="days", ylabel="P(lifetime ≤ t)", title=f"lifetime to {summary['descent']['H_end_km']:g} km")
    for ax in (ax1, ax2, ax3):
        ax.grid(alpha=0.3)
    r = summary["requirement"]
    fig.suptitle(f"P(α_max ≤ {r['alpha_star_deg']:g}°) at separation = {r['P_alpha_max_le_alpha_star']:.3f} "
                 f"(closed form), dP/d(Δ/l) = {r['dP_d_static_margin']:.2f} per unit static margin")
    fig.tight_layout()
    return fig
