"""Multi-fidelity estimates against plain full-model Monte Carlo: cost at equal standard error.

For the SamSat-QB50-like preset at 380 km and 320 km, rates σ = 0.05 and 0.1 °/s (σx = σ/3,
α0 = 1°), `multifidelity.separation_estimates` evaluates the closed form on N draws and the full
model (`FullModel()`: 10 orbits, flow turning with the orbit, gravity gradient) on the first n,
and reports for P(α_max ≤ α*), E[β̄] and the 90th α_max percentile: the correlation of the
paired outputs, the variance reduction against plain full-model Monte Carlo on n draws, and the
cost ratio at equal standard error (plain Monte Carlo needs n × variance reduction full-model
samples; the estimate took n full-model and N closed-form samples, each at its measured wall
time per sample). The weights: λ = 1 (the default) and, from the same samples, λ̂*.

    python benchmarks/bench_multifidelity.py [--N 65536] [--n 512] [--orbits 10]
"""

import argparse
import math
import os

import _path  # noqa: F401  (this checkout's nanosat_jax, not the installed one)
import jax
import numpy as np

import nanosat_jax as nj
from nanosat_jax import multifidelity as mf
from nanosat_jax.full_model import FullModel
from nanosat_jax.presets import samsat_qb50_like

try:
    from _common import write
except ImportError:  # run from the repository root
    from benchmarks._common import write

ALPHA_STARS_DEG = (20.0, 30.0, 45.0, 60.0, 90.0)


def case(sat, atm, H, sigma_deg, N, n, model, key):
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(sigma_deg)))
    est = mf.separation_estimates(sat, sampler, key, N=N, n=n, H=H, atmosphere=atm, model=model,
                                  alpha_star=np.deg2rad(ALPHA_STARS_DEG), percentiles=(50.0, 90.0))
    out = est.summary()
    full, closed = est.samples["full"], est.samples["closed"]
    c_f, c_c = est.cost["full"]["s_per_sample"], est.cost["closed"]["s_per_sample"]
    optimal = {"beta_bar_m2_kg": mf.mean(full["beta_bar"], closed["beta_bar"], "optimal")}
    for a in ALPHA_STARS_DEG:
        optimal[f"P_{a:g}deg"] = mf.probability_estimate(full["alpha_max"], closed["alpha_max"], np.deg2rad(a), "optimal")
    out["optimal_weight"] = {k: {**e.as_dict(), "cost_ratio_at_equal_se": e.cost_ratio(c_f, c_c)} for k, e in optimal.items()}
    out["full_minus_closed_deg"] = {
        "alpha_max_mean": math.degrees(full["alpha_max"].mean() - closed["alpha_max"][:n].mean()),
        "alpha_max_p90": math.degrees(np.quantile(full["alpha_max"], 0.9) - np.quantile(closed["alpha_max"][:n], 0.9)),
    }
    return out


def report(name, out):
    print(f"\n{name}: full − closed on the pairs: mean α_max {out['full_minus_closed_deg']['alpha_max_mean']:+.2f}°, "
          f"p90 {out['full_minus_closed_deg']['alpha_max_p90']:+.2f}°;  s/sample full "
          f"{out['cost']['full']['s_per_sample']:.2e}, closed {out['cost']['closed']['s_per_sample']:.2e}")
    rows = [(f"P(α_max ≤ {k})", v) for k, v in out["probability_alpha_max_le"].items()]
    rows += [("E[β̄]", out["beta_bar_m2_kg"]), ("p90 α_max", out["alpha_max_percentiles_rad"]["90"])]
    rows += [(f"λ* {k}", v) for k, v in out["optimal_weight"].items()]
    for label, r in rows:
        print(f"  {label:22s} value {r['value']:.5g} ± {r['se']:.2g}  (closed {r['closed_value']:.5g})  ρ {r['correlation']:.3f}"
              f"  VR {r['variance_reduction']:7.2f}  cost ratio {r['cost_ratio_at_equal_se']:7.2f}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--N", type=int, default=2**16)
    parser.add_argument("--n", type=int, default=512)
    parser.add_argument("--orbits", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sat, atm, model = samsat_qb50_like(), nj.USSA76(), FullModel(orbits=args.orbits)
    load_start = os.getloadavg()[0]
    results = {}
    for H in (380e3, 320e3):
        for sigma in (0.05, 0.1):
            name = f"H{H / 1e3:g}km_sigma{sigma:g}deg_s"
            results[name] = case(sat, atm, H, sigma, args.N, args.n, model, jax.random.key(args.seed))
            report(name, results[name])
    load = {"start": load_start, "end": os.getloadavg()[0]}
    print(f"\n1-minute load average {load['start']:.1f} (start), {load['end']:.1f} (end) on {os.cpu_count()} cores")
    path = write("bench_multifidelity", {"N": args.N, "n": args.n, "model": model.describe(),
                                         "alpha_stars_deg": list(ALPHA_STARS_DEG), "load_average": load,
                                         "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
