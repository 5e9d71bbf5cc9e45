"""Command line ``nanosat-jax``.

- ``demo``: direct integration of eq. (1) for separations of the preset (the main job);
- ``separation``, ``descent``, ``figures``: the Monte Carlo studies driven by a TOML
  config (`nanosat_jax.config`; embedded defaults without ``--config``), by the closed form or, with
  ``--model full --orbits N``, the full model (`full_model`);
- ``validity``: the closed form against the full model over altitudes and rate dispersions
  (`validity.validity_map`): where the article's model holds. Each writes
  ``samples.npz``, PNG figures and then ``summary.json`` (statistics + provenance: config,
  versions, git commit, models; written last, it marks a complete result) into ``--out``, each
  file atomically. It refuses to overwrite a result, or any file it did not write, without
  ``--force``, and resumes an interrupted run from the block checkpoints in
  ``--out/checkpoints`` to the identical result.

Every input is checked before anything is computed; a user error prints one line ``error: ...``
and exits with status 2 (``--debug`` shows the traceback). ``--quiet`` hides the progress bars.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 1

DEMO_UNITS = {"alpha_max_deg": "deg", "omega": "rad/s", "phi0": "rad", "alpha0": "rad"}
"""Units of the arrays of the demo's samples.npz."""


def _output(args, names):
    from ._io import OutputFolder

    return OutputFolder(args.out, names, args.force)


def _check_demo_args(args):
    from . import _checks, config as cfg
    from .atmosphere import USSA76

    _checks.check_count("--samples", args.samples, 1, None if args.allow_huge else cfg.MAX_N)
    _checks.check_count("--chunk", args.chunk, 1)
    _checks.check_count("--periods", args.periods, 1, 10_000)
    _checks.check_count("--seed", args.seed, 0, 2**32 - 1)
    _checks.check_real("--sigma-deg", args.sigma_deg, 0.0, 360.0, lo_open=True, unit="deg/s")
    _checks.check_real("--alpha0-deg", args.alpha0_deg, 0.0, 180.0, hi_open=True, unit="deg")
    atm = USSA76()
    _checks.check_real("--altitude-km", args.altitude_km, atm.h_min / 1e3, atm.h_max / 1e3, unit="km (the USSA76 range)")


