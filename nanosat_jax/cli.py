"""Command line ``nanosat-jax``.

- ``demo``: direct integration of eq. (1) for separations of the preset (the main job);
- ``separation``, ``descent``, ``figures``: the closed-form Monte Carlo studies driven by a TOML
  config (`nanosat_jax.config`; embedded defaults without ``--config``). Each writes
  ``summary.json`` (statistics + provenance: config, versions, git commit, models), ``samples.npz``
  and PNG figures into ``--out``; refuses to overwrite results without ``--force``; resumes an
  interrupted run from the block checkpoints in ``--out/checkpoints`` to the identical result.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _progress(done: int, total: int, start: float) -> None:
    width = 30
    filled = int(width * done / total)
    rate = done / max(time.perf_counter() - start, 1e-9)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} samples ({rate:,.0f}/s)")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _prepare_output(out: Path, force: bool) -> None:
    if out.exists() and any(out.iterdir()) and not force:
        raise SystemExit(f"error: {out} is not empty; pass --force to overwrite")
    out.mkdir(parents=True, exist_ok=True)


def demo(args) -> int:
    """Separation of a SamSat-QB50-like CubeSat: direct integration of eq. (1) for N samples."""
    import jax
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import integrate, motion, provenance
    from .atmosphere import USSA76
    from .presets import samsat_qb50_like

    out = Path(args.out)
    _prepare_output(out, args.force)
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
    for lo in range(0, args.samples, args.chunk):
        sl = slice(lo, lo + args.chunk)
        res = integrate.simulate_separation(
            satellite, omega[sl], alpha0[sl], phi0[sl], args.altitude_km * 1e3, t1, atmosphere, save, rtol=1e-8, atol=1e-10
        )
        alpha_max.append(np.asarray(res.alpha_max))
        _progress(min(lo + args.chunk, args.samples), args.samples, start)
    alpha_max = np.rad2deg(np.concatenate(alpha_max))
    elapsed = time.perf_counter() - start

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
    fig.savefig(out / "demo.png", dpi=120)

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
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    np.savez(out / "samples.npz", alpha_max_deg=alpha_max, omega=np.asarray(omega), phi0=np.asarray(phi0), alpha0=np.asarray(alpha0))
    s = summary["alpha_max_deg"]
    print(
        f"SamSat-QB50-like at {args.altitude_km:g} km, σ = {args.sigma_deg}°/s, {args.samples} samples in {elapsed:.1f} s:\n"
        f"  α_max mean {s['mean']:.1f}°, median {s['p50']:.1f}°, 90% {s['p90']:.1f}°, 99% {s['p99']:.1f}°; "
        f"{100 * s['fraction_above_90']:.1f}% above 90°\n"
        f"  wrote {out / 'demo.png'}, {out / 'summary.json'}, {out / 'samples.npz'}"
    )
    return 0


def _study_setup(args, tag):
    """Config, output folder and the checkpoint folder of one study (resuming if it matches)."""
    import shutil

    from . import config as cfg

    config = cfg.load(args.config)
    out = Path(args.out)
    if (out / "summary.json").exists() and not args.force:
        raise SystemExit(f"error: {out} already holds results; pass --force to overwrite")
    ckpt = out / "checkpoints" / tag
    stamp = ckpt / "config.json"
    if ckpt.exists() and (args.force or not stamp.exists() or json.loads(stamp.read_text()) != config):
        if not args.force:
            raise SystemExit(f"error: {ckpt} holds checkpoints of another configuration; pass --force to discard them")
        shutil.rmtree(ckpt)
    ckpt.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(config, indent=2))
    return config, out, ckpt


def _write(out: Path, summary: dict, samples: dict, figures: dict) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    np.savez(out / "samples.npz", **samples)
    for name, fig in figures.items():
        fig.savefig(out / f"{name}.png", dpi=120)
    print(f"wrote {out / 'summary.json'}, {out / 'samples.npz'} and {', '.join(f'{n}.png' for n in figures)}")


def _models(config):
    import jax

    from . import config as cfg

    sat, beta_exact = cfg.satellite(config)
    beta_fn = beta_exact if config["study"]["beta"] == "exact" else None
    return sat, cfg.atmosphere(config), beta_fn, jax.random.PRNGKey(config["study"]["seed"])


def separation(args) -> int:
    """α_max and β̄ at separation (closed form, no integration)."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures, monte_carlo

    config, out, ckpt = _study_setup(args, "separation")
    sat, atm, beta_fn, key = _models(config)
    study = config["study"]
    res = monte_carlo.separation_study(
        sat, cfg.sampler(config), key, study["n"], study["altitude_km"] * 1e3, atm, beta_fn, checkpoint_dir=ckpt
    )
    res.provenance["inputs"]["config"] = config
    label = f"σ = {config['sampler']['sigma_deg_s']}°/s"
    figs = {
        "alpha_max": figures.alpha_max_distribution({label: res.samples["alpha_max"]}),
        "beta_bar": figures.beta_by_sigma({label: res.samples["beta_bar"]}, study["altitude_km"]),
    }
    _write(out, {"summary": res.summary, "provenance": res.provenance}, res.samples, figs)
    a = res.summary["alpha_max"]
    print(f"α_max: mean {a['mean']:.1f}°, 90% {a['percentiles']['90']:.1f}°; β̄ mean {res.summary['beta_bar']['mean']:.5f} m²/kg")
    return 0


