"""Monte Carlo studies: reproducibility, the planar Rayleigh law, direct-integration checks, CLI."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import nanosat_jax as nj
from nanosat_jax import _io, cli, integrate, monte_carlo, motion, sampling
from nanosat_jax.presets import samsat_qb50_like

SAT = samsat_qb50_like()
ATM = nj.USSA76()


def test_same_key_same_numbers_and_prefix_property():
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    a = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(7), 3000, progress=False)
    b = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(7), 3000, progress=False)
    c = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(7), 1000, progress=False)
    np.testing.assert_array_equal(a.samples["beta_bar"], b.samples["beta_bar"])
    # Blocks of the sample stream do not depend on n: a smaller study is a prefix of a larger one.
    np.testing.assert_array_equal(a.samples["alpha_max"][:1000], c.samples["alpha_max"])
    assert np.all(np.isfinite(a.samples["beta_bar"])) and np.all(np.isfinite(a.samples["alpha_max"]))
    assert a.summary["alpha_max"]["count"] == 3000


def test_study_rows_are_the_model_on_their_own_draws():
    """Each row of a study is `separation_outputs` on the same row of `sample_block`'s draws: the
    study's block runs the model on cache-sized sub-blocks (9000 samples: two full ones and a last
    one that overlaps its predecessor), every row lands where it belongs."""
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(2.0)))
    key, n = jax.random.PRNGKey(5), 9000
    study = monte_carlo.separation_study(SAT, smp, key, n, progress=False).samples
    states = monte_carlo.sample_block(smp, key, 0, n)
    direct = jax.jit(lambda st: monte_carlo.separation_outputs(SAT, st, 380e3, ATM))(states)
    for name, value in direct.items():
        if value.dtype == bool:
            np.testing.assert_array_equal(study[name], value, err_msg=name)
        else:  # XLA may round a row's last bit differently in another array shape
            np.testing.assert_allclose(study[name], value, rtol=1e-12, atol=0, err_msg=name)
    assert np.unique(study["alpha_max"]).size > 0.99 * n  # distinct rows: a misplaced one would show


def test_planar_limit_matches_analytic_rayleigh_cdf():
    """α0 → 0, ωx = 0: P(α_max ≤ α) = 1 − exp(−2|a|(sin²(α/2) − sin²(α0/2))/σ²) (docs/physics.md)."""
    a = float(SAT.restoring_coefficient(380e3, ATM))
    sigma = 0.5 * np.sqrt(-a)  # most samples librate; a few pass over 180°
    alpha0 = 1e-4
    smp = sampling.SeparationSampler(sampling.RayleighRates(sigma, 0.0), alpha0=alpha0)
    # Two whole blocks: both run the one program compiled for a full block.
    res = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(0), 2 * monte_carlo.BLOCK, progress=False)
    x = res.samples["alpha_max"]

    def cdf(alpha):
        return 1 - np.exp(-2 * abs(a) * (np.sin(alpha / 2) ** 2 - np.sin(alpha0 / 2) ** 2) / sigma**2)

    # Samples beyond the planar separatrix (probability 1 − cdf(π)) pass within O(α0) of 180°
    # (G = ω⊥ sin α0 ≠ 0 keeps α < π): count them above a cut, KS-test the rest.
    cut = np.deg2rad(179.9)
    above = x > cut
    p_above = 1 - cdf(cut)
    np.testing.assert_allclose(np.mean(above), p_above, atol=4 * np.sqrt(p_above * (1 - p_above) / x.size))
    assert stats.kstest(x[~above], lambda alpha: cdf(alpha) / cdf(cut)).pvalue > 1e-3


def test_separation_alpha_max_and_beta_bar_match_direct_integration():
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.05)))
    states = monte_carlo.sample_block(smp, jax.random.PRNGKey(3), 0, 12)
    # The study's rows are `separation_outputs` on these draws (test_study_rows_are_the_model_on_their_own_draws),
    # and its program is that of the module's other small separation studies.
    closed = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(3), 12, progress=False).samples
    T = float(np.max(closed["period"]))
    ts = jnp.linspace(0.0, T, 4001)
    series = integrate.simulate_separation(SAT, states.omega, states.alpha0, states.phi0, 380e3, T, ATM, save=integrate.SaveSeries(ts), rtol=1e-11, atol=1e-13)
    alpha = np.abs(np.asarray(series[0]))
    integrated = nj.integrate.simulate_separation(SAT, states.omega, states.alpha0, states.phi0, 380e3, T, ATM, save=integrate.SaveExtremes(num=4096), rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(closed["alpha_max"], integrated.alpha_max, atol=1e-7)
    # β̄ as the time average of β(α(t)) over one own period of each sample (trapezoid on a fine grid).
    for i in range(12):
        Ti = float(closed["period"][i])
        t = np.linspace(0.0, Ti, 20001)
        y = integrate.simulate_separation(SAT, states.omega[i], states.alpha0[i], states.phi0[i], 380e3, Ti, ATM, save=integrate.SaveSeries(jnp.asarray(t)), rtol=1e-11, atol=1e-13)
        beta_t = np.asarray(SAT.ballistic_coefficient(y[0]))
        np.testing.assert_allclose(closed["beta_bar"][i], np.trapezoid(beta_t, t) / Ti, rtol=1e-6)
    assert np.ptp(alpha) > 0.1


def test_study_result_save_refuses_overwrite(tmp_path):
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.1)))
    res = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(0), 500, progress=False)
    res.save(tmp_path)
    with pytest.raises(FileExistsError):
        res.save(tmp_path)
    res.save(tmp_path, force=True)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["provenance"]["inputs"]["n"] == 500
    assert saved["provenance"]["inputs"]["atmosphere"]["model"].startswith("USSA76")
    assert saved["provenance"]["jax"] == jax.__version__


def test_checkpoints_are_reused_on_resume(tmp_path):
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.1)))
    n = monte_carlo.BLOCK + 500

    # Through the study: its block programs are those of the module's other separation studies.
    def study():
        return monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(1), n, progress=False, checkpoint_dir=tmp_path).samples

    full = study()
    blocks = sorted(tmp_path.glob("block_*.npz"))
    assert len(blocks) == 2
    # An interrupted run lost its last block; the rerun recomputes it and equals the full run.
    blocks[1].unlink()
    resumed = study()
    assert resumed.resumed_blocks == 1
    for k in full:
        np.testing.assert_array_equal(full[k], resumed[k])
    # The first block really is read back, not recomputed: a marked checkpoint shows through.
    # (Written through the store, so its checksum is valid: a hand-edited file would be recomputed.)
    store = _io.CheckpointStore(tmp_path, json.loads((tmp_path / "stamp.json").read_text()))
    marked = store.load(0, monte_carlo.BLOCK)
    marked["beta_bar"] = marked["beta_bar"] * 0 - 1.0
    store.save(0, monte_carlo.BLOCK, marked)
    again = study()
    assert np.all(again["beta_bar"][: monte_carlo.BLOCK] == -1.0)


def _sharded_studies():
    """The studies `test_sharded_over_four_host_devices_equals_unsharded` runs on each device count."""
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    res = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(5), 3001, progress=False)
    # 31 heights, as in test_averaged_descent_matches_direct_integration_of_eqs_1_and_2: one program.
    desc = monte_carlo.descent_study(SAT, smp, jax.random.PRNGKey(6), 1001, H0=380e3, H_end=320e3,
                                     report_heights=(380e3, 320e3), progress=False)
    full = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(7), 37, progress=False, model="full", orbits=0.2)
    return {"sep": np.stack([res.samples["alpha_max"], res.samples["beta_bar"]]),
            "desc": np.stack([desc.samples["alpha_max"], desc.samples["beta_bar"]]),
            "full": np.stack([full.samples["alpha_max"], full.samples["beta_bar"]])}


def test_sharded_over_four_host_devices_equals_unsharded(tmp_path):
    """Each device runs the block function on its share (shard_map): the studies' numbers do not
    depend on the device count beyond rounding; the full model's are bitwise the same."""
    script = textwrap.dedent(
        """
        import sys, jax, numpy as np
        sys.path.insert(0, sys.argv[2])
        import test_monte_carlo as t
        np.savez(sys.argv[1], **t._sharded_studies())
        print(len(jax.devices()))
        """
    )
    outputs = {}
    # One device: in this process when it has one (the usual case; it then reuses what the other
    # tests of this module compiled), else in a subprocess as the four.
    counts = (4,) if len(jax.devices()) == 1 else (1, 4)
    if len(jax.devices()) == 1:
        outputs[1] = _sharded_studies()
    for count in counts:
        env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={count}"}
        path = tmp_path / f"out{count}.npz"
        run = subprocess.run([sys.executable, "-W", "ignore", "-c", script, str(path), os.path.dirname(__file__)], env=env,
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
        assert run.stdout.strip().splitlines()[-1] == str(count)
        outputs[count] = dict(np.load(path))
    one, four = outputs[1], outputs[4]
    # Same samples, same per-sample arithmetic; XLA vectorizes the per-device shape differently,
    # which moves the last bit of a transcendental here and there: agreement is to rounding.
    np.testing.assert_allclose(one["sep"], four["sep"], rtol=1e-13, atol=0)
    # The descent accumulates such bits over its 30 steps and its action solves.
    np.testing.assert_allclose(one["desc"][0], four["desc"][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(one["desc"][1], four["desc"][1], rtol=1e-12, atol=0)
    assert np.ptp(one["desc"][0][:, -1]) > 0.5  # a spread of amplitudes, near-separatrix solves included
    np.testing.assert_array_equal(one["full"], four["full"])


def test_cli_separation_writes_outputs_refuses_overwrite_and_rejects_typos(tmp_path, capsys):
    cfg = tmp_path / "study.toml"
    cfg.write_text("[study]\nn = 800\nseed = 3\n[sampler]\nsigma_deg_s = 0.1\n")
    out = tmp_path / "sep"
    assert cli.main(["separation", "--config", str(cfg), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["provenance"]["inputs"]["config"]["study"]["n"] == 800
    assert (out / "alpha_max.png").stat().st_size > 0 and (out / "beta_bar.png").stat().st_size > 0
    with np.load(out / "samples.npz") as data:
        first = data["beta_bar"].copy()
    capsys.readouterr()
    assert cli.main(["separation", "--config", str(cfg), "--out", str(out)]) == cli.EXIT_USER_ERROR
    assert "--force" in capsys.readouterr().err
    assert cli.main(["separation", "--config", str(cfg), "--out", str(out), "--force"]) == 0
    with np.load(out / "samples.npz") as data:
        np.testing.assert_array_equal(data["beta_bar"], first)  # same seed ⇒ identical numbers
    bad = tmp_path / "bad.toml"
    bad.write_text("[study]\nsamples = 10\n")
    assert cli.main(["separation", "--config", str(bad), "--out", str(tmp_path / "x")]) == cli.EXIT_USER_ERROR
    assert "unknown keys" in capsys.readouterr().err


def test_averaged_descent_matches_direct_integration_of_eqs_1_and_2():
    """α_max(H) within 0.1°, β̄(H) within 0.5 %, time to height within 1 % (250 → 235 km)."""
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.15)))
    key = jax.random.PRNGKey(11)
    states = monte_carlo.sample_block(smp, key, 0, 4)
    # The studies' rows are `descent_outputs` on these draws at these heights; the drag-coupled
    # one shares its program with `_sharded_studies`.
    grid = dict(H0=250e3, H_end=235e3, dH=0.5e3, report_heights=(250e3,), progress=False)
    avg = monte_carlo.descent_study(SAT, smp, key, 4, **grid).samples
    article = monte_carlo.descent_study(SAT, smp, key, 4, coupling="article", **grid).samples
    heights = avg["heights"]
    article_error = 0.0
    alpha_dot0, omega_perp0 = motion.initial_rates(states.omega, states.phi0)
    R = SAT.Jx * states.omega[:, 0] / SAT.Jn
    G = R * jnp.cos(states.alpha0) + omega_perp0 * jnp.sin(states.alpha0)
    t1 = float(np.max(avg["time"][:, -1]))
    ts = jnp.linspace(0.0, t1, 40_001)
    y = integrate.simulate_descent(SAT, ATM, R, G, states.alpha0, alpha_dot0, 250e3, t1, save=integrate.SaveSeries(ts), rtol=1e-10, atol=1e-12, max_steps=2_000_000)
    ts = np.asarray(ts)
    for i in range(4):
        alpha, H = np.abs(np.asarray(y[0][i])), np.asarray(y[2][i])
        H_grid, t_grid = np.asarray(heights), np.asarray(avg["time"][i])
        # Time to height: where the integrated H(t) crosses each grid height.
        for j in (10, 20, 30):
            t_direct = np.interp(-H_grid[j], -H, ts)
            if H_grid[j] >= H[-1]:
                np.testing.assert_allclose(t_direct, t_grid[j], rtol=0.01)
        # α_max(H): the local maxima of the integrated α against the averaged α_max at their H.
        k = np.where((alpha[1:-1] > alpha[:-2]) & (alpha[1:-1] >= alpha[2:]))[0] + 1
        k = k[H[k] >= H_grid[-1]]  # only within the averaged grid (no extrapolation)
        assert k.size > 50
        predicted = np.interp(-H[k], -H_grid, np.asarray(avg["alpha_max"][i]))
        np.testing.assert_allclose(np.rad2deg(alpha[k]), np.rad2deg(predicted), atol=0.1)
        constant_J = np.interp(-H[k], -H_grid, np.asarray(article["alpha_max"][i]))
        article_error = max(article_error, np.max(np.abs(np.rad2deg(alpha[k] - constant_J))))
        # β̄(H): β(α(t)) averaged over 10 periods (between maxima, so sampling the window edges
        # costs ~Δt/(10 T)) against the averaged β̄ at the window's mid-height.
        beta_t = np.asarray(SAT.ballistic_coefficient(alpha))
        for k0, k1 in list(zip(k[:-10], k[10:]))[::20]:
            mean = np.trapezoid(beta_t[k0 : k1 + 1], ts[k0 : k1 + 1]) / (ts[k1] - ts[k0])
            h_mid = 0.5 * (H[k0] + H[k1])
            np.testing.assert_allclose(mean, np.interp(-h_mid, -H_grid, np.asarray(avg["beta_bar"][i])), rtol=0.005)
    # Holding J constant (the article) ignores that Ḣ ∝ β(α) correlates with the phase: over these
    # 15 km it is already off by more than the 0.1° the drag-coupled invariant achieves.
    assert article_error > 0.25


def test_multihost_workers_and_merge_equal_a_single_run(tmp_path, monkeypatch, capsys):
    """The examples/ script: two workers write disjoint blocks; a merge assembles them. Worker 0
    runs as its own process (the script as a user starts it); worker 1 and the merge run the same
    script in this process (`runpy`, as ``__main__``), so its study compiles once for them and for
    the single run it is compared with."""
    import runpy
    from pathlib import Path

    root = Path(__file__).parent.parent
    script = root / "examples" / "multihost_separation.py"
    # The checkout's package, whether or not (or wherever) it is installed.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    n = str(2 * monte_carlo.BLOCK + 10)
    ckpt = str(tmp_path / "ckpt")

    def in_process(*args):
        monkeypatch.setattr(sys, "argv", [str(script), *args])
        runpy.run_path(str(script), run_name="__main__")
        return capsys.readouterr().out

    run = subprocess.run([sys.executable, str(script), "--num-processes", "2", "--process-id", "0", "--n", n, "--checkpoint", ckpt],
                         capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    assert "process 0 of 2" in run.stdout
    assert len(list((tmp_path / "ckpt").glob("block_*.npz"))) == 2  # blocks 0 and 2
    assert "process 1 of 2" in in_process("--num-processes", "2", "--process-id", "1", "--n", n, "--checkpoint", ckpt)
    assert len(list((tmp_path / "ckpt").glob("block_*.npz"))) == 3
    assert "E[β̄]" in in_process("--merge", "--n", n, "--checkpoint", ckpt)
    merged = np.load(tmp_path / "ckpt" / "beta_bar.npy")
    smp = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)))
    single = monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(0), int(n), progress=False)
    np.testing.assert_array_equal(merged, single.samples["beta_bar"])