def demo(args) -> int:
    """Separation of a SamSat-QB50-like CubeSat: direct integration of eq. (1) for N samples."""
    _check_demo_args(args)
    out = _output(args, ["demo.png", "summary.json", "samples.npz"])
    import jax
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm.auto import tqdm

    from . import _checks, integrate, motion, provenance
    from .atmosphere import USSA76
    from .presets import samsat_qb50_like

    _checks.require_x64("nanosat-jax demo")
    satellite, atmosphere = samsat_qb50_like(), USSA76()
    sigma = np.deg2rad(args.sigma_deg)
    key = jax.random.PRNGKey(args.seed)
    k_omega, k_phi = jax.random.split(key)
    # The article's sampler: normal rate components, σ_x = σ/3, α0 = 1°, φ0 uniform.
    omega = sigma * jax.random.normal(k_omega, (args.samples, 3)) * jnp.array([1 / 3, 1.0, 1.0])
    phi0 = jax.random.uniform(k_phi, (args.samples,), maxval=2 * np.pi)
    alpha0 = jnp.full((args.samples,), np.deg2rad(args.alpha0_deg))
    a = float(satellite.restoring_coefficient(args.altitude_km * 1e3, atmosphere))
    t1 = args.periods * 2 * np.pi / np.sqrt(-a)
    save = integrate.SaveExtremes(num=256 * args.periods)

    start = time.perf_counter()
    alpha_max = []
    with tqdm(total=args.samples, unit="sample", disable=args.quiet, file=sys.stderr, desc="integrating") as bar:
        for lo in range(0, args.samples, args.chunk):
            sl = slice(lo, lo + args.chunk)
            res = integrate.simulate_separation(
                satellite, omega[sl], alpha0[sl], phi0[sl], args.altitude_km * 1e3, t1, atmosphere, save, rtol=1e-8, atol=1e-10
            )
            alpha_max.append(np.asarray(res.alpha_max))
            bar.update(alpha_max[-1].size)
    alpha_max = np.rad2deg(np.concatenate(alpha_max))
    elapsed = time.perf_counter() - start
    if np.isnan(alpha_max).any():
        raise ValueError(f"the integration gave NaN α_max for {int(np.isnan(alpha_max).sum())} samples: inputs outside the model's domain")

    # One trajectory in time, for the figure.
    ts = jnp.linspace(0.0, t1, 2000)
    R, G, _, _ = motion.motion_constants(omega[0], alpha0[0], phi0[0], satellite, args.altitude_km * 1e3, atmosphere)
    alpha_dot0, _ = motion.initial_rates(omega[0], phi0[0])
    trace = integrate.simulate_angle_of_attack(R, G, a, alpha0[0], alpha_dot0, t1, integrate.SaveSeries(ts))

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot(np.asarray(ts) / 3600, np.rad2deg(np.abs(np.asarray(trace[0]))))
    ax1.set(xlabel="time, h", ylabel="angle of attack α, deg", title="one separation, eq. (1)")
    x = np.sort(alpha_max)
    ax2.step(x, np.arange(1, x.size + 1) / x.size, where="post")
    ax2.set(xlabel="α_max, deg", ylabel="P(α_max ≤ α)", title=f"{args.samples} samples, σ = {args.sigma_deg}°/s")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()

    summary = {
        "alpha_max_deg": {
            "mean": float(alpha_max.mean()),
            "std": float(alpha_max.std()),
            "p50": float(np.percentile(alpha_max, 50)),
            "p90": float(np.percentile(alpha_max, 90)),
            "p99": float(np.percentile(alpha_max, 99)),
            "fraction_above_90": float(np.mean(alpha_max > 90.0)),
        },
        "a_per_s2": a,
        "integrated_time_s": t1,
        "wall_time_s": elapsed,
        "units": DEMO_UNITS,
        "provenance": provenance.record(
            command="demo",
            samples=args.samples,
            seed=args.seed,
            sigma_deg_per_s=args.sigma_deg,
            sigma_x_deg_per_s=args.sigma_deg / 3,
            alpha0_deg=args.alpha0_deg,
            altitude_km=args.altitude_km,
            periods=args.periods,
            satellite=satellite.describe(),
            atmosphere=atmosphere.describe(),
            integrator="diffrax Dopri8, PID rtol=1e-8 atol=1e-10, SaveExtremes",
        ),
    }
    samples = {"alpha_max_deg": alpha_max, "omega": np.asarray(omega), "phi0": np.asarray(phi0), "alpha0": np.asarray(alpha0)}
    _write(out, summary, samples, {"demo": fig}, DEMO_UNITS, announce=False)
    s = summary["alpha_max_deg"]
    print(
        f"SamSat-QB50-like at {args.altitude_km:g} km, σ = {args.sigma_deg}°/s, {args.samples} samples in {elapsed:.1f} s:\n"
        f"  α_max mean {s['mean']:.1f}°, median {s['p50']:.1f}°, 90% {s['p90']:.1f}°, 99% {s['p99']:.1f}°; "
        f"{100 * s['fraction_above_90']:.1f}% above 90°\n"
        f"  wrote {out.path / 'demo.png'}, {out.path / 'summary.json'}, {out.path / 'samples.npz'}"
    )
    return 0


_FIGURES = {
    "separation": ("alpha_max", "beta_bar"),
    "descent": ("beta_by_height", "lifetime"),
    "figures": ("figure1", "figure2", "figure3", "lifetime"),
}


def _study_setup(args, tag):
    """Config, models and output folder of one study, all validated before anything is computed."""
    from . import config as cfg

    config = cfg.load(args.config, allow_huge=args.allow_huge)
    models = _models(config)  # builds (and so validates) satellite, atmosphere, samplers, space weather
    names = ["summary.json", "samples.npz", *(f"{n}.png" for n in _FIGURES[tag])]
    out = _output(args, names)
    return config, models, out, out.path / "checkpoints" / tag


def _run_study(args, study):
    """``study()``, discarding (with --force) a checkpoint folder that another study's blocks fill."""
    from ._io import CheckpointMismatch, CheckpointStore

    try:
        return study()
    except CheckpointMismatch as e:
        if not args.force:
            raise
        print(f"--force: discarding the checkpoints of another study in {e.path}", file=sys.stderr)
        CheckpointStore(e.path, {}, discard=True).clear()
        return study()


