"""Benchmark: the first call of every public entry point, in a fresh process, with and without the
persistent compilation cache (`nanosat_jax._cache`).

For each entry point three fresh processes run it (first call: trace + compile + run): ``off``
with the cache disabled (then a second call: the run alone), ``cold`` with an empty cache folder
(filled by that run), ``warm`` on the folder ``cold`` left. Imports are timed apart and excluded.
Sizes are small (compilation dominates): studies of 1000 samples (descent 380 → 230 km, 2 km
grid), the H* estimators on 1000 draws with H* = 230 km below H = 300 km, `full_model.run` on 16
states. The estimators are compiled by themselves and timed as a user calls them;
`design.probability_of` builds the satellite from the design eagerly and is timed under
``equinox.filter_jit``, as an optimisation loop calls it.

Goals of issue #15: ≤ 10 s per study and ≤ 20 s per H* estimator (first call, 2 cores). Prints a
table and writes benchmarks/results/compile.md and compile.json.

    python benchmarks/bench_compile.py [--only separation_study descent_study ...] [--modes off cold warm]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOALS_S = {"separation_study": 10.0, "descent_study": 10.0, "stabilization_probability(H*)": 20.0, "grad stabilization_probability(H*)": 20.0,
           "expected_beta(H*)": 20.0, "quantile(H*)": 20.0}


def _entry_points():
    """name → a function of no arguments that runs the entry point once and blocks on its result."""
    import jax
    import numpy as np

    from nanosat_jax import design, full_model, monte_carlo, probability, sampling
    from nanosat_jax.atmosphere import USSA76
    from nanosat_jax.presets import samsat_qb50_like

    sat, atm, key = samsat_qb50_like(), USSA76(), jax.random.PRNGKey(0)
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    H, H_star, deg = 300e3, 230e3, np.pi / 180
    req_sampler = sampling.SeparationSampler(sampling.NormalRates.article(4e-3), alpha0_range=(0.0, 10 * deg))
    draws = probability.RateNoise.draw(req_sampler, key, 1000)
    rates = req_sampler.rates
    req = design.Requirement(45 * deg, 0.9, H, req_sampler, atm, H_star=H_star)
    base = design.CubeSatDesign(cm_x=0.0, feather_length=0.2, feather_cant=0.35, num=31)
    import equinox as eqx

    block = jax.block_until_ready
    jit = lambda f: (lambda g: lambda: block(g()))(eqx.filter_jit(f))  # noqa: E731
    return {
        "separation_study": lambda: monte_carlo.separation_study(sat, smp, key, 1000, progress=False),
        "descent_study": lambda: monte_carlo.descent_study(sat, smp, key, 1000, H0=380e3, H_end=230e3,
                                                           report_heights=(380e3, 230e3), progress=False),
        "stabilization_probability(H*)": lambda: block(probability.stabilization_probability(sat, draws, rates, 45 * deg, H, atm, H_star=H_star)),
        "grad stabilization_probability(H*)": lambda: block(jax.grad(  # d/dσ through the rate law's parameters
            lambda r: probability.stabilization_probability(sat, draws, r, 45 * deg, H, atm, H_star=H_star)[0])(rates)),
        "expected_beta(H*)": lambda: block(probability.expected_beta(sat, draws, rates, H, atm, H_star=H_star)),
        "quantile(H*)": lambda: block(probability.quantile(sat, draws, rates, 0.9, H, atm, H_star=H_star)),
        "design.probability_of(H*)": jit(lambda: design.probability_of(base, req, draws)),
        "full_model.run": lambda: block(full_model.run(sat, monte_carlo.sample_block(smp, key, 0, 16), H, atm)[0].alpha_max),
    }


def child(name: str, cache: str | None, second: bool) -> dict:
    import warnings

    warnings.simplefilter("ignore")
    start = time.perf_counter()
    from nanosat_jax._cache import use_compilation_cache

    use_compilation_cache(cache is not None, cache)
    entries = _entry_points()
    imported = time.perf_counter() - start
    fn = entries[name]
    t0 = time.perf_counter()
    fn()
    t1 = time.perf_counter()
    if second:
        fn()
    t2 = time.perf_counter()
    return {"import_and_setup_s": imported, "first_call_s": t1 - t0, "second_call_s": t2 - t1 if second else None,
            "load_average": os.getloadavg()}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--only", nargs="+", help="entry points to time (default: all)")
    p.add_argument("--modes", nargs="+", default=["off", "cold", "warm"], choices=["off", "cold", "warm"])
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--cache", help=argparse.SUPPRESS)
    p.add_argument("--second", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    root = Path(__file__).resolve().parent.parent
    sys.path[:0] = [str(root), str(root / "benchmarks")]
    if args.child is not None:
        print(json.dumps(child(args.child, args.cache, args.second)))
        return
    from _common import machine, write

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    env.pop("NANOSAT_JAX_CACHE", None)
    names = args.only or list(_entry_points())
    results = {}
    for name in names:
        results[name] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for mode in args.modes:
                cmd = [sys.executable, __file__, "--child", name] + (["--second"] if mode == "off" else ["--cache", tmp])
                done = subprocess.run(cmd, capture_output=True, text=True, env=env)
                if done.returncode != 0:
                    raise RuntimeError(f"{name} ({mode}) failed:\n{done.stderr[-3000:]}")
                results[name][mode] = json.loads(done.stdout.strip().splitlines()[-1])
                r = results[name][mode]
                second = "" if r["second_call_s"] is None else f", second {r['second_call_s']:6.2f} s"
                print(f"{name:28s} {mode:5s} first call {r['first_call_s']:7.1f} s{second} (load {r['load_average'][0]:.1f})", flush=True)
    header = "| entry point | " + " | ".join(f"first call, cache {m} (s)" for m in args.modes) + " | second call, cache off (s) | goal (s) |"
    lines = [header, "|" + "---|" * (len(args.modes) + 3)]
    for name, r in results.items():
        goal = GOALS_S.get(name)
        first = [f"{r[m]['first_call_s']:.1f}" for m in args.modes]
        second = r.get("off", {}).get("second_call_s")
        lines.append(f"| {name} | " + " | ".join(first) + f" | {'–' if second is None else f'{second:.2f}'} | {goal or '–'} |")
    loads = [r[m]["load_average"][0] for r in results.values() for m in args.modes]
    m = machine()
    note = (f"\nMachine: {m['platform']}, {m['cpu_count']} CPUs, jax {m['jax']}, commit {m['git_commit']}; load average "
            f"{min(loads):.1f}–{max(loads):.1f} during the runs (shared machine: times scale with the load). Sizes: studies 1000 "
            "samples, H* estimators 1000 draws (H = 300 km, H* = 230 km), full_model.run 16 states.\n")
    table = "\n".join(lines)
    print(table + note)
    if args.only or args.modes != p.get_default("modes"):
        print("partial run (--only or --modes): benchmarks/results/compile.md and compile.json kept as they were")
        return
    out = root / "benchmarks" / "results" / "compile.md"
    out.write_text("# First-call (compile) times of the public entry points\n\n"
                   "`python benchmarks/bench_compile.py`: each entry point in fresh processes, cache off, cold (empty "
                   "folder) and warm (the folder the cold run filled).\n\n" + table + "\n" + note)
    print(f"wrote {out} and {write('compile', {'results': results})}")


if __name__ == "__main__":
    main()
