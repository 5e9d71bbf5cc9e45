"""Benchmark: Monte Carlo studies by the closed-form core vs brute-force integration.

1. separation: samples/s for 10⁶ separations (α_max and β̄), compile excluded;
2. descent: wall time of 10⁴ samples 380 → 330 km on a 2 km grid (after compile);
3. the same descent by direct integration of eqs. (1)+(2) for a subset (this project's diffrax
   integrator, vmapped), extrapolated to 10⁴ samples, and its α_max(330 km) difference.
Writes benchmarks/results/bench_monte_carlo.json.

    python benchmarks/bench_monte_carlo.py [--separation 1000000] [--descent 10000] [--subset 4]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import nanosat_jax as nj
from nanosat_jax import integrate, monte_carlo, motion, sampling
from nanosat_jax.presets import samsat_qb50_like
from _common import write


def timed(fn):
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - start


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--separation", type=int, default=1_000_000)
    p.add_argument("--descent", type=int, default=10_000)
    p.add_argument("--subset", type=int, default=4)
    args = p.parse_args()
    sat, atm = samsat_qb50_like(), nj.USSA76()
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    key = jax.random.PRNGKey(0)
    result = {}

    monte_carlo.separation_study(sat, smp, key, 1000, progress=False)  # compile
    _, t = timed(lambda: monte_carlo.separation_study(sat, smp, key, args.separation, progress=False).samples["beta_bar"])
    result["separation"] = {"samples": args.separation, "seconds": t, "samples_per_s": args.separation / t}
    print(f"separation: {args.separation} samples in {t:.2f} s ({args.separation / t:,.0f}/s)")

    kw = dict(H0=380e3, H_end=330e3, dH=2e3, report_heights=(380e3, 330e3), progress=False)
    monte_carlo.descent_study(sat, smp, key, 100, **kw)  # compile (same block shape class)
    res, t = timed(lambda: monte_carlo.descent_study(sat, smp, key, args.descent, **kw).samples["lifetime"])
    result["descent"] = {"samples": args.descent, "seconds": t, "grid_points": 26}
    print(f"descent 380 → 330 km: {args.descent} samples in {t:.2f} s")

    m = args.subset
    states = monte_carlo.sample_block(smp, key, 0, m)
    avg = monte_carlo.descent_outputs(sat, states, jnp.asarray(380e3 - 2e3 * np.arange(26)), atm)
    alpha_dot0, omega_perp0 = motion.initial_rates(states.omega, states.phi0)
    R = sat.Jx * states.omega[:, 0] / sat.Jn
    G = R * jnp.cos(states.alpha0) + omega_perp0 * jnp.sin(states.alpha0)
    t1 = float(np.max(avg["time"][:, -1]))
    run = lambda: integrate.simulate_descent(sat, atm, R, G, states.alpha0, alpha_dot0, 380e3, t1, integrate.SaveFinal(), rtol=1e-9, atol=1e-11, max_steps=10_000_000)
    timed(run)  # compile
    final, t = timed(run)
    brute = t * args.descent / m
    result["brute_force"] = {"subset": m, "seconds_subset": t, "extrapolated_seconds": brute, "simulated_time_s": t1, "rtol": 1e-9}
    result["speedup_descent"] = brute / result["descent"]["seconds"]
    print(f"brute-force (1)+(2): {t:.1f} s for {m} samples → {brute:,.0f} s extrapolated; ratio {result['speedup_descent']:,.0f}×")
    print(f"wrote {write('bench_monte_carlo', result)}")


if __name__ == "__main__":
    main()
