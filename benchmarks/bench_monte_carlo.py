"""Benchmark: Monte Carlo studies by the closed-form core vs brute-force integration.

1. separation: samples/s for 10⁶ separations (α_max and β̄), compile excluded (a warm-up run of
   the same size compiles every block shape first);
2. descent: wall time of 10⁴ samples 380 → 330 km on a 2 km grid (after compile);
3. the same descent by direct integration of eqs. (1)+(2) for a subset, extrapolated to 10⁴
   samples, with two engines at several tolerances: this project's diffrax integrator (vmapped)
   and heyoka's thread-parallel ensemble of Taylor integrators (`_heyoka.py`, the same model;
   skipped if heyoka does not import: ``pip install heyoka``). "Matched accuracy": α_max(H) at
   the end, measured at the highest peak of α within the last three periods (parabola through the
   sampled maximum), is compared with the tightest diffrax run (the reference) *at the same
   height*: a run whose H drifted by δH is compared with α_ref + (dα_max/dH) δH (slope from the
   averaged path), since the question is α_max as a function of H, and at equal times the runs
   differ in H by up to ~0.5 m, which moves α_max by as much as the errors compared here. The averaged path differs from the
   reference by the adiabatic theory's own error; the ratio is taken against the loosest
   tolerance whose own error, and that of every tighter one, is no larger — the cheapest
   brute-force run as accurate as the averaged one. heyoka's tightest run checks the reference
   itself (two engines, one model). heyoka runs one thread per sample (both cores), diffrax's
   vmapped solve one XLA computation.
4. study vs core: `separation_study` (all outputs kept, and ``keep=()``) against
   ``jax.jit(closed_form.separation_outputs)`` (α_max, β̄, blockwise) on the same draws (the
   study's own blocks, sampled beforehand: the core's time excludes sampling), in one process,
   compile excluded; issue #15 asks for ≥ 0.5×. ``--ratio-only`` runs this part alone.
5. ``--descent-only``: `descent_study` of ``--descent`` samples 380 → 230 km on the 2 km grid (issue
   #15's case: ≤ 2 s after compilation for 10⁴), first and second call, alone, on the devices JAX
   has (``XLA_FLAGS=--xla_force_host_platform_device_count=2``: one per core, each running its
   share of every block; the JSON's name then says so), and against its core:
   ``equinox.filter_jit(monte_carlo.descent_outputs)`` on the study's own draws and grid, on one
   device (interleaved, best of three; the same-machine ratio issue #15 asks ≥ 0.5× of, meaningful
   with one device: with several the study has them all and the core one).
Writes benchmarks/results/bench_monte_carlo.json (``--ratio-only``: bench_study_vs_core.json,
``--descent-only``: bench_descent_study.json).

    python benchmarks/bench_monte_carlo.py [--separation 1000000] [--descent 10000] [--subset 4] [--ratio-only | --descent-only]
"""

import argparse
import itertools
import os
import time

import _path  # noqa: F401  (this checkout's nanosat_jax, not the installed one)
import jax
import jax.numpy as jnp
import numpy as np

import nanosat_jax as nj
from nanosat_jax import integrate, monte_carlo, motion, sampling
from nanosat_jax.presets import samsat_qb50_like
import _heyoka
from _common import write

H0, H1, DH = 380e3, 330e3, 2e3
TOLERANCES = {"diffrax": (1e-6, 1e-7, 1e-8, 1e-9), "heyoka": (1e-9, 1e-10, 1e-11, 1e-12, 1e-13, 1e-14)}
REFERENCE_RTOL = 1e-11


def timed(fn):
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - start


def peak(alpha, H):
    """α at the sampled maximum of |α| per row, refined by a parabola through it and its
    neighbours (the sampled peak alone is low by ~α (π Δt/T)² ~ 1e-5 α, more than the
    integration errors compared here), and H there."""
    alpha = np.abs(alpha)
    i = np.arange(alpha.shape[0])
    k = np.clip(np.argmax(alpha, axis=1), 1, alpha.shape[1] - 2)
    ym, y0, yp = alpha[i, k - 1], alpha[i, k], alpha[i, k + 1]
    delta = 0.5 * (ym - yp) / (ym - 2.0 * y0 + yp)
    return y0 - 0.25 * (ym - yp) * delta, H[i, k]