def _descent(config, sat, atm, beta_fn, key, sampler, ckpt):
    from . import config as cfg, monte_carlo

    study, d = config["study"], config["descent"]
    return monte_carlo.descent_study(
        sat, sampler, key, study["n"], study["altitude_km"] * 1e3, d["H_end_km"] * 1e3, d["dH_km"] * 1e3,
        [h * 1e3 for h in d["report_heights_km"]], atm, beta_fn, checkpoint_dir=ckpt,
        solar_activity=cfg.solar_activity(config),
    )


def descent(args) -> int:
    """α_max, β̄ and time along the averaged descent, and the orbital lifetime."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures

    config, out, ckpt = _study_setup(args, "descent")
    sat, atm, beta_fn, key = _models(config)
    res = _descent(config, sat, atm, beta_fn, key, cfg.sampler(config), ckpt)
    res.provenance["inputs"]["config"] = config
    report = [h * 1e3 for h in config["descent"]["report_heights_km"]]
    label = f"σ = {config['sampler']['sigma_deg_s']}°/s"
    figs = {
        "beta_by_height": figures.beta_by_height(res.samples["heights"], res.samples["beta_bar"], report),
        "lifetime": figures.lifetime({label: res.samples["lifetime"]}, config["descent"]["H_end_km"]),
    }
    _write(out, {"summary": res.summary, "provenance": res.provenance}, res.samples, figs)
    life = res.summary["lifetime_to_H_end"]
    print(f"lifetime to {config['descent']['H_end_km']:g} km: median {life['percentiles']['50'] / 86400:.1f} days")
    return 0


def figures_command(args) -> int:
    """The article's figures 1–3 plus the lifetime distribution, one descent study per σ."""
    import matplotlib

    matplotlib.use("Agg")
    from . import config as cfg, figures, provenance

    config, out, ckpt = _study_setup(args, "figures")
    sat, atm, beta_fn, key = _models(config)
    sigmas = config["figures"]["sigmas_deg_s"]
    results = {}
    for sigma in sigmas:
        print(f"σ = {sigma}°/s")
        results[sigma] = _descent(config, sat, atm, beta_fn, key, cfg.sampler(config, sigma), ckpt / f"sigma_{sigma:g}")
    first = results[sigmas[0]]
    heights = first.samples["heights"]
    label = lambda s: f"σy = σz = {s}°/s, σx = {s / 3:.3g}°/s"
    fig2_sigma = config["sampler"]["sigma_deg_s"]
    fig2 = results.get(fig2_sigma) or _descent(config, sat, atm, beta_fn, key, cfg.sampler(config), ckpt / "fig2")
    figs = {
        "figure1": figures.beta_by_sigma({label(s): r.samples["beta_bar"][:, 0] for s, r in results.items()}, config["study"]["altitude_km"]),
        "figure2": figures.beta_by_height(heights, fig2.samples["beta_bar"], [h * 1e3 for h in config["descent"]["report_heights_km"]]),
        "figure3": figures.mean_beta_vs_height(heights, {label(s): r.samples["beta_bar"].mean(axis=0) for s, r in results.items()}),
        "lifetime": figures.lifetime({label(s): r.samples["lifetime"] for s, r in results.items()}, config["descent"]["H_end_km"]),
    }
    summary = {
        "summary": {f"sigma_{s:g}_deg_s": r.summary for s, r in results.items()},
        "provenance": provenance.record(command="figures", config=config, studies={f"{s:g}": r.provenance["inputs"] for s, r in results.items()}),
    }
    samples = {f"beta_bar_sigma_{s:g}": r.samples["beta_bar"] for s, r in results.items()}
    samples["heights"] = heights
    _write(out, summary, samples, figs)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="nanosat-jax", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="separation study of the SamSat-QB50-like preset by direct integration")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--chunk", type=int, default=250, help="samples per compiled batch (bounds memory)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sigma-deg", type=float, default=0.2, help="σ of ωy, ωz in deg/s (σx = σ/3)")
    p.add_argument("--alpha0-deg", type=float, default=1.0)
    p.add_argument("--altitude-km", type=float, default=380.0)
    p.add_argument("--periods", type=int, default=10, help="integrated time in small-amplitude periods")
    p.add_argument("--out", default="nanosat_jax_demo")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    p.set_defaults(func=demo)
    for name, func, help_ in (
        ("separation", separation, "α_max and β̄ at separation (closed form)"),
        ("descent", descent, "α_max(H), β̄(H), time to height and lifetime (adiabatic invariant)"),
        ("figures", figures_command, "the article's figures 1–3 and the lifetime distribution"),
    ):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--config", help="TOML file (see nanosat_jax.config); default: embedded defaults")
        p.add_argument("--out", default=f"nanosat_jax_{name}")
        p.add_argument("--force", action="store_true", help="overwrite results and discard checkpoints")
        p.set_defaults(func=func)
    args = parser.parse_args(argv)
    for name in ("samples", "chunk", "periods"):
        if getattr(args, name, 1) <= 0:
            parser.error(f"--{name} must be positive")
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