def _write(out, summary: dict, samples: dict, figures: dict, units: dict, announce: bool = True) -> None:
    # samples and figures first; summary.json last: its presence marks a complete result.
    out.savez("samples.npz", {**samples, "units": np.asarray(json.dumps(units))})
    for name, fig in figures.items():
        out.savefig(f"{name}.png", fig)
    out.write_json("summary.json", summary)
    if announce:
        p = out.path
        print(f"wrote {p / 'samples.npz'}, {', '.join(f'{n}.png' for n in figures)} and {p / 'summary.json'}")


def _models(config):
    import jax

    from . import config as cfg

    sat, beta_exact = cfg.satellite(config)
    beta_fn = beta_exact if config["study"]["beta"] == "exact" else None
    atm = cfg.atmosphere(config)
    cfg.sampler(config)
    for sigma in config["figures"]["sigmas_deg_s"]:
        cfg.sampler(config, sigma)
    if hasattr(cfg, "solar_activity"):
        cfg.solar_activity(config)
    return sat, atm, beta_fn, jax.random.PRNGKey(config["study"]["seed"])


def _model(args):
    """The study model of ``--model``/``--orbits``: "closed_form" or a `full_model.FullModel`."""
    from . import full_model

    if getattr(args, "model", "closed_form") == "closed_form":
        return "closed_form"
    return full_model.FullModel(orbits=args.orbits)


def _say_validity(res) -> None:
    v = res.summary.get("validity", {})
    if "warning" in v:
        print(f"warning: {v['warning']}", file=sys.stderr)


def validity_command(args) -> int:
    """The closed form against the full model over (H, σ): table, figure and the |a|/n² threshold."""
    import matplotlib

    matplotlib.use("Agg")
    from . import _checks, config as cfg, figures, full_model, validity

    config = cfg.load(args.config, allow_huge=args.allow_huge)
    sat, atm, _, key = _models(config)
    heights = [_checks.check_real("--heights-km", h, 0.0, lo_open=True, unit="km") * 1e3 for h in args.heights_km]
    for H in heights:
        validity.ratio(sat, H, atm)  # the atmosphere names an altitude outside its range
    sigmas = [_checks.check_real("--sigmas-deg", s_, 0.0, 10.0, lo_open=True, unit="deg/s") for s_ in args.sigmas_deg]
    model = full_model.FullModel(orbits=args.orbits)
    out = _output(args, ["validity.png", "summary.json"])
    vmap = validity.validity_map(sat, key, heights, sigmas, args.n, atmosphere=atm, model=model, progress=not args.quiet)
    vmap.provenance["inputs"]["config"] = config
    threshold = vmap.threshold(validity.TOLERANCE_DEG)
    out.savefig("validity.png", figures.validity_map(vmap.table, validity.TOLERANCE_DEG, threshold))
    out.write_json("summary.json", {"table": vmap.table, "threshold_ratio": threshold,
                                     "tolerance_p90_deg": validity.TOLERANCE_DEG, "provenance": vmap.provenance})
    for p in vmap.table:
        print(f"{p['H_m'] / 1e3:6.0f} km  σ = {p['sigma_deg_s']:.3g}°/s  |a|/n² = {p['ratio']:7.3g}  "
              f"Δmean = {p['delta_mean_deg']:+6.2f}°  Δp90 = {p['delta_p90_deg']:+6.2f}°  KS = {p['ks']:.3f}")
    print(f"closed form within {validity.TOLERANCE_DEG:g}° (p90) above |a|/n² = {threshold:.3g} on this map; "
          f"wrote {out.path / 'validity.png'} and summary.json")
    return 0