def motion_constants(sat, states):
    """R, G (rad/s) and α̇0 (rad/s) of the separation states: the initial conditions of (1)+(2)."""
    alpha_dot0, omega_perp0 = motion.initial_rates(states.omega, states.phi0)
    R = sat.Jx * states.omega[:, 0] / sat.Jn
    return R, R * jnp.cos(states.alpha0) + omega_perp0 * jnp.sin(states.alpha0), alpha_dot0


def brute_force(sat, atm, states, ts, rtol):
    """diffrax: α_max over the sampled window ``ts`` (rad), the height there (m), the wall time (s)."""
    R, G, alpha_dot0 = motion_constants(sat, states)
    run = lambda: integrate.simulate_descent(sat, atm, R, G, states.alpha0, alpha_dot0, H0, float(ts[-1]), save=integrate.SaveSeries(ts),
                                             rtol=rtol, atol=rtol * 1e-2, max_steps=50_000_000)  # fmt: skip
    timed(run)  # compile
    y, t = timed(run)
    return (*peak(np.asarray(y[0]), np.asarray(y[2])), t)


def brute_force_heyoka(sat, states, ts, tol, H_low):
    """heyoka's ensemble: as `brute_force`; the LLVM compile (integrator construction) excluded."""
    R, G, alpha_dot0 = motion_constants(sat, states)
    ta = _heyoka.descent_integrator(sat, H_low, H0, tol)
    grid = np.concatenate([[0.0], np.asarray(ts)])
    start = time.perf_counter()
    alpha, H = _heyoka.ensemble_grid(ta, R, G, states.alpha0, alpha_dot0, H0, grid)
    t = time.perf_counter() - start
    return (*peak(alpha[:, 1:], H[:, 1:]), t)


def study_vs_core(sat, smp, key, n, H=380e3):
    """Samples/s of separation_study (keep all, keep nothing) and of the jitted core on the same draws."""
    import math

    from nanosat_jax import closed_form
    from nanosat_jax.orbit import orbital_rate

    atm = nj.USSA76()
    parts = [monte_carlo.sample_block(smp, key, b, min(monte_carlo.BLOCK, n - b * monte_carlo.BLOCK))
             for b in range(math.ceil(n / monte_carlo.BLOCK))]
    states = jax.tree.map(lambda *x: jnp.concatenate(x), *parts)
    omega = states.relative_rates(orbital_rate(H))
    alpha_dot0, omega_perp0 = motion.initial_rates(omega, states.phi0)
    R = sat.Jx * omega[:, 0] / sat.Jn
    a = jnp.broadcast_to(sat.restoring_coefficient(H, atm), R.shape)
    core = jax.jit(closed_form.separation_outputs)
    inputs = jax.block_until_ready((states.alpha0, alpha_dot0, omega_perp0, R, a, sat.ballistic_coeffs))
    runs = {
        "core": lambda: core(*inputs),
        "study": lambda: monte_carlo.separation_study(sat, smp, key, n, H=H, atmosphere=atm, progress=False).summary,
        "study_keep_none": lambda: monte_carlo.separation_study(sat, smp, key, n, H=H, atmosphere=atm, progress=False, keep=()).summary,
    }
    out = {}
    for name, run in runs.items():
        timed(run)  # compile
    for _ in range(3):  # interleaved repeats, best of three: the machine is shared
        for name, run in runs.items():
            _, t = timed(run)
            out[name] = min(out.get(name, np.inf), t)
    study = monte_carlo.separation_study(sat, smp, key, n, H=H, atmosphere=atm, progress=False)
    core_alpha = np.asarray(core(*inputs)[0])
    result = {"samples": n, "seconds": out, "samples_per_s": {k: n / t for k, t in out.items()},
              "ratio_study_to_core": out["core"] / out["study"], "ratio_study_keep_none_to_core": out["core"] / out["study_keep_none"],
              "max_abs_alpha_max_difference_rad": float(np.max(np.abs(core_alpha - study.samples["alpha_max"]))),
              "load_average": os.getloadavg()}
    print(f"study vs core ({n} samples, load {result['load_average'][0]:.1f}): core {n / out['core']:,.0f}/s, study "
          f"{n / out['study']:,.0f}/s ({result['ratio_study_to_core']:.2f}×), keep=() {n / out['study_keep_none']:,.0f}/s "
          f"({result['ratio_study_keep_none_to_core']:.2f}×); α_max differs from the core's by ≤ "
          f"{result['max_abs_alpha_max_difference_rad']:.1e} rad")
    return result


