"""Cost of the gradient relative to the forward estimate, at 10⁴ (and 10⁵) samples (goal ≤ 3×).

For each estimator (conditional-MC P(α_max ≤ α*) at separation and at H* = 250 km after the
descent, pathwise E[β̄], the 90 % quantile of α_max)
and for the full design chain (geometry → aero summary → Satellite → estimator), times the
compiled forward value and the compiled value-and-gradient with respect to every design
variable (all Satellite leaves, resp. all CubeSatDesign variables) and the rate σ's, as a user
writes them: ``eqx.filter_jit`` of the estimator and of ``jax.value_and_grad`` of it, the draws
closed over. Median of ``--repeats`` warm runs, forward and gradient interleaved; compile time
excluded. ``dispatch_s`` is a no-op ``eqx.filter_jit`` call on the same arguments: the fixed
per-call cost inside every number.

    python benchmarks/bench_design.py [--n 10000 100000] [--repeats 20]
"""

import argparse
import os
import time

import _path  # noqa: F401  (this checkout's nanosat_jax, not the installed one)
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


def _time(fns, *args, repeats):
    """Median wall time (s) of each compiled fn(*args), interleaved over ``repeats`` rounds."""
    for fn in fns:
        jax.block_until_ready(fn(*args))  # compile
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, t in zip(fns, times):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            t.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def run(n, repeats):
    atm, H, alpha_star = USSA76(), 300e3, np.deg2rad(30.0)
    rates = NormalRates(1e-3, 3e-3, 3e-3)
    sampler = SeparationSampler(rates, alpha0_range=(0.0, np.deg2rad(10.0)))
    draws = P.RateNoise.draw(sampler, jax.random.key(0), n)
    design = D.CubeSatDesign(cm_x=0.0, feather_length=0.2, feather_cant=0.35)
    sat = design.satellite()

    cases = {
        "probability": (lambda s, r: P.stabilization_probability(s, draws, r, alpha_star, H, atm)[0], sat),
        "expected_beta": (lambda s, r: P.expected_beta(s, draws, r, H, atm)[0], sat),
        "quantile_90": (lambda s, r: P.quantile(s, draws, r, 0.9, H, atm), sat),
        # The whole chain: design variables → geometry → aerodynamics → estimator.
        "design_chain_probability": (lambda d, r: P.stabilization_probability(d.satellite(), draws, r, alpha_star, H, atm)[0], design),
        # At H* = 250 km after the adiabatic descent (Newton on ω_t* through a 16-height path).
        "probability_descent_250km": (lambda s, r: P.stabilization_probability(s, draws, r, alpha_star, H, atm, H_star=250e3)[0], sat),
    }
    results = {}
    for name, (f, x) in cases.items():
        fwd = eqx.filter_jit(f)
        grad = eqx.filter_jit(jax.value_and_grad(f, argnums=(0, 1)))
        noop = eqx.filter_jit(lambda x, r: jax.tree.leaves(x)[0])
        t_f, t_g, t_0 = _time([fwd, grad, noop], x, rates, repeats=repeats)
        results[name] = {"forward_s": t_f, "value_and_grad_s": t_g, "ratio": t_g / t_f, "dispatch_s": t_0}
        print(f"n={n:<7d} {name:26s} forward {t_f * 1e3:8.2f} ms   value+grad {t_g * 1e3:8.2f} ms   "
              f"ratio {t_g / t_f:5.2f}   (dispatch {t_0 * 1e3:.2f} ms)")  # fmt: skip
    return results


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, nargs="+", default=[10_000, 100_000])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    results = {str(n): run(n, args.repeats) for n in args.n}
    # Other work on the machine inflates all times; the ratios are measured in one process.
    load = {"start": load_start, "end": os.getloadavg()[0]}
    print(f"1-minute load average {load['start']:.1f} (start), {load['end']:.1f} (end)")
    path = write("bench_design", {"n": args.n, "repeats": args.repeats, "load_average": load, "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
