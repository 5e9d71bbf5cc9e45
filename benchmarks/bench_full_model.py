"""Benchmark: the full model (`full_model`) for a batch of separation states vs heyoka's ensemble.

For each altitude and rate σ: ``--n`` separation states of `presets.samsat_qb50_like()` (the
article's normal rates, ψ0 uniform), 10 orbits with the orbit's rotation and gravity gradient.

1. Accuracy on a subsample (``--subset``): α_max of nanosat_jax at several steps and of heyoka at
   several tolerances against a tight reference, heyoka at tol 1e-15. Near the separatrix the
   motion is chaotic over 10 orbits (rounding alone moves α_max), so errors are taken on the
   trajectories whose α_max is determined: where the reference and nanosat_jax at step 0.05, two
   engines, agree to 1e-9 rad and the reference moves by less than a tenth of the target when the
   initial rates change by 1e-8 relative (the fraction is reported). The matched step (tolerance) is the
   coarsest whose 99th-percentile α_max error is ≤ ``--target`` rad, and so is every finer one.
2. Throughput on all ``--n`` states at the matched settings: nanosat_jax in jit-compiled vmapped
   blocks of ``--block`` states (first call = compile + run, second call = run), heyoka's
   thread-parallel ensemble (integrator construction, its LLVM compile, timed apart).

Writes benchmarks/results/bench_full_model.json (machine, load average, versions as `_common`).

    python benchmarks/bench_full_model.py [--n 10000] [--subset 64] [--block 256]
"""

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import nanosat_jax as nj
from nanosat_jax import full_model, sampling
from nanosat_jax.presets import samsat_qb50_like
import _heyoka
from _common import write

STEPS = (0.5, 0.4, 0.35, 0.25)
TOLERANCES = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
REFERENCE_TOL = 1e-15
CHECK_STEP = 0.05
NUDGE = 1e-8
"""Relative change of the initial rates that tells a chaotic trajectory: a regular one's α_max
moves by ~1e-8 rad, a chaotic one's by far more than the target error."""


def nanosat_runner(sat, atm, H, step, block):
    """A function of SeparationStates → (α_max, α_min, β̄, steps), by jit-compiled blocks."""
    model = full_model.FullModel(step=step)
    rb = model.rigid_body(sat, H, atm)
    t1 = full_model.horizon(H, model.orbits)
    beta = full_model._beta_of_flow(sat, None)
    one = jax.jit(jax.vmap(lambda y: full_model.integrate(rb, y, t1, beta, step)))

    def run(y0):
        n = y0[0].shape[0]
        pad = (-n) % block
        y0 = tuple(jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]) for x in y0)
        outs = [one(tuple(x[i : i + block] for x in y0)) for i in range(0, n + pad, block)]
        out = jax.block_until_ready(jax.tree.map(lambda *xs: jnp.concatenate(xs)[:n], *outs))
        return np.asarray(out.alpha_max), np.asarray(out.alpha_min), np.asarray(out.beta_bar), np.asarray(out.steps)

    return run, rb, float(t1)


