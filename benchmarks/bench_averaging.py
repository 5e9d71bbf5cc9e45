"""Benchmark: 10⁶ random initial conditions → (α_max, β̄) with nanosat_jax.averaging.

Compares against a scipy per-sample loop (scipy.special Carlson functions, numpy roots) on a
subset in the same run. Prints and saves JSON (machine, library versions, samples/s, ratio).
Usage: python benchmarks/bench_averaging.py [--n 1000000] [--n-ref 2000] [--out bench_averaging.json]
"""

import argparse
import json
import os
import platform
import time

import nanosat_jax  # noqa: F401  (float64)

import jax
import jax.numpy as jnp
import numpy as np
import scipy
from scipy.special import elliprd, elliprf

from nanosat_jax.averaging import Oscillation

COEFFS = np.array([2.0, 0.3, -0.5, 0.1, 0.05])  # a_σ0 … a_σ4, m²/kg


def draw(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.deg2rad(0.2)  # σ of the transverse rates, rad/s (article's Fig. 1 scale is 0.05–0.3 °/s)
    return (np.deg2rad(1.0) * np.ones(n), rng.normal(0, s, n), rng.normal(0, s, n),
            rng.normal(0, s / 3, n) * 0.5, -np.full(n, 1e-5) * rng.uniform(0.5, 2.0, n))


@jax.jit
def jax_batch(al, ad, wp, R, a):
    o = Oscillation.from_initial_state(al, ad, wp, R, a)
    return o.alpha_max, o.mean_ballistic_coefficient(jnp.asarray(COEFFS))


def scipy_one(al, ad, wp, R, a):
    """Per-sample reference: numpy cubic roots, scipy Carlson, eq. 6 by Gauss–Legendre in θ."""
    G = R * np.cos(al) + wp * np.sin(al)
    E = 0.5 * (ad**2 + wp**2 + R**2) + a * np.cos(al)
    r = np.sort(np.roots([2 * a, -2 * E, 2 * R * G - 2 * a, 2 * E - R * R - G * G]).real)
    x0, x1, x2 = r
    A, m = x2 - x1, (x2 - x1) / (x2 - x0)
    th, w = np.polynomial.legendre.leggauss(32)
    th = np.pi / 4 * (th + 1)
    wt = w / np.sqrt(1 - m * np.sin(th) ** 2)
    u = x1 + A * np.cos(th) ** 2
    beta = np.sum(wt * np.polyval(COEFFS[::-1], u)) / np.sum(wt)
    _ = elliprf(0.0, 1 - m, 1.0) - elliprd(0.0, 1 - m, 1.0) / 3  # the h2 route, for parity of work
    return np.arccos(np.clip(x1, -1, 1)), beta


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=10**6)
    p.add_argument("--n-ref", type=int, default=2000)
    p.add_argument("--out", default="bench_averaging.json")
    args = p.parse_args()
    x = [jnp.asarray(v) for v in draw(args.n)]
    t = time.perf_counter()
    jax.block_until_ready(jax_batch(*x))
    t_first = time.perf_counter() - t
    times = []
    for _ in range(3):
        t = time.perf_counter()
        out = jax.block_until_ready(jax_batch(*x))
        times.append(time.perf_counter() - t)
    t_run = min(times)
    rate = args.n / t_run
    sub = [np.asarray(v[: args.n_ref]) for v in x]
    t = time.perf_counter()
    ref = np.array([scipy_one(*s) for s in zip(*sub)])
    t_ref = time.perf_counter() - t
    rate_ref = args.n_ref / t_ref
    dev = np.max(np.abs(np.asarray(out[0][: args.n_ref]) - ref[:, 0]))
    res = dict(
        n=args.n, n_ref=args.n_ref, jax_samples_per_s=rate, compile_plus_first_run_s=t_first,
        compile_s_estimate=t_first - t_run, scipy_samples_per_s=rate_ref, ratio=rate / rate_ref,
        max_abs_dev_alpha_max_rad=float(dev), goal_samples_per_s=1e7,
        machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                     jax_devices=[str(d) for d in jax.devices()]),
        versions=dict(python=platform.python_version(), jax=jax.__version__, numpy=np.__version__,
                      scipy=scipy.__version__, nanosat_jax=nanosat_jax.__version__),
    )
    print(json.dumps(res, indent=2))
    with open(args.out, "w") as f:
        json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
