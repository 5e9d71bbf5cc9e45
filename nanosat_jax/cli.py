"""Command line ``nanosat-jax``.

- ``demo``: the main job, the mission of the preset end to end (`nanosat_jax.demo`);
- ``separation``, ``descent``, ``figures``: the Monte Carlo studies driven by a TOML
  config (`nanosat_jax.config`; embedded defaults without ``--config``), by the closed form or, with
  ``--model full --orbits N``, the full model (`full_model`);
- ``validity``: the closed form against the full model over altitudes and rate dispersions
  (`validity.validity_map`): where the article's model holds. Each writes
  ``samples.npz``, PNG figures and then ``summary.json`` (statistics + provenance: config,
  versions, git commit, models; written last, it marks a complete result) into ``--out``, each
  file atomically. It refuses to overwrite a result, or any file it did not write, without
  ``--force``, and resumes an interrupted run from the block checkpoints in
  ``--out/checkpoints`` to the identical result. ``separation`` and ``descent`` with
  ``--no-samples`` keep no per-sample arrays (memory one block whatever the number of samples)
  and write only ``summary.json``, whose statistics are streamed over the blocks.

Every input is checked before anything is computed; a user error prints one line ``error: ...``
and exits with status 2 (``--debug`` shows the traceback). ``--quiet`` hides the progress bars.
Compiled code is kept in the persistent compilation cache (`nanosat_jax._cache`: the folder
``$NANOSAT_JAX_CACHE``, default ``~/.cache/nanosat_jax/xla``), so a second run skips most of the
compilation; ``--no-cache`` (or ``NANOSAT_JAX_CACHE=""``) turns it off. The studies run on one
XLA CPU device per core (``--devices N`` for N of them), each computing its share of every block:
the numbers agree with a one-device run to rounding (the descent's α_max within 1e-12 rad).
"""

import argparse
import json
import os
import sys
from collections.abc import Sequence

import numpy as np

__all__ = [
    "demo",
    "DEMO_UNITS",
    "descent",
    "EXIT_INTERNAL_ERROR",
    "EXIT_USER_ERROR",
    "figures_command",
    "main",
    "separation",
    "usable_cores",
    "validity_command",
]

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 1

DEMO_UNITS = {"alpha_max": "rad", "beta_bar": "m^2/kg", "alpha_max_eq1_subsample": "rad", "alpha_max_full_subsample": "rad",
              "beta_bar_full_subsample": "m^2/kg", "heights": "m", "mean_beta_bar_vs_height": "m^2/kg", "lifetime": "s"}
"""Units of the arrays of the demo's samples.npz."""


def _output(args, names):
    from ._io import OutputFolder

    return OutputFolder(args.out, names, args.force)


def _check_demo_args(args):
    from . import _checks, config as cfg
    from .atmosphere import USSA76

    _checks.check_count("--samples", args.samples, 2, None if args.allow_huge else cfg.MAX_N)
    if args.subsample is None:
        args.subsample = min(200, args.samples)
    _checks.check_count("--subsample", args.subsample, 1, min(args.samples, 65_536))
    _checks.check_real("--orbits", args.orbits, 0.0, 1000.0, lo_open=True, unit="orbital periods")
    _checks.check_real("--alpha-star-deg", args.alpha_star_deg, 0.0, 180.0, lo_open=True, hi_open=True, unit="deg")
    _checks.check_count("--seed", args.seed, 0, 2**32 - 1)
    _checks.check_real("--sigma-deg", args.sigma_deg, 0.0, 360.0, lo_open=True, unit="deg/s")
    _checks.check_real("--alpha0-deg", args.alpha0_deg, 0.0, 180.0, hi_open=True, unit="deg")
    atm = USSA76()
    _checks.check_real("--altitude-km", args.altitude_km, atm.h_min / 1e3, atm.h_max / 1e3, unit="km (the USSA76 range)")
    _checks.check_real("--h-end-km", args.h_end_km, atm.h_min / 1e3, args.altitude_km, hi_open=True,
                       unit="km (in the USSA76 range, below --altitude-km)")