def timed(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - start


def matched(runs, key, target):
    """The coarsest setting whose error, and that of every finer one, is ≤ target (None if none)."""
    pick = None
    for r in sorted(runs, key=lambda r: r[key]):  # finest first
        if r["p99_alpha_max_error_rad"] > target:
            break
        pick = r
    return pick


def case(sat, atm, H, sigma_deg, args):
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(sigma_deg)))
    states = smp.sample(jax.random.PRNGKey(0), args.n)
    run_check, rb, t1 = nanosat_runner(sat, atm, H, CHECK_STEP, args.block)
    y0 = states.rigid_body_state(rb.orbital_rate)
    sub = tuple(x[: args.subset] for x in y0)
    res = {"H_m": H, "sigma_deg_s": sigma_deg, "n": args.n, "orbits": 10.0, "horizon_s": t1, "subset": args.subset}
    have_heyoka = _heyoka.available()
    coeffs = np.asarray(sat.ballistic_coeffs)
    if not have_heyoka:
        print("heyoka is not installed: its ensemble and the reference are skipped (pip install heyoka)")
        return res
    ta_ref = _heyoka.full_model_integrator(rb, coeffs, t1, REFERENCE_TOL)
    ref, _, _ = _heyoka.full_model_ensemble(ta_ref, sub, t1)
    check = run_check(sub)[0]
    nudged = (sub[0] * (1.0 + NUDGE),) + sub[1:]
    moved, _, _ = _heyoka.full_model_ensemble(ta_ref, nudged, t1)
    determined = (np.abs(check - ref) <= 1e-9) & (np.abs(moved - ref) <= 0.1 * args.target)
    res["determined_fraction"] = float(determined.mean())
    print(f"H {H / 1e3:g} km σ {sigma_deg}°/s: α_max determined (two engines within 1e-9 rad) for {determined.sum()}/{determined.size}")
    err = lambda a: np.abs(a - ref)[determined]  # noqa: E731

    runs = {"nanosat_jax": [], "heyoka": []}
    for step in STEPS:
        run, _, _ = nanosat_runner(sat, atm, H, step, args.block)
        e = err(run(sub)[0])
        runs["nanosat_jax"].append({"step_rad": step, "p99_alpha_max_error_rad": float(np.percentile(e, 99)), "max_alpha_max_error_rad": float(e.max())})
    for tol in TOLERANCES:
        e = err(_heyoka.full_model_ensemble(_heyoka.full_model_integrator(rb, coeffs, t1, tol), sub, t1)[0])
        runs["heyoka"].append({"tol": tol, "p99_alpha_max_error_rad": float(np.percentile(e, 99)), "max_alpha_max_error_rad": float(e.max())})
    for name, rs in runs.items():
        for r in rs:
            print(f"  {name} {r}")
    pick_nj = matched(runs["nanosat_jax"], "step_rad", args.target) or min(runs["nanosat_jax"], key=lambda r: r["step_rad"])
    pick_hy = matched(runs["heyoka"], "tol", args.target) or min(runs["heyoka"], key=lambda r: r["tol"])

    run, _, _ = nanosat_runner(sat, atm, H, pick_nj["step_rad"], args.block)
    load0 = os.getloadavg()[0]
    (_, _, _, steps), first = timed(run, y0)
    _, second = timed(run, y0)
    ta, build = timed(_heyoka.full_model_integrator, rb, coeffs, t1, pick_hy["tol"])
    _, hy_time = timed(_heyoka.full_model_ensemble, ta, y0, t1)
    res.update({
        "runs": runs,
        "nanosat_jax": {"step_rad": pick_nj["step_rad"], "first_call_s": first, "compile_s_estimate": first - second,
                        "run_s": second, "per_trajectory_ms": 1e3 * second / args.n,
                        "steps_mean": float(steps.mean()), "steps_max": int(steps.max()), "block": args.block},
        "heyoka": {"tol": pick_hy["tol"], "integrator_build_s": build, "run_s": hy_time, "per_trajectory_ms": 1e3 * hy_time / args.n},
        "ratio_nanosat_jax_over_heyoka": second / hy_time,
        "load_average_1min": [load0, os.getloadavg()[0]],
    })
    print(f"  nanosat_jax step {pick_nj['step_rad']}: first call {first:.1f} s, run {second:.2f} s; heyoka tol {pick_hy['tol']:g}: "
          f"build {build:.1f} s, run {hy_time:.2f} s → ratio {second / hy_time:.2f} (load {load0:.1f})")
    return res


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=10_000)
    p.add_argument("--subset", type=int, default=64)
    p.add_argument("--block", type=int, default=256)
    p.add_argument("--target", type=float, default=1e-6, help="99th-percentile α_max error to match, rad")
    p.add_argument("--heights", type=float, nargs="+", default=[380e3, 320e3])
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.05, 0.2], help="°/s")
    args = p.parse_args()
    sat, atm = samsat_qb50_like(), nj.USSA76()
    result = {"args": vars(args), "load_average_start": list(os.getloadavg()), "cases": []}
    for H in args.heights:
        for sigma in args.sigmas:
            result["cases"].append(case(sat, atm, H, sigma, args))
    print(f"wrote {write('bench_full_model', result)}")


if __name__ == "__main__":
    main()
