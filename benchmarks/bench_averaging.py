"""Benchmark of the closed form (nanosat_jax.closed_form, descent.at_altitude): (α_max, β̄) for 10⁶ initial conditions, and descent tracking.

1. Separation: random initial states → ``Oscillation.from_initial_state`` → α_max and β̄ (eq. 6),
   against a scipy per-sample loop (numpy roots, scipy Carlson, Gauss–Legendre) on a subset; and
   the same outputs by ``closed_form.separation_outputs`` (blockwise ``lax.map``).
2. Descent: ``at_altitude`` inside a ``lax.scan`` over heights with continuation (as
   ``monte_carlo.descent_outputs`` does), compile time and run time.

``--baseline REV`` also times the ``nanosat_jax/averaging.py`` (the closed form before it became
the ``closed_form`` package; revisions up to 8258202) of git revision REV in the same
process on the same inputs (e.g. ``cecf2ed``, before the performance work). Also times the
closed form's stages alone (``stage_costs``) and records the load average. Writes
benchmarks/results/bench_averaging.json (machine and library versions included).
All cases run on CPU device 0 except ``separation_all_cores``: ``separation_outputs`` with a
mesh over one CPU device per core (``jax_num_cpu_devices``), the way to use every core.
Usage: python benchmarks/bench_averaging.py [--n 1000000] [--n-ref 2000] [--baseline REV]
"""

import argparse
import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import _path  # noqa: F401  (this checkout's nanosat_jax, not the installed one)
import jax

# One CPU device per core (before anything initializes the backend): the mesh of
# ``separation_all_cores`` runs them concurrently; the other cases run on device 0 as before.
jax.config.update("jax_num_cpu_devices", os.cpu_count())

import nanosat_jax  # noqa: E402, F401  (float64)
import jax.numpy as jnp
import numpy as np
from scipy.special import elliprd, elliprf

from nanosat_jax import closed_form, descent

# The current closed form in the shape of the single module the baseline revisions have.
CURRENT = types.SimpleNamespace(Oscillation=closed_form.Oscillation, separation_outputs=closed_form.separation_outputs,
                                SEPARATION_BLOCK=closed_form.SEPARATION_BLOCK, at_altitude=descent.at_altitude)

sys.path.insert(0, str(Path(__file__).parent))
from _common import write  # noqa: E402

COEFFS = np.array([2.0, 0.3, -0.5, 0.1, 0.05])  # a_σ0 … a_σ4, m²/kg


def draw(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.deg2rad(0.2)  # σ of the transverse rates, rad/s (article's Fig. 1 scale is 0.05–0.3 °/s)
    return (np.deg2rad(1.0) * np.ones(n), rng.normal(0, s, n), rng.normal(0, s, n),
            rng.normal(0, s / 3, n) * 0.5, -np.full(n, 1e-5) * rng.uniform(0.5, 2.0, n))


def load_baseline(rev):
    """The averaging module of git revision ``rev``, importable next to the current one."""
    root = Path(__file__).resolve().parents[1]

    def module(path, name, replace=()):
        src = subprocess.run(["git", "show", f"{rev}:nanosat_jax/{path}"], cwd=root, check=True,
                             capture_output=True, text=True).stdout
        for old, new in replace:
            src = src.replace(old, new)
        mod = types.ModuleType(f"nanosat_jax.{name}")
        mod.__package__ = "nanosat_jax"
        sys.modules[mod.__name__] = mod
        exec(compile(src, f"{rev}:nanosat_jax/{path}", "exec"), mod.__dict__)
        return mod

    # The elliptic module of the same revision (its private helpers are gone from today's).
    module("elliptic.py", "_elliptic_baseline")
    mod = module("averaging.py", "_averaging_baseline", [("from .elliptic import", "from ._elliptic_baseline import")])
    mod.at_altitude = lambda o, *a, **k: o.at_altitude(*a, **k)
    return mod


def separation_fn(mod):
    @jax.jit
    def batch(al, ad, wp, R, a):
        o = mod.Oscillation.from_initial_state(al, ad, wp, R, a)
        return o.alpha_max, o.mean_ballistic_coefficient(jnp.asarray(COEFFS))

    return batch


def separation_blocked_fn(mod):
    """``closed_form.separation_outputs`` (blockwise ``lax.map``); the composition where a revision lacks it."""
    if not hasattr(mod, "separation_outputs"):
        return separation_fn(mod)
    return jax.jit(lambda al, ad, wp, R, a: mod.separation_outputs(al, ad, wp, R, a, jnp.asarray(COEFFS)))


def separation_mesh_fn(mod, mesh):
    """``separation_outputs`` with its blocks shared by the devices of ``mesh``; None where the
    revision lacks the argument."""
    import inspect

    if "mesh" not in inspect.signature(getattr(mod, "separation_outputs", lambda: None)).parameters:
        return None
    return jax.jit(lambda al, ad, wp, R, a: mod.separation_outputs(al, ad, wp, R, a, jnp.asarray(COEFFS), mesh=mesh))


def descent_fn(mod, ratios, n_iter):
    """α_max at each a = a0·ratio (|a| grows 27× over the descent), continuation from the last."""

    @jax.jit
    def descent(al, ad, wp, R, a0):
        o0 = mod.Oscillation.from_initial_state(al, ad, wp, R, a0)
        J0 = o0.action()

        def step(prev, r):
            alpha = mod.at_altitude(o0, a0 * r, n_iter=n_iter, alpha_max_guess=prev, action=J0).alpha_max
            return alpha, alpha

        return jax.lax.scan(step, o0.alpha_max, ratios)[1]

    return descent


def timed(fn, args, repeats=5):
    """(compile s, best run s, output): compile by lower().compile(), then timed runs."""
    t = time.perf_counter()
    compiled = fn.lower(*args).compile()
    t_compile = time.perf_counter() - t
    out = jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t)
    return t_compile, min(runs), out


