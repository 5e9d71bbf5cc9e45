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
2. Throughput on all ``--n`` states at the matched settings, each first call (compile + run) and
   second call (run) timed, in one process:
   - ``whole_batch``: one vmapped loop over the batch (`full_model.run` before it sorted);
   - ``blocks_256``: unsorted vmapped blocks of 256 (this benchmark's runner before);
   - ``sorted_1_device``: `full_model.run`'s blocks of `full_model.LANES` sorted by step count,
     on one device (one core);
   - ``run_all_devices``: `full_model.run` itself, split across the ``--devices`` host devices;
   - heyoka's thread-parallel ensemble (integrator construction, its LLVM compile, timed apart).
   The ratios to heyoka, and ``--study-n`` draws through ``separation_study(model="full")``
   (10 orbits, the default step) timed end to end.

The host devices are set before JAX starts (``XLA_FLAGS=--xla_force_host_platform_device_count``,
one per core by default): how a study uses several cores. Writes
benchmarks/results/bench_full_model.json (machine, load average, versions as `_common`).

    python benchmarks/bench_full_model.py [--n 1024] [--subset 64] [--devices 2] [--study-n 10000]
"""

import os
import sys


def _devices_flag(argv):
    # JAX reads XLA_FLAGS once, at its first use: the host devices must be set before the import.
    count = os.cpu_count() or 1
    for i, arg in enumerate(argv):
        if arg == "--devices" and i + 1 < len(argv):
            count = int(argv[i + 1])
        elif arg.startswith("--devices="):
            count = int(arg.split("=", 1)[1])
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()
    return count


_devices_flag(sys.argv[1:])

import argparse  # noqa: E402
import time  # noqa: E402

import _path  # noqa: E402, F401  (this checkout's nanosat_jax, not the installed one)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import nanosat_jax as nj  # noqa: E402
from nanosat_jax import full_model, sampling  # noqa: E402
from nanosat_jax.presets import samsat_qb50_like  # noqa: E402
import _heyoka  # noqa: E402
from _common import write  # noqa: E402

STEPS = (0.5, 0.4, 0.35, 0.25)
TOLERANCES = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
REFERENCE_TOL = 1e-15
CHECK_STEP = 0.05
NUDGE = 1e-8
"""Relative change of the initial rates that tells a chaotic trajectory: a regular one's α_max
moves by ~1e-8 rad, a chaotic one's by far more than the target error."""


def runners(sat, atm, H, step):
    """name → function of SeparationStates → (α_max, α_min, β̄, steps), each jit-compiled once.

    ``run_all_devices`` is the library (`full_model.run`); the others are the structures it is
    measured against (see the module docstring), on one device.
    """
    model = full_model.FullModel(step=step)
    rb = model.rigid_body(sat, H, atm)
    t1 = full_model.horizon(H, model.orbits)
    beta = full_model._beta_of_flow(sat, None)
    one = lambda y: full_model.integrate(rb, y, t1, beta, step)  # noqa: E731
    y0_of = lambda states: states.rigid_body_state(rb.orbital_rate)  # noqa: E731
    whole = jax.jit(lambda states: jax.vmap(one)(y0_of(states)))
    block = jax.jit(jax.vmap(one))

    def sorted_blocks(states):
        y0 = y0_of(states)
        n_steps = jax.vmap(lambda y: full_model._step_count(rb, y, t1, step))(y0)
        return full_model._sorted_blocks(one, n_steps, y0, full_model.LANES)

    def blocks_256(states):
        y0 = y0_of(states)
        n = y0[0].shape[0]
        pad = (-n) % 256
        y0 = tuple(jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]) for x in y0)
        outs = [block(tuple(x[i : i + 256] for x in y0)) for i in range(0, n + pad, 256)]
        return jax.tree.map(lambda *xs: jnp.concatenate(xs)[:n], *outs)

    library = jax.jit(lambda states: full_model.run(sat, states, H, atm, None, model)[0])
    fns = {"whole_batch": whole, "blocks_256": blocks_256, "sorted_1_device": jax.jit(sorted_blocks),
           "run_all_devices": library}

    def reduced(fn):
        def go(states):
            out = jax.block_until_ready(fn(states))
            return tuple(np.asarray(x) for x in (out.alpha_max, out.alpha_min, out.beta_bar, out.steps))
        return go

    return {name: reduced(fn) for name, fn in fns.items()}, rb, float(t1)