def separation(args) -> int:
    """α_max and β̄ at separation (closed form, no integration)."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures, monte_carlo

    config, (sat, atm, beta_fn, key), out, ckpt = _study_setup(args, "separation")
    study = config["study"]
    res = _run_study(args, lambda: monte_carlo.separation_study(
        sat, cfg.sampler(config), key, study["n"], study["altitude_km"] * 1e3, atm, beta_fn, progress=not args.quiet,
        checkpoint_dir=ckpt, max_samples=None if args.allow_huge else monte_carlo.MAX_SAMPLES,
        model=_model(args),
    ))  # fmt: skip
    _say_validity(res)
    res.provenance["inputs"]["config"] = config
    label = f"σ = {config['sampler']['sigma_deg_s']}°/s"
    figs = {
        "alpha_max": figures.alpha_max_distribution({label: res.samples["alpha_max"]}),
        "beta_bar": figures.beta_by_sigma({label: res.samples["beta_bar"]}, study["altitude_km"]),
    }
    _write(out, {"summary": res.summary, "provenance": res.provenance, "units": res.units}, res.samples, figs, res.units)
    a = res.summary["alpha_max"]
    print(f"α_max: mean {a['mean']:.1f}°, 90% {a['percentiles']['90']:.1f}°; β̄ mean {res.summary['beta_bar']['mean']:.5f} m²/kg")
    return 0


def _descent(args, config, sat, atm, beta_fn, key, sampler, ckpt):
    from . import config as cfg, monte_carlo

    study, d = config["study"], config["descent"]
    return _run_study(args, lambda: monte_carlo.descent_study(
        sat, sampler, key, study["n"], study["altitude_km"] * 1e3, d["H_end_km"] * 1e3, d["dH_km"] * 1e3,
        [h * 1e3 for h in d["report_heights_km"]], atm, beta_fn, progress=not args.quiet, checkpoint_dir=ckpt,
        solar_activity=cfg.solar_activity(config), max_samples=None if args.allow_huge else monte_carlo.MAX_SAMPLES,
        model=_model(args),
    ))  # fmt: skip


def descent(args) -> int:
    """α_max, β̄ and time along the averaged descent, and the orbital lifetime."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures

    config, (sat, atm, beta_fn, key), out, ckpt = _study_setup(args, "descent")
    res = _descent(args, config, sat, atm, beta_fn, key, cfg.sampler(config), ckpt)
    res.provenance["inputs"]["config"] = config
    report = [h * 1e3 for h in config["descent"]["report_heights_km"]]
    label = f"σ = {config['sampler']['sigma_deg_s']}°/s"
    figs = {
        "beta_by_height": figures.beta_by_height(res.samples["heights"], res.samples["beta_bar"], report),
        "lifetime": figures.lifetime({label: res.samples["lifetime"]}, config["descent"]["H_end_km"]),
    }
    _write(out, {"summary": res.summary, "provenance": res.provenance, "units": res.units}, res.samples, figs, res.units)
    life = res.summary["lifetime_to_H_end"]
    print(f"lifetime to {config['descent']['H_end_km']:g} km: median {life['percentiles']['50'] / 86400:.1f} days")
    return 0


