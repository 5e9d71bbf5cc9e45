"""Benchmark: peak memory of a separation study that keeps no samples (``keep=()``), against N.

Each N runs in a fresh process (the peak resident set, `resource.getrusage`'s ``ru_maxrss``, is a
per-process maximum): after imports and warm-up studies that compile the full and the last block's shapes, the study of
N samples runs with ``keep=()``; the child reports the peak RSS before and after it and the wall
time. Streaming holds one block (BLOCK samples) plus fixed-size histograms, so the peak must not
grow with N; an N too long to run here is extrapolated in time only (``--extrapolate``).
Writes benchmarks/results/bench_memory.json.

    python benchmarks/bench_memory.py [--n 1000000 1000000000] [--extrapolate N]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path


def child(n: int) -> dict:
    import jax
    import numpy as np

    from nanosat_jax import monte_carlo, sampling
    from nanosat_jax.presets import samsat_qb50_like

    sat = samsat_qb50_like()
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    key = jax.random.PRNGKey(0)
    study = lambda m: monte_carlo.separation_study(sat, smp, key, m, progress=False, keep=())  # noqa: E731
    for m in {monte_carlo.BLOCK, n % monte_carlo.BLOCK} - {0}:
        study(m)  # compiles the full-block shape and that of the last, partial block
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    start = time.perf_counter()
    result = study(n)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"n": n, "seconds": seconds, "samples_per_s": n / seconds, "peak_rss_bytes_before": before,
            "peak_rss_bytes": peak, "alpha_max_mean_deg": result.summary["alpha_max"]["mean"],
            "load_average": os.getloadavg()}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, nargs="+", default=[1_000_000, 1_000_000_000])
    p.add_argument("--extrapolate", type=int, default=0, help="an N above the largest run whose time is extrapolated from it")
    p.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child)))
        return
    root = Path(__file__).resolve().parent.parent
    sys.path[:0] = [str(root), str(root / "benchmarks")]
    from _common import write

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    runs = []
    for n in args.n:
        done = subprocess.run([sys.executable, __file__, "--child", str(n)], capture_output=True, text=True, env=env, check=True)
        run = json.loads(done.stdout.strip().splitlines()[-1])
        runs.append(run)
        print(f"N = {n:.0e}: {run['seconds']:.1f} s ({run['samples_per_s']:,.0f}/s), peak RSS {run['peak_rss_bytes'] / 1e9:.2f} GB "
              f"(after warm-up {run['peak_rss_bytes_before'] / 1e9:.2f} GB), load {run['load_average'][0]:.1f}")
    largest = max(runs, key=lambda r: r["n"])
    growth = largest["peak_rss_bytes"] - min(runs, key=lambda r: r["n"])["peak_rss_bytes"]
    extrapolated = None
    if args.extrapolate > largest["n"]:
        extrapolated = {"n": args.extrapolate, "seconds": args.extrapolate / largest["samples_per_s"],
                        "peak_rss_bytes": largest["peak_rss_bytes"],
                        "basis": f"time at the throughput of N = {largest['n']:.0e}; memory as measured there (independent of N)"}
        print(f"N = {args.extrapolate:.0e} (extrapolated): {extrapolated['seconds'] / 60:.0f} min, peak RSS "
              f"{extrapolated['peak_rss_bytes'] / 1e9:.2f} GB")
    print(f"peak growth from N = {min(args.n):.0e} to {largest['n']:.0e}: {growth / 1e6:+.0f} MB")
    print(f"wrote {write('bench_memory', {'runs': runs, 'extrapolated': extrapolated, 'peak_growth_bytes': growth})}")


if __name__ == "__main__":
    main()