def subset(states, m):
    return jax.tree.map(lambda x: x[:m], states)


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
    check_runs, rb, t1 = runners(sat, atm, H, CHECK_STEP)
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
    check = check_runs["run_all_devices"](subset(states, args.subset))[0]
    nudged = (sub[0] * (1.0 + NUDGE),) + sub[1:]
    moved, _, _ = _heyoka.full_model_ensemble(ta_ref, nudged, t1)
    determined = (np.abs(check - ref) <= 1e-9) & (np.abs(moved - ref) <= 0.1 * args.target)
    res["determined_fraction"] = float(determined.mean())
    print(f"H {H / 1e3:g} km σ {sigma_deg}°/s: α_max determined (two engines within 1e-9 rad) for {determined.sum()}/{determined.size}")
    err = lambda a: np.abs(a - ref)[determined]  # noqa: E731

    runs = {"nanosat_jax": [], "heyoka": []}
    for step in STEPS:
        e = err(runners(sat, atm, H, step)[0]["run_all_devices"](subset(states, args.subset))[0])
        runs["nanosat_jax"].append({"step_rad": step, "p99_alpha_max_error_rad": float(np.percentile(e, 99)), "max_alpha_max_error_rad": float(e.max())})
    for tol in TOLERANCES:
        e = err(_heyoka.full_model_ensemble(_heyoka.full_model_integrator(rb, coeffs, t1, tol), sub, t1)[0])
        runs["heyoka"].append({"tol": tol, "p99_alpha_max_error_rad": float(np.percentile(e, 99)), "max_alpha_max_error_rad": float(e.max())})
    for name, rs in runs.items():
        for r in rs:
            print(f"  {name} {r}")
    pick_nj = matched(runs["nanosat_jax"], "step_rad", args.target) or min(runs["nanosat_jax"], key=lambda r: r["step_rad"])
    pick_hy = matched(runs["heyoka"], "tol", args.target) or min(runs["heyoka"], key=lambda r: r["tol"])

    fns, _, _ = runners(sat, atm, H, pick_nj["step_rad"])
    load0 = os.getloadavg()[0]
    timings, reference_out = {}, None
    for name, fn in fns.items():
        out, first = timed(fn, states)
        out, second = timed(fn, states)
        if name == "run_all_devices":
            reference_out = out
        timings[name] = {"first_call_s": first, "compile_s_estimate": first - second, "run_s": second,
                         "per_trajectory_ms": 1e3 * second / args.n}
        print(f"  {name}: first call {first:.1f} s, run {second:.2f} s (load {os.getloadavg()[0]:.1f})")
    steps = reference_out[3]
    ta, build = timed(_heyoka.full_model_integrator, rb, coeffs, t1, pick_hy["tol"])
    _, hy_time = timed(_heyoka.full_model_ensemble, ta, y0, t1)
    library = timings["run_all_devices"]["run_s"]
    res.update({
        "runs": runs,
        "nanosat_jax": {"step_rad": pick_nj["step_rad"], "lanes": full_model.LANES, "devices": len(jax.devices()),
                        "steps_mean": float(steps.mean()), "steps_max": int(steps.max()), **timings},
        "heyoka": {"tol": pick_hy["tol"], "integrator_build_s": build, "run_s": hy_time, "per_trajectory_ms": 1e3 * hy_time / args.n},
        "ratio_nanosat_jax_over_heyoka": library / hy_time,
        "ratio_over_heyoka": {name: t["run_s"] / hy_time for name, t in timings.items()},
        "speedup_over_whole_batch": {name: timings["whole_batch"]["run_s"] / t["run_s"] for name, t in timings.items()},
        "load_average_1min": [load0, os.getloadavg()[0]],
    })
    print(f"  heyoka tol {pick_hy['tol']:g}: build {build:.1f} s, run {hy_time:.2f} s → nanosat_jax ({len(jax.devices())} devices) "
          f"/ heyoka {library / hy_time:.2f} (load {os.getloadavg()[0]:.1f})")
    if args.study_n:
        res["study"] = study(sat, atm, H, smp, args.study_n)
    return res


def study(sat, atm, H, sampler, n):
    """``separation_study(model="full")`` on n draws (10 orbits, the default step), end to end."""
    go = lambda: nj.separation_study(sat, sampler, jax.random.PRNGKey(1), n=n, H=H, atmosphere=atm,  # noqa: E731
                                     model="full", progress=False)
    load0 = os.getloadavg()[0]
    first_result, first = timed(go)
    _, second = timed(go)
    out = {"n": n, "step_rad": full_model.DEFAULT_STEP, "devices": len(jax.devices()), "first_call_s": first,
           "run_s": second, "compile_s_estimate": first - second,
           "steps_mean": float(np.mean(first_result.samples["steps"])), "load_average_1min": [load0, os.getloadavg()[0]]}
    print(f"  separation_study(model='full'), {n} draws × 10 orbits: first call {first:.1f} s, then {second:.1f} s "
          f"(load {os.getloadavg()[0]:.1f})")
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=1024)
    p.add_argument("--subset", type=int, default=64)
    p.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices (set before JAX starts)")
    p.add_argument("--study-n", type=int, default=10_000, help="draws of the timed separation_study (0: skip)")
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
