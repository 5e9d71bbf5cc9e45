"""Benchmark: 10 000 trajectories of eq. (1) over 10 oscillation periods, jit+vmap vs scipy.

Reports compile time, steady-state time and the speed ratio against a scipy ``solve_ivp``
(DOP853, same tolerances) per-sample loop on a subset run in the same process, extrapolated to
the full batch. Writes benchmarks/results/bench_integrate.json.

    python benchmarks/bench_integrate.py [--samples 10000] [--scipy-subset 100]
"""

import argparse
import time

import _path  # noqa: F401  (this checkout's nanosat_jax, not the installed one)
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import nanosat_jax as nj
from _common import write


def initial_conditions(n, key):
    """Unit-free test set: a = −1 s⁻², α0 ∈ [5°, 150°], rates ~ N(0, 0.5) rad/s, mixed spin."""
    k1, k2, k3 = jax.random.split(key, 3)
    alpha0 = jax.random.uniform(k1, (n,), minval=np.deg2rad(5), maxval=np.deg2rad(150))
    rates = 0.5 * jax.random.normal(k2, (n, 3))
    iota = jax.random.uniform(k3, (n,), minval=0.2, maxval=1.0)
    R = iota * rates[:, 0]
    G = R * jnp.cos(alpha0) + rates[:, 2] * jnp.sin(alpha0)
    return R, G, alpha0, rates[:, 1]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--samples", type=int, default=10_000)
    p.add_argument("--scipy-subset", type=int, default=100)
    p.add_argument("--rtol", type=float, default=1e-10)
    p.add_argument("--atol", type=float, default=1e-12)
    args = p.parse_args()

    a = -1.0
    t1 = 10 * 2 * np.pi  # 10 small-amplitude periods
    R, G, alpha0, alpha_dot0 = initial_conditions(args.samples, jax.random.PRNGKey(0))
    opts = dict(rtol=args.rtol, atol=args.atol)

    result = {"samples": args.samples, "t1_s": t1, "a": a, **opts}
    for label, save in (("final", nj.SaveFinal()), ("extremes", nj.SaveExtremes(num=1024))):
        start = time.perf_counter()
        out = nj.simulate_angle_of_attack(R, G, a, alpha0, alpha_dot0, t1, save=save, **opts)
        jax.block_until_ready(out)
        first = time.perf_counter() - start
        start = time.perf_counter()
        out = nj.simulate_angle_of_attack(R, G, a, alpha0, alpha_dot0, t1, save=save, **opts)
        jax.block_until_ready(out)
        steady = time.perf_counter() - start
        result[label] = {"compile_s": first - steady, "steady_s": steady, "trajectories_per_s": args.samples / steady}
        print(f"jax/diffrax [{label}]: compile {first - steady:.2f} s, steady {steady:.2f} s ({args.samples / steady:,.0f} traj/s)")
    final = out.final

    m = args.scipy_subset
    Rn, Gn, a0, ad0 = (np.asarray(x[:m]) for x in (R, G, alpha0, alpha_dot0))
    start = time.perf_counter()
    worst = 0.0
    for i in range(m):
        def rhs(t, y, R=Rn[i], G=Gn[i]):
            al, ad = y
            return [ad, a * np.sin(al) - (G - R * np.cos(al)) * (R - G * np.cos(al)) / np.sin(al) ** 3]

        sol = solve_ivp(rhs, (0, t1), [a0[i], ad0[i]], method="DOP853", **opts)
        worst = max(worst, abs(abs(sol.y[0, -1]) - abs(float(final[0][i]))))
    scipy_s = (time.perf_counter() - start) * args.samples / m
    result["scipy_extrapolated_s"] = scipy_s
    result["scipy_subset"] = m
    result["max_abs_alpha_difference_on_subset"] = worst
    result["speedup_vs_scipy_final"] = scipy_s / result["final"]["steady_s"]
    result["speedup_vs_scipy_extremes"] = scipy_s / result["extremes"]["steady_s"]
    print(f"scipy solve_ivp loop: {scipy_s:.1f} s extrapolated from {m} samples (max |Δα| {worst:.1e} rad)")
    print(f"ratio scipy / jax: {result['speedup_vs_scipy_final']:.1f}× (final state), {result['speedup_vs_scipy_extremes']:.1f}× (extremes)")
    print(f"wrote {write('bench_integrate', result)}")


if __name__ == "__main__":
    main()
