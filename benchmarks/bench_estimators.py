"""Benchmark: the H* estimators at 10⁴ draws — first call and run time, and the gradient against the forward.

`probability.stabilization_probability`, its gradient in the rate law's σ (`jax.grad`),
`expected_beta` and `quantile` (p = 0.9), each with ``H_star``: draws separated at H = 300 km
(normal rates σy = σz = 4 mrad/s, σx = σy/3: `NormalRates.article(4e-3)`; α0 uniform in [0°, 10°]),
α* = 45°, H* = 230 km. Each is called as a user calls it (compiled by itself); "first" is trace +
compile + run with the persistent cache off, "run" the best of three later calls. Issue #15 asks
for ≤ 1 s forward at 10⁴ draws, a gradient ≤ 3× the forward, and ≤ 20 s first calls.

The estimators run on the devices the process has: ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
gives one per core, each computing its share of the draws (the JSON's name then says so).

    python benchmarks/bench_estimators.py [--n 10000] [--only P grad_P E_beta q90]
"""

import argparse
import os
import sys
import time
from pathlib import Path

import _path  # noqa: F401  (this checkout's nanosat_jax, not the installed one)
import jax
import numpy as np

from nanosat_jax import probability, sampling
from nanosat_jax._cache import use_compilation_cache
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.presets import samsat_qb50_like

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write  # noqa: E402

H, H_STAR, DEG = 300e3, 230e3, np.pi / 180


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=10_000, help="draws")
    p.add_argument("--only", nargs="+", default=["P", "grad_P", "E_beta", "q90"])
    args = p.parse_args()
    use_compilation_cache(False)  # first calls compile
    sat, atm = samsat_qb50_like(), USSA76()
    smp = sampling.SeparationSampler(sampling.NormalRates.article(4e-3), alpha0_range=(0.0, 10 * DEG))
    draws, rates = probability.RateNoise.draw(smp, jax.random.PRNGKey(0), args.n), smp.rates
    kw = {"H_star": H_STAR}
    calls = {
        "P": lambda: probability.stabilization_probability(sat, draws, rates, 45 * DEG, H, atm, **kw),
        "grad_P": lambda: jax.grad(lambda r: probability.stabilization_probability(sat, draws, r, 45 * DEG, H, atm, **kw)[0])(rates),
        "E_beta": lambda: probability.expected_beta(sat, draws, rates, H, atm, **kw),
        "q90": lambda: probability.quantile(sat, draws, rates, 0.9, H, atm, **kw),
    }
    out = {}
    for name in args.only:
        fn = lambda: jax.block_until_ready(calls[name]())  # noqa: E731
        t0 = time.perf_counter()
        fn()
        first = time.perf_counter() - t0
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            fn()
            runs.append(time.perf_counter() - t0)
        out[name] = {"first_call_s": first, "run_s": min(runs), "load_average": os.getloadavg()}
        print(f"{name:7s} {args.n} draws on {jax.device_count()} device(s): first call {first:6.1f} s, run {min(runs):6.3f} s "
              f"(load {out[name]['load_average'][0]:.1f})", flush=True)
    if "P" in out and "grad_P" in out:
        out["ratio_grad_to_forward"] = out["grad_P"]["run_s"] / out["P"]["run_s"]
        print(f"gradient / forward: {out['ratio_grad_to_forward']:.1f}× (issue #15 asks ≤ 3×)")
    name = "bench_estimators" + ("" if jax.device_count() == 1 else f"_{jax.device_count()}_devices")
    print(f"wrote {write(name, {'draws': args.n, 'devices': jax.device_count(), 'H_m': H, 'H_star_m': H_STAR, 'results': out})}")


if __name__ == "__main__":
    main()