def descent_vs_core(sat, smp, key, n, heights):
    """Seconds of descent_study and of the jitted core (`descent_outputs`) on the same draws and grid."""
    import equinox as eqx

    atm = nj.USSA76()
    if n > monte_carlo.BLOCK:
        raise ValueError(f"--descent {n}: the core comparison takes one block (≤ {monte_carlo.BLOCK})")
    states = jax.block_until_ready(monte_carlo.sample_block(smp, key, 0, n))
    grid = jnp.asarray(heights)
    core = eqx.filter_jit(monte_carlo.descent_outputs)
    kw = dict(H0=heights[0], H_end=heights[-1], dH=DH, report_heights=(heights[0], heights[-1]), progress=False)
    runs = {"core": lambda: jax.block_until_ready(core(sat, states, grid, atm)["alpha_max"]),
            "study": lambda: monte_carlo.descent_study(sat, smp, key, n, **kw).samples["alpha_max"]}
    for run in runs.values():
        timed(run)  # compile
    out = {}
    for _ in range(3):  # interleaved repeats, best of three: the machine is shared
        for name, run in runs.items():
            _, t = timed(run)
            out[name] = min(out.get(name, np.inf), t)
    difference = float(np.max(np.abs(np.asarray(runs["core"]()) - runs["study"]())))
    return {"seconds": out, "ratio_study_to_core": out["core"] / out["study"], "study_devices": jax.device_count(),
            "core_devices": 1, "max_abs_alpha_max_difference_rad": difference}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--separation", type=int, default=1_000_000)
    p.add_argument("--ratio-only", action="store_true", help="only the study-vs-core throughput (part 4)")
    p.add_argument("--descent-only", action="store_true", help="only descent_study 380 → 230 km (part 5)")
    p.add_argument("--descent", type=int, default=10_000)
    p.add_argument("--subset", type=int, default=4)
    args = p.parse_args()
    sat, atm = samsat_qb50_like(), nj.USSA76()
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    key = jax.random.PRNGKey(0)
    result = {}
    if args.ratio_only:
        print(f"wrote {write('bench_study_vs_core', {'study_vs_core': study_vs_core(sat, smp, key, args.separation)})}")
        return
    if args.descent_only:
        kw = dict(H0=H0, H_end=230e3, dH=DH, report_heights=(H0, 230e3), progress=False)
        desc = lambda: monte_carlo.descent_study(sat, smp, key, args.descent, **kw).samples["lifetime"]  # noqa: E731
        _, t_first = timed(desc)
        _, t = timed(desc)
        vs = descent_vs_core(sat, smp, key, args.descent, H0 - DH * np.arange(round((H0 - 230e3) / DH) + 1))
        out = {"samples": args.descent, "H0_m": H0, "H_end_m": 230e3, "dH_m": DH, "seconds": t, "first_call_seconds": t_first,
               "devices": jax.device_count(), "load_average": os.getloadavg(), "goal_seconds": 2.0, "vs_core": vs}
        print(f"descent_study {H0 / 1e3:g} → 230 km, {args.descent} samples on {jax.device_count()} device(s): {t:.2f} s "
              f"after compilation, first call {t_first:.1f} s (load {out['load_average'][0]:.1f}); against the jitted "
              f"core on one device {vs['ratio_study_to_core']:.2f}× its throughput (study {vs['seconds']['study']:.2f} s, "
              f"core {vs['seconds']['core']:.2f} s, best of three; α_max within {vs['max_abs_alpha_max_difference_rad']:.1e} rad)")
        name = "bench_descent_study" + ("" if jax.device_count() == 1 else f"_{jax.device_count()}_devices")
        print(f"wrote {write(name, {'descent_study': out})}")
        return
    result["study_vs_core"] = study_vs_core(sat, smp, key, args.separation)

    sep = lambda: monte_carlo.separation_study(sat, smp, key, args.separation, progress=False).samples["beta_bar"]  # noqa: E731
    timed(sep)  # compiles every block shape of this n
    _, t = timed(sep)
    result["separation"] = {"samples": args.separation, "seconds": t, "samples_per_s": args.separation / t}
    print(f"separation: {args.separation} samples in {t:.2f} s ({args.separation / t:,.0f}/s)")

    kw = dict(H0=H0, H_end=H1, dH=DH, report_heights=(H0, H1), progress=False)
    desc = lambda: monte_carlo.descent_study(sat, smp, key, args.descent, **kw).samples["lifetime"]  # noqa: E731
    _, t_first = timed(desc)
    _, t = timed(desc)
    result["descent"] = {"samples": args.descent, "seconds": t, "first_call_seconds": t_first, "grid_points": round((H0 - H1) / DH) + 1}
    print(f"descent {H0 / 1e3:g} → {H1 / 1e3:g} km: {args.descent} samples in {t:.2f} s (first call, with compile, {t_first:.1f} s)")

    m = args.subset
    states = monte_carlo.sample_block(smp, key, 1, m)  # a block of its own: independent of the study
    heights = jnp.asarray(H0 - DH * np.arange(result["descent"]["grid_points"]))
    avg = monte_carlo.descent_outputs(sat, states, heights, atm)
    osc_end = monte_carlo.oscillation_at_separation(sat, states, H1, atm)
    # Stop when the fastest sample reaches H1: every sample then ends within the averaged grid.
    t1 = float(np.min(avg["time"][:, -1]))
    window = 3.0 * float(np.max(np.where(np.isfinite(osc_end.period), osc_end.period, 0.0)))
    ts = jnp.linspace(t1 - window, t1, 4001)
    ref, H_ref, t_ref = brute_force(sat, atm, states, ts, REFERENCE_RTOL)
    grid_h, grid_alpha = -np.asarray(heights), np.asarray(avg["alpha_max"])
    averaged = np.array([np.interp(-h, grid_h, grid_alpha[i]) for i, h in enumerate(H_ref)])
    slope = np.array([np.interp(-h, grid_h, np.gradient(grid_alpha[i], np.asarray(heights))) for i, h in enumerate(H_ref)])
    avg_err = float(np.max(np.abs(averaged - ref)))
    error = lambda alpha, H: float(np.max(np.abs(alpha - ref - slope * (H - H_ref))))  # noqa: E731
    print(f"averaged path vs reference (diffrax rtol {REFERENCE_RTOL:g}): {avg_err:.2e} rad")
    H_low = float(np.min(H_ref)) - 5e3
    engines = {"diffrax": lambda tol: brute_force(sat, atm, states, ts, tol)}
    if _heyoka.available():
        engines["heyoka"] = lambda tol: brute_force_heyoka(sat, states, ts, tol, H_low)
    else:
        print("heyoka is not installed: its ensemble is skipped (pip install heyoka)")
    result["brute_force"] = {"subset": m, "simulated_time_s": t1, "reference_rtol": REFERENCE_RTOL,
                             "reference_seconds_subset": t_ref, "averaged_max_abs_alpha_max_error_rad": avg_err}
    for name, run in engines.items():
        runs = []
        for tol in TOLERANCES[name]:
            alpha, H, t = run(tol)
            runs.append({"tol": tol, "seconds_subset": t, "max_abs_alpha_max_error_rad": error(alpha, H)})
            print(f"{name} tol {tol:g}: {t:.1f} s for {m} samples, α_max(H) error {runs[-1]['max_abs_alpha_max_error_rad']:.2e} rad")
        # Errors at loose tolerances are not monotone (cancellations): a tolerance counts as
        # matched only if every tighter one is matched too.
        matched = list(itertools.takewhile(lambda r: r["max_abs_alpha_max_error_rad"] <= avg_err,
                                           sorted(runs, key=lambda r: r["tol"])))
        pick = matched[-1] if matched else min(runs, key=lambda r: r["tol"])
        brute = pick["seconds_subset"] * args.descent / m
        ratio = brute / result["descent"]["seconds"]
        result["brute_force"][name] = {"runs": runs, "matched_tol": pick["tol"], "matched": bool(matched),
                                       "extrapolated_seconds": brute, "speedup_descent_at_matched_accuracy": ratio}
        print(f"{name}: {'as accurate as the averaged path' if matched else 'never as accurate; tightest'} at tol "
              f"{pick['tol']:g}: {brute:,.0f} s extrapolated to {args.descent} → ratio {ratio:,.0f}×")
    print(f"wrote {write('bench_monte_carlo', result)}")


if __name__ == "__main__":
    main()