def stage_costs(x, block, repeats=5):
    """ns per sample of the closed form's stages, each alone in blocks of ``block`` by ``lax.map``
    (wall clock, best of ``repeats``, and process CPU time, which load on the machine inflates
    less): the roots (the oscillation's root differences from the initial states), K and E
    (``elliptic.k_e_series``), the m < ½ moment series, α_max from the roots, β̄ from all fields,
    and the whole. The parts overlap a little (each stage includes what it needs)."""
    from nanosat_jax import elliptic

    nb = x[0].shape[0] // block
    xb = [v[: nb * block].reshape(nb, block) for v in x]
    from nanosat_jax.closed_form import moments

    O = closed_form.Oscillation.from_initial_state
    o = jax.jit(lambda *v: O(*v))(*xb)
    coeffs = jnp.asarray(COEFFS)
    cases = {
        "all": (lambda *v: (lambda o: (o.alpha_max, o.mean_ballistic_coefficient(coeffs)))(O(*v)), xb),
        "roots": (lambda *v: (lambda o: (o.amp, o.v2, o.w1, o.w0))(O(*v)), xb),
        "alpha_max_from_state": (lambda *v: O(*v).alpha_max, xb),
        "k_e_series": (elliptic.k_e_series, (o.m1,)),
        "moments_small_m": (lambda m: moments._small_m(m, len(COEFFS) - 1, moments.CENTRED), (o.m,)),
        "beta_bar_from_fields": (lambda *f: closed_form.Oscillation(*f).mean_ballistic_coefficient(coeffs),
                                 tuple(jax.tree.leaves(o))),
    }
    comp = {k: jax.jit(lambda *a, f=f: jax.lax.map(lambda t: f(*t), a)).lower(*a).compile() for k, (f, a) in cases.items()}
    wall = {k: np.inf for k in cases}
    cpu = dict(wall)
    for _ in range(repeats):
        for k, (_, a) in cases.items():
            jax.block_until_ready(comp[k](*a))
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(comp[k](*a))
            wall[k] = min(wall[k], time.perf_counter() - t)
            cpu[k] = min(cpu[k], time.process_time() - c)
    n = nb * block
    return {k: dict(wall_ns=1e9 * wall[k] / n, cpu_ns=1e9 * cpu[k] / n) for k in cases}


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