def demo(args: argparse.Namespace) -> int:
    """The mission end to end on the embedded defaults (`nanosat_jax.demo`)."""
    _check_demo_args(args)
    out = _output(args, ["demo.png", "samples.npz", "summary.json"])
    import matplotlib

    matplotlib.use("Agg")
    from . import _checks, demo as demo_module

    _checks.require_x64("nanosat-jax demo")
    summary, samples, fig = demo_module.run(
        n=args.samples, subsample=args.subsample, sigma_deg=args.sigma_deg, alpha0_deg=args.alpha0_deg,
        altitude_km=args.altitude_km, H_end_km=args.h_end_km, alpha_star_deg=args.alpha_star_deg,
        orbits=args.orbits, seed=args.seed, progress=not args.quiet,
    )  # fmt: skip
    summary["units"] = DEMO_UNITS
    _write(out, summary, samples, {"demo": fig}, DEMO_UNITS, announce=False)
    sep, cc, des, req = summary["separation"], summary["cross_check"], summary["descent"], summary["requirement"]
    if "warning" in sep["validity"]:
        print(f"warning: {sep['validity']['warning']}", file=sys.stderr)
    print(
        f"SamSat-QB50-like at {args.altitude_km:g} km, σ = {args.sigma_deg}°/s, {args.samples} separations "
        f"in {summary['timings_s']['total']:.0f} s:\n"
        f"  closed form: α_max mean {sep['alpha_max_deg']['mean']:.1f}°, 90% {sep['alpha_max_deg']['p90']:.1f}°; "
        f"β̄ mean {sep['beta_bar_mean_m2_kg']:.4f} m²/kg (|a|/n² = {sep['validity']['abs_a_over_n2']:.2g})\n"
        f"  first {cc['subsample']}: eq. (1) integrated = closed form to {cc['eq1_minus_closed_form_max_abs_rad']:.1e} rad "
        f"({cc['eq1_compared_below_178_deg']} below 178°); "
        f"full model (orbit rotation, gravity gradient) α_max mean {cc['full_model_alpha_max_deg']['mean']:.1f}° "
        f"vs {cc['closed_form_alpha_max_deg']['mean']:.1f}°\n"
        f"  descent to {des['H_end_km']:g} km: lifetime median {des['lifetime_days']['p50']:.1f} days "
        f"(5–95%: {des['lifetime_days']['p5']:.1f}–{des['lifetime_days']['p95']:.1f})\n"
        f"  P(α_max ≤ {req['alpha_star_deg']:g}°) = {req['P_alpha_max_le_alpha_star']:.3f} ± {req['standard_error']:.1e}, "
        f"dP/d(Δ/l) = {req['dP_d_static_margin']:.2f}\n"
        f"  wrote {out.path / 'demo.png'}, {out.path / 'samples.npz'}, {out.path / 'summary.json'}"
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

    config = cfg.load(args.config, allow_huge=args.allow_huge or getattr(args, "no_samples", False))
    models = _models(config)  # builds (and so validates) satellite, atmosphere, samplers, space weather
    names = ["summary.json"] if getattr(args, "no_samples", False) else ["summary.json", "samples.npz", *(f"{n}.png" for n in _FIGURES[tag])]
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
    ballistic = beta_exact if config["study"]["beta"] == "exact" else None
    atm = cfg.atmosphere(config)
    cfg.sampler(config)
    for sigma in config["figures"]["sigmas_deg_s"]:
        cfg.sampler(config, sigma)
    if hasattr(cfg, "solar_activity"):
        cfg.solar_activity(config)
    return sat, atm, ballistic, jax.random.PRNGKey(config["study"]["seed"])


def _model(args, config):
    """The study model of ``--model``/``--orbits``/``--aero``: "closed_form" or a `full_model.FullModel`
    (with ``--aero panels`` the panel moment of the config's satellite geometry)."""
    from . import _checks, config as cfg, full_model

    if getattr(args, "model", "closed_form") == "closed_form":
        if getattr(args, "aero", "axisymmetric") != "axisymmetric":
            raise ValueError("--aero panels needs --model full (the closed form has the axisymmetric moment only)")
        return "closed_form"
    if args.aero == "panels":
        _checks.check_count("--aero-degree", args.aero_degree, 2, 24)
        return full_model.FullModel.with_panels(cfg.geometry(config), degree=args.aero_degree, orbits=args.orbits)
    return full_model.FullModel(orbits=args.orbits)


def _say_validity(res) -> None:
    v = res.summary.get("validity", {})
    if "warning" in v:
        print(f"warning: {v['warning']}", file=sys.stderr)


def validity_command(args: argparse.Namespace) -> int:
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


def separation(args: argparse.Namespace) -> int:
    """α_max and β̄ at separation (closed form, no integration)."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures, monte_carlo

    config, (sat, atm, ballistic, key), out, ckpt = _study_setup(args, "separation")
    study = config["study"]
    res = _run_study(args, lambda: monte_carlo.separation_study(
        sat, cfg.sampler(config), key, study["n"], H=study["altitude_km"] * 1e3, atmosphere=atm, ballistic=ballistic,
        progress=not args.quiet,
        checkpoint_dir=ckpt, max_samples=None if args.allow_huge else monte_carlo.MAX_SAMPLES,
        model=_model(args, config), keep=() if args.no_samples else None,
    ))  # fmt: skip
    _say_validity(res)
    res.provenance["inputs"]["config"] = config
    if args.no_samples:
        _write_summary_only(out, res)
    else:
        label = f"σ = {config['sampler']['sigma_deg_s']}°/s"
        figs = {
            "alpha_max": figures.alpha_max_distribution({label: res.samples["alpha_max"]}),
            "beta_bar": figures.beta_by_sigma({label: res.samples["beta_bar"]}, study["altitude_km"]),
        }
        _write(out, {"summary": res.summary, "provenance": res.provenance, "units": res.units}, res.samples, figs, res.units)
    a = res.summary["alpha_max"]
    print(f"α_max: mean {a['mean']:.1f}°, 90% {a['percentiles']['90']:.1f}°; β̄ mean {res.summary['beta_bar']['mean']:.5f} m²/kg")
    return 0


def _write_summary_only(out, res) -> None:
    """``--no-samples``: the streamed statistics alone (no samples.npz, no figures, which need them)."""
    out.write_json("summary.json", {"summary": res.summary, "provenance": res.provenance, "units": {}})
    print(f"wrote {out.path / 'summary.json'} (--no-samples: streamed statistics only)")


def _descent(args, config, sat, atm, ballistic, key, sampler, ckpt):
    from . import config as cfg, monte_carlo

    study, d = config["study"], config["descent"]
    return _run_study(args, lambda: monte_carlo.descent_study(
        sat, sampler, key, study["n"], H0=study["altitude_km"] * 1e3, H_end=d["H_end_km"] * 1e3, dH=d["dH_km"] * 1e3,
        report_heights=[h * 1e3 for h in d["report_heights_km"]], atmosphere=atm, ballistic=ballistic,
        progress=not args.quiet, checkpoint_dir=ckpt,
        solar_activity=cfg.solar_activity(config), max_samples=None if args.allow_huge else monte_carlo.MAX_SAMPLES,
        model=_model(args, config), keep=() if getattr(args, "no_samples", False) else None,
    ))  # fmt: skip


def descent(args: argparse.Namespace) -> int:
    """α_max, β̄ and time along the averaged descent, and the orbital lifetime."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures

    config, (sat, atm, ballistic, key), out, ckpt = _study_setup(args, "descent")
    res = _descent(args, config, sat, atm, ballistic, key, cfg.sampler(config), ckpt)
    res.provenance["inputs"]["config"] = config
    if args.no_samples:
        _write_summary_only(out, res)
    else:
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


def figures_command(args: argparse.Namespace) -> int:
    """The article's figures 1–3 plus the lifetime distribution, one descent study per σ."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures, monte_carlo, provenance

    config, (sat, atm, ballistic, key), out, ckpt = _study_setup(args, "figures")
    sigmas = config["figures"]["sigmas_deg_s"]
    results = {}
    for sigma in sigmas:
        if not args.quiet:
            print(f"σ = {sigma}°/s", file=sys.stderr)
        results[sigma] = _descent(args, config, sat, atm, ballistic, key, cfg.sampler(config, sigma), ckpt / f"sigma_{sigma:g}")
    first = results[sigmas[0]]
    heights = first.samples["heights"]
    label = lambda s: f"σy = σz = {s}°/s, σx = {s / 3:.3g}°/s"
    fig2_sigma = config["sampler"]["sigma_deg_s"]
    fig2 = results.get(fig2_sigma) or _descent(args, config, sat, atm, ballistic, key, cfg.sampler(config), ckpt / "fig2")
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


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where unknown)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _use_devices(count: int) -> None:
    """One XLA CPU device per core (``count`` of them; 0: every `usable_cores` core), before JAX starts.

    JAX gives a CPU one device by default, on which a study's block runs largely on one core;
    with a device per core `monte_carlo.run_chunks` gives each device its share of the block.
    Left alone where the user chose (``XLA_FLAGS=--xla_force_host_platform_device_count``) and
    where JAX has already started in this process (`main` called from Python).
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", count or usable_cores())
    except RuntimeError:  # backends already initialized: keep the process's devices
        pass


def main(argv: Sequence[str] | None = None) -> int:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--force", action="store_true", help="overwrite results (and files nanosat_jax did not write) and discard another study's checkpoints")
    common.add_argument("--quiet", action="store_true", help="no progress bars")
    common.add_argument("--debug", action="store_true", help="show the traceback of an error")
    common.add_argument("--allow-huge", action="store_true", help="allow more samples than the default bound (1e8)")
    common.add_argument("--devices", type=int, default=0,
                        help="XLA CPU devices to split each block across (default 0: one per core)")
    common.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache ($NANOSAT_JAX_CACHE, default ~/.cache/nanosat_jax/xla)")
    parser = argparse.ArgumentParser(prog="nanosat-jax", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", parents=[common], help="the mission of the SamSat-QB50-like preset end to end (about a minute)")
    p.add_argument("--samples", type=int, default=10_000, help="separations by the closed form")
    p.add_argument("--subsample", type=int, default=None, help="of them, integrated directly (eq. 1 and the full model); default min(200, --samples)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sigma-deg", type=float, default=0.2, help="σ of ωy, ωz in deg/s (σx = σ/3)")
    p.add_argument("--alpha0-deg", type=float, default=1.0, help="initial angle of attack, deg, in [0, 180)")
    p.add_argument("--altitude-km", type=float, default=380.0, help="separation altitude")
    p.add_argument("--h-end-km", type=float, default=230.0, help="end of the descent")
    p.add_argument("--alpha-star-deg", type=float, default=90.0, help="the requirement's α*, deg")
    p.add_argument("--orbits", type=float, default=10.0, help="horizon of the direct integrations, orbital periods")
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
            p.add_argument("--aero", choices=("axisymmetric", "panels"), default="axisymmetric",
                           help="full model's aerodynamic moment: m0 sin α, or the panel model's whole moment c_M(e_V) "
                                "of the satellite's geometry (φ-dependent; fitted once, steps of 0.1 rad)")
            p.add_argument("--aero-degree", type=int, default=12, help="degree of the panel moment's fit on the sphere")
            p.add_argument("--no-samples", action="store_true",
                           help="keep no per-sample arrays: memory one block whatever n (no sample bound), and only "
                                "summary.json, with streamed statistics, is written")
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
    if args.devices < 0:
        print(f"error: --devices must be 0 (one per core) or a positive count, got {args.devices}", file=sys.stderr)
        return EXIT_USER_ERROR
    _use_devices(args.devices)
    try:
        from ._cache import use_compilation_cache

        use_compilation_cache(not args.no_cache)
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
