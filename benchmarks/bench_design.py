"""Cost of the gradient relative to the forward estimate, at 10⁴ samples (goal ≤ 3×).

For each estimator (conditional-MC P(α_max ≤ α*), pathwise E[β̄], the 90 % quantile of α_max)
and for the full design chain (geometry → aero summary → Satellite → estimator), times the
compiled forward value and the compiled value-and-gradient with respect to every design
variable and the rate σ's. Median of ``--repeats`` warm runs; compile time excluded.

    python benchmarks/bench_design.py [--n 10000] [--repeats 20]
"""

import argparse
import time

import equinox as eqx
import jax
import numpy as np

import nanosat_jax  # noqa: F401
from nanosat_jax import design as D
from nanosat_jax import probability as P
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.sampling import NormalRates, SeparationSampler

try:
    from _common import write
except ImportError:  # run from the repository root
    from benchmarks._common import write


def _time(fn, *args, repeats):
    jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()

    atm, H, alpha_star = USSA76(), 300e3, np.deg2rad(30.0)
    rates = NormalRates(1e-3, 3e-3, 3e-3)
    sampler = SeparationSampler(rates, alpha0_range=(0.0, np.deg2rad(10.0)))
    draws = P.RateNoise.draw(sampler, jax.random.key(0), args.n)
    design = D.CubeSatDesign(cm_x=0.0, feather_length=0.2, feather_cant=0.35)
    sat = design.satellite()

    estimators = {
        "probability": lambda s, r: P.probability(s, draws, r, alpha_star, H, atm)[0],
        "expected_beta": lambda s, r: P.expected_beta(s, draws, r, H, atm)[0],
        "quantile_90": lambda s, r: P.quantile(s, draws, r, 0.9, H, atm),
    }
    results = {}
    for name, f in estimators.items():
        fwd = eqx.filter_jit(f)
        grad = eqx.filter_jit(jax.value_and_grad(f, argnums=(0, 1)))
        t_f, t_g = _time(fwd, sat, rates, repeats=args.repeats), _time(grad, sat, rates, repeats=args.repeats)
        results[name] = {"forward_s": t_f, "value_and_grad_s": t_g, "ratio": t_g / t_f}
    # The whole chain: design variables → geometry → aerodynamics → estimator.
    chain = lambda d, r: P.probability(d.satellite(), draws, r, alpha_star, H, atm)[0]  # noqa: E731
    fwd = eqx.filter_jit(chain)
    grad = eqx.filter_jit(jax.value_and_grad(chain, argnums=(0, 1)))
    t_f, t_g = _time(fwd, design, rates, repeats=args.repeats), _time(grad, design, rates, repeats=args.repeats)
    results["design_chain_probability"] = {"forward_s": t_f, "value_and_grad_s": t_g, "ratio": t_g / t_f}
    for name, r in results.items():
        print(f"{name:28s} forward {r['forward_s'] * 1e3:8.2f} ms   value+grad {r['value_and_grad_s'] * 1e3:8.2f} ms   ratio {r['ratio']:.2f}")
    path = write("bench_design", {"n": args.n, "repeats": args.repeats, "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
