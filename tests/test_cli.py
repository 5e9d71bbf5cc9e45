"""The command line in-process (`cli.main`): one-line errors before any computation, safe outputs,
resumed runs. Tiny n; the compiled block functions are shared by all tests of the module."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nanosat_jax
from nanosat_jax import cli

SMALL = "[study]\nn = 200\n"
DESCENT = "[study]\nn = 40\n[descent]\nH_end_km = 370.0\ndH_km = 5.0\nreport_heights_km = [380.0, 375.0]\n"


def _config(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _error_line(capsys):
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err, "no error message"
    assert err[-1].startswith("error: ")
    assert not any("Traceback" in ln for ln in err)
    return err[-1]


@pytest.mark.parametrize(
    "text, key",
    [
        ('[study]\nn = "100"\n', "[study] n"),
        ("[study]\nn = true\n", "[study] n"),
        ("[study]\nseed = 1.5\n", "[study] seed"),
        ("[descent]\ndH_km = 0\n", "[descent] dH_km"),
        ("[figures]\nsigmas_deg_s = []\n", "[figures] sigmas_deg_s"),
        ("[study]\naltitude_km = 1200.0\n", "[study] altitude_km"),
        ("[sampler]\nalpha0_deg = 180.0\n", "[sampler] alpha0_deg"),
        ('[atmosphere]\nmodel = "NRLMSIS"\nf107 = 1e6\nf107a = 150\nap = 15\n', "[atmosphere] f107"),
        ("[study\nn = 1\n", "not valid TOML"),
        ("[stdy]\nn = 1\n", "unknown config section"),
    ],
)
def test_config_errors_are_one_line_and_leave_nothing(tmp_path, capsys, text, key):
    out = tmp_path / "out"
    rc = cli.main(["separation", "--config", _config(tmp_path, text), "--out", str(out), "--quiet"])
    assert rc == cli.EXIT_USER_ERROR
    assert key in _error_line(capsys)
    assert not out.exists()  # validated before the output folder (or a checkpoint stamp) is made


def test_missing_config_and_bad_out(tmp_path, capsys):
    assert cli.main(["descent", "--config", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in _error_line(capsys)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert cli.main(["separation", "--out", str(blocker), "--quiet"]) == 2
    assert "not a folder" in _error_line(capsys)
    assert cli.main(["separation", "--out", str(blocker / "sub"), "--quiet"]) == 2
    assert "not writable" in _error_line(capsys)


@pytest.mark.parametrize(
    "argv, what",
    [
        (["--alpha0-deg", "200"], "--alpha0-deg"),
        (["--sigma-deg", "0"], "--sigma-deg"),
        (["--altitude-km", "2000"], "--altitude-km"),
        (["--samples", "0"], "--samples"),
        (["--samples", str(10**12)], "--samples"),
    ],
)
def test_demo_refuses_bad_arguments_before_integrating(tmp_path, capsys, argv, what):
    out = tmp_path / "demo"
    assert cli.main(["demo", *argv, "--out", str(out), "--quiet"]) == 2
    assert what in _error_line(capsys)
    assert not out.exists()


def test_demo_refuses_an_output_file_before_integrating(tmp_path, capsys):
    blocker = tmp_path / "demo_out"
    blocker.write_text("mine")
    assert cli.main(["demo", "--samples", "2", "--out", str(blocker), "--quiet"]) == 2
    assert "not a folder" in _error_line(capsys)
    assert blocker.read_text() == "mine"


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(ValueError, match=r"\[study\] n"):
        cli.main(["separation", "--config", _config(tmp_path, "[study]\nn = 0\n"), "--out", str(tmp_path / "o"), "--debug"])


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def test_separation_results_refusals_force_and_resume(tmp_path, capsys, file_size_limit):
    cfg = _config(tmp_path, SMALL)
    out = tmp_path / "sep"
    assert cli.main(["separation", "--config", cfg, "--out", str(out), "--quiet"]) == 0
    first = _summary(out)
    with np.load(out / "samples.npz") as data:
        samples = {k: data[k] for k in data.files}
    units = json.loads(str(samples.pop("units")))
    assert units["alpha_max"] == "rad" and first["units"] == units
    assert samples["alpha_max"].shape == (200,) and first["provenance"]["resumed_blocks"] == 0
    assert first["provenance"]["versions"]["jaxlib"] and "argv" in first["provenance"]
    # A committed result is refused; --force recomputes nothing (the checkpoint is reused).
    assert cli.main(["separation", "--config", cfg, "--out", str(out), "--quiet"]) == 2
    assert "already holds results" in _error_line(capsys)
    assert cli.main(["separation", "--config", cfg, "--out", str(out), "--quiet", "--force"]) == 0
    assert _summary(out)["provenance"]["resumed_blocks"] == 1

    # Disk full while writing the samples: an error line, the checkpoint intact, and the rerun
    # (no --force needed: nothing was committed) resumes to the same numbers.
    file_size_limit(4096)  # below the samples file (800 samples), above what is written before it
    code = cli.main(["separation", "--config", cfg, "--out", str(out), "--quiet", "--force"])
    file_size_limit.lift()
    assert code == 2
    assert "File too large" in _error_line(capsys)
    assert not (out / "summary.json").exists()
    assert cli.main(["separation", "--config", cfg, "--out", str(out), "--quiet"]) == 0
    with np.load(out / "samples.npz") as data:
        np.testing.assert_array_equal(data["alpha_max"], samples["alpha_max"])
    assert _summary(out)["provenance"]["resumed_blocks"] == 1

    # Another study into the same folder: its checkpoints are refused, --force discards only them.
    note = out / "checkpoints" / "separation" / "notes.txt"
    note.write_text("mine")
    other = _config(tmp_path, "[study]\nn = 200\n[sampler]\nsigma_deg_s = 0.05\n", "other.toml")
    (out / "summary.json").unlink()
    assert cli.main(["separation", "--config", other, "--out", str(out), "--quiet"]) == 2
    assert "another study" in _error_line(capsys)
    assert cli.main(["separation", "--config", other, "--out", str(out), "--quiet", "--force"]) == 0
    assert note.read_text() == "mine"
    with np.load(out / "samples.npz") as data:
        assert not np.array_equal(data["alpha_max"], samples["alpha_max"])


def test_users_files_are_never_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "alpha_max.png").write_bytes(b"my own figure")
    cfg = _config(tmp_path, SMALL)
    assert cli.main(["separation", "--config", cfg, "--out", str(out), "--quiet"]) == 2
    assert "alpha_max.png exists and was not written by nanosat_jax" in _error_line(capsys)
    assert (out / "alpha_max.png").read_bytes() == b"my own figure"
    assert not (out / "checkpoints").exists()


def test_descent_and_figures_commands(tmp_path):
    cfg = _config(tmp_path, DESCENT)
    out = tmp_path / "desc"
    assert cli.main(["descent", "--config", cfg, "--out", str(out), "--quiet"]) == 0
    with np.load(out / "samples.npz") as data:
        units = json.loads(str(data["units"]))
        heights = data["heights"]
    np.testing.assert_array_equal(heights, [380e3, 375e3, 370e3])
    assert units["time"] == "s" and units["heights"] == "m" and units["lifetime"] == "s"
    cfg = _config(tmp_path, DESCENT + "[figures]\nsigmas_deg_s = [0.1, 0.2]\n", "fig.toml")
    out = tmp_path / "figs"
    assert cli.main(["figures", "--config", cfg, "--out", str(out), "--quiet"]) == 0
    assert {p.name for p in out.glob("*.png")} == {"figure1.png", "figure2.png", "figure3.png", "lifetime.png"}
    with np.load(out / "samples.npz") as data:
        assert data["beta_bar_sigma_0.1"].shape == (40, 3)
        assert json.loads(str(data["units"]))["beta_bar_sigma_0.2"] == "m^2/kg"


def _separation_process(tmp_path, cache: Path, *flags):
    """``nanosat-jax separation`` in a fresh process (the cache is opened once per process)."""
    root = str(Path(nanosat_jax.__file__).resolve().parents[1])
    env = {**os.environ, "NANOSAT_JAX_CACHE": str(cache), "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    argv = ["separation", "--config", _config(tmp_path, SMALL), "--out", str(tmp_path / f"{cache.name}_out"), "--quiet", *flags]
    done = subprocess.run([sys.executable, "-m", "nanosat_jax.cli", *argv], env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr


def test_compilation_cache_is_written_by_default_and_not_with_no_cache(tmp_path):
    on, off = tmp_path / "cache_on", tmp_path / "cache_off"
    _separation_process(tmp_path, on)
    assert on.is_dir() and any(p.name.endswith("-cache") for p in on.iterdir())
    _separation_process(tmp_path, off, "--no-cache", "--devices", "1")
    assert not off.exists() or not any(off.iterdir())
    # One device per core by default (each takes its share of a block), one with --devices 1:
    # the same numbers to rounding.
    runs = {}
    for name in ("cache_on", "cache_off"):
        devices = json.loads((tmp_path / f"{name}_out" / "summary.json").read_text())["provenance"]["devices"]
        with np.load(tmp_path / f"{name}_out" / "samples.npz") as data:
            runs[name] = (devices, data["alpha_max"], data["beta_bar"])
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        assert len(runs["cache_on"][0]) == cli.usable_cores() and len(runs["cache_off"][0]) == 1
    for i in (1, 2):
        np.testing.assert_allclose(runs["cache_on"][i], runs["cache_off"][i], rtol=1e-13, atol=0)


def test_devices_must_be_a_count(capsys):
    assert cli.main(["separation", "--devices", "-2", "--out", "unused"]) == cli.EXIT_USER_ERROR
    assert "--devices must be 0 (one per core) or a positive count, got -2" in capsys.readouterr().err


class _Captured(Exception):
    """Stops a study at its start, carrying the arguments the command line passed it."""


def test_panel_moment_from_the_command_line(tmp_path, capsys, monkeypatch):
    """``--aero panels`` asks for the full model, and builds the panel moment of the config's geometry."""
    from nanosat_jax import aero, geometry, monte_carlo

    assert cli.main(["separation", "--aero", "panels", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert "--aero panels needs --model full" in _error_line(capsys)

    def study(*args, **kwargs):
        raise _Captured(kwargs)

    monkeypatch.setattr(monte_carlo, "separation_study", study)
    argv = ["separation", "--model", "full", "--aero", "panels", "--orbits", "1", "--quiet"]
    with pytest.raises(_Captured) as captured:
        cli.main([*argv, "--aero-degree", "4", "--out", str(tmp_path / "b"), "--debug"])
    model = captured.value.args[0]["model"]
    assert model.aerodynamics == "panels" and model.step == 0.1 and model.orbits == 1.0
    # The field is the preset box's: its fit reproduces the panel model's moment within the
    # reported fit error at directions off the fit nodes.
    geo = geometry.box(0.34, 0.1, 2.0, 0.034)
    rng = np.random.default_rng(3)
    alpha, phi = rng.uniform(0.05, np.pi - 0.05, 8), rng.uniform(0, 2 * np.pi, 8)
    direct = np.asarray(aero.coefficients(geo, alpha, phi, aero.FlowModel()).moment)
    fitted = np.asarray(model.moment(aero.flow_direction(alpha, phi)))
    assert np.max(np.abs(fitted - direct)) <= float(model.moment.fit_error) * 1.01
    assert cli.main([*argv, "--aero-degree", "1", "--out", str(tmp_path / "c")]) == 2
    assert "--aero-degree" in _error_line(capsys)