def run(mod, x, xd, ratios, n_iter):
    t_c, t_run, out = timed(separation_fn(mod), x)
    b_c, b_run, out_blk = timed(separation_blocked_fn(mod), x)
    d_c, d_run, alpha = timed(descent_fn(mod, ratios, n_iter), xd, repeats=2)
    n, nd = x[0].shape[0], xd[0].shape[0]
    dev = lambda o: max(float(np.max(np.abs(np.asarray(u) - np.asarray(v)))) for u, v in zip(out, o))
    res = dict(separation=dict(n=n, compile_s=t_c, run_s=t_run, samples_per_s=n / t_run),
               separation_blocked=dict(n=n, compile_s=b_c, run_s=b_run, samples_per_s=n / b_run,
                                       max_abs_dev_from_separation=dev(out_blk)),
               descent=dict(n=nd, heights=int(ratios.shape[0]), n_iter=n_iter, compile_s=d_c, run_s=d_run,
                            sample_heights_per_s=nd * ratios.shape[0] / d_run))
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("samples",))
    fn = separation_mesh_fn(mod, mesh)
    if fn is not None:
        spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("samples"))
        xs = [jax.device_put(v, spec) for v in x] if x[0].shape[0] % mesh.devices.size == 0 else x
        m_c, m_run, out_m = timed(fn, xs)
        res["separation_all_cores"] = dict(n=n, devices=len(jax.devices()), compile_s=m_c, run_s=m_run,
                                           samples_per_s=n / m_run, max_abs_dev_from_separation=dev(out_m))
    return res, out, np.asarray(alpha)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=10**6)
    p.add_argument("--n-ref", type=int, default=2000)
    p.add_argument("--n-descent", type=int, default=2000)
    p.add_argument("--heights", type=int, default=76)
    p.add_argument("--n-iter", type=int, default=2)
    p.add_argument("--baseline", default=None, help="git revision (≤ 8258202) whose averaging.py to time as 'before'")
    args = p.parse_args()
    x = [jnp.asarray(v) for v in draw(args.n)]
    xd = [v[: args.n_descent] for v in x]
    ratios = jnp.asarray(np.geomspace(1.0, 27.0, args.heights))
    result, out, alpha = run(CURRENT, x, xd, ratios, args.n_iter)
    # converged reference of the descent (40 Newton steps from the eq. 8 guess at every height)
    o0 = closed_form.Oscillation.from_initial_state(*xd)
    conv = jax.jit(jax.vmap(lambda r: descent.at_altitude(o0, xd[4] * r, n_iter=40).alpha_max))(ratios)
    result["descent"]["max_abs_dev_from_converged_rad"] = float(np.max(np.abs(alpha - np.asarray(conv))))
    if args.baseline:
        before, out_b, alpha_b = run(load_baseline(args.baseline), x, xd, ratios, args.n_iter)
        before["descent"]["max_abs_dev_from_converged_rad"] = float(np.max(np.abs(alpha_b - np.asarray(conv))))
        before["separation"]["max_abs_dev_alpha_max_rad"] = float(np.max(np.abs(np.asarray(out_b[0]) - np.asarray(out[0]))))
        result["baseline"] = dict(revision=args.baseline, **before)
        result["speedup"] = dict(
            separation_run=before["separation"]["run_s"] / result["separation"]["run_s"],
            separation_blocked_run=before["separation"]["run_s"] / result["separation_blocked"]["run_s"],
            descent_run=before["descent"]["run_s"] / result["descent"]["run_s"],
            descent_compile=before["descent"]["compile_s"] / result["descent"]["compile_s"],
        )
    result["stages_ns_per_sample"] = dict(block=closed_form.SEPARATION_BLOCK,
                                          **stage_costs(x, closed_form.SEPARATION_BLOCK))
    result["load_average_1min"] = os.getloadavg()[0]
    sub = [np.asarray(v[: args.n_ref]) for v in x]
    t = time.perf_counter()
    ref = np.array([scipy_one(*s) for s in zip(*sub)])
    rate_ref = args.n_ref / (time.perf_counter() - t)
    result["separation"].update(
        scipy_samples_per_s=rate_ref, ratio_to_scipy=result["separation"]["samples_per_s"] / rate_ref,
        max_abs_dev_alpha_max_vs_scipy_rad=float(np.max(np.abs(np.asarray(out[0][: args.n_ref]) - ref[:, 0]))),
    )
    best = max(result[k]["samples_per_s"] for k in ("separation", "separation_blocked", "separation_all_cores") if k in result)
    result["goal"] = dict(samples_per_s=1e7, best_samples_per_s=best, met=best >= 1e7,
                          ratio_to_scipy=best / rate_ref, cpu_count=os.cpu_count())
    path = write("bench_averaging", result)
    print(json.dumps(result, indent=2))
    print(f"written to {path}")


if __name__ == "__main__":
    main()