def figures_command(args) -> int:
    """The article's figures 1–3 plus the lifetime distribution, one descent study per σ."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures, monte_carlo, provenance

    config, (sat, atm, beta_fn, key), out, ckpt = _study_setup(args, "figures")
    sigmas = config["figures"]["sigmas_deg_s"]
    results = {}
    for sigma in sigmas:
        if not args.quiet:
            print(f"σ = {sigma}°/s", file=sys.stderr)
        results[sigma] = _descent(args, config, sat, atm, beta_fn, key, cfg.sampler(config, sigma), ckpt / f"sigma_{sigma:g}")
    first = results[sigmas[0]]
    heights = first.samples["heights"]
    label = lambda s: f"σy = σz = {s}°/s, σx = {s / 3:.3g}°/s"
    fig2_sigma = config["sampler"]["sigma_deg_s"]
    fig2 = results.get(fig2_sigma) or _descent(args, config, sat, atm, beta_fn, key, cfg.sampler(config), ckpt / "fig2")
    figs = {
        "figure1": figures.beta_by_sigma({label(s): r.samples["beta_bar"][:, 0] for s, r in results.items()}, config["study"]["altitude_km"]),
        "figure2": figures.beta_by_height(heights, fig2.samples["beta_bar"], [h * 1e3 for h in config["descent"]["report_heights_km"]]),
        "figure3": figures.mean_beta_vs_height(heights, {label(s): r.samples["beta_bar"].mean(axis=0) for s, r in results.items()}),
        "lifetime": figures.lifetime({label(s): r.samples["lifetime"] for s, r in results.items()}, config["descent"]["H_end_km"]),
    }
    samples = {f"beta_bar_sigma_{s:g}": r.samples["beta_bar"] for s, r in results.items()}
    samples["heights"] = heights
    units = {k: monte_carlo.SAMPLE_UNITS["beta_bar"] for k in samples}
    units["heights"] = monte_carlo.SAMPLE_UNITS["heights"]
    summary = {
        "summary": {f"sigma_{s:g}_deg_s": r.summary for s, r in results.items()},
        "provenance": provenance.record(
            command="figures", config=config, studies={f"{s:g}": r.provenance["inputs"] for s, r in results.items()},
            resumed_blocks={f"{s:g}": r.provenance.get("resumed_blocks", 0) for s, r in results.items()},
        ),
        "units": units,
    }
    _write(out, summary, samples, figs, units)
    return 0


def _one_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def main(argv=None) -> int:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--force", action="store_true", help="overwrite results (and files nanosat_jax did not write) and discard another study's checkpoints")
    common.add_argument("--quiet", action="store_true", help="no progress bars")
    common.add_argument("--debug", action="store_true", help="show the traceback of an error")
    common.add_argument("--allow-huge", action="store_true", help="allow more samples than the default bound (1e8)")
    parser = argparse.ArgumentParser(prog="nanosat-jax", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", parents=[common], help="separation study of the SamSat-QB50-like preset by direct integration")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--chunk", type=int, default=250, help="samples per compiled batch (bounds memory)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sigma-deg", type=float, default=0.2, help="σ of ωy, ωz in deg/s (σx = σ/3)")
    p.add_argument("--alpha0-deg", type=float, default=1.0, help="initial angle of attack, deg, in [0, 180)")
    p.add_argument("--altitude-km", type=float, default=380.0)
    p.add_argument("--periods", type=int, default=10, help="integrated time in small-amplitude periods")
    p.add_argument("--out", default="nanosat_jax_demo")
    p.set_defaults(func=demo)
    for name, func, help_ in (
        ("separation", separation, "α_max and β̄ at separation (closed form)"),
        ("descent", descent, "α_max(H), β̄(H), time to height and lifetime (adiabatic invariant)"),
        ("figures", figures_command, "the article's figures 1–3 and the lifetime distribution"),
    ):
        p = sub.add_parser(name, parents=[common], help=help_)
        p.add_argument("--config", help="TOML file (see nanosat_jax.config); default: embedded defaults")
        p.add_argument("--out", default=f"nanosat_jax_{name}")
        if name != "figures":
            p.add_argument("--model", choices=("closed_form", "full"), default="closed_form",
                           help="closed_form: the article's model; full: the rigid body with the flow turning at n(H) "
                                "and gravity gradient, integrated over --orbits (descent: hands its final state over)")
            p.add_argument("--orbits", type=float, default=10.0, help="full-model horizon in orbital periods")
        p.set_defaults(func=func)
    p = sub.add_parser("validity", parents=[common], help="where the closed form holds: closed form vs full model over (H, σ)")
    p.add_argument("--config", help="TOML file for the satellite and atmosphere; default: embedded defaults")
    p.add_argument("--out", default="nanosat_jax_validity")
    p.add_argument("--n", type=int, default=300, help="draws per (H, σ) point (the same draws for both models)")
    p.add_argument("--orbits", type=float, default=10.0, help="full-model horizon in orbital periods")
    p.add_argument("--heights-km", type=float, nargs="+", default=[400, 380, 350, 320, 290, 275, 265, 250])
    p.add_argument("--sigmas-deg", type=float, nargs="+", default=[0.05, 0.1, 0.2], help="rate σ, deg/s (σx = σ/3)")
    p.set_defaults(func=validity_command)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("error: interrupted; the same command resumes from the finished blocks", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as e:
        # User errors: bad config or arguments, files, folders, disk, environment (x64).
        if args.debug:
            raise
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as e:
        if args.debug:
            raise
        print(f"error: internal error {type(e).__name__}: {_one_line(e)} (rerun with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    raise SystemExit(main())
