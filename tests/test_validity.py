"""Where the closed form holds: the validity map, the warnings of the closed-form studies, the CLI."""

import json
import warnings

import jax
import numpy as np
import pytest
from scipy import stats

import nanosat_jax as nj
from nanosat_jax import cli, full_model, validity
from nanosat_jax.presets import samsat_qb50_like

SAT = samsat_qb50_like()
ATM = nj.USSA76()


def test_ks_distance_against_scipy():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=300), rng.normal(0.2, 1.1, size=211)
    np.testing.assert_allclose(validity.ks_distance(x, y), stats.ks_2samp(x, y).statistic, rtol=1e-12)


def test_ratio_is_abs_a_over_n_squared():
    a = float(SAT.restoring_coefficient(320e3, ATM))
    n = np.sqrt(nj.constants.MU_EARTH / (nj.constants.R_EARTH + 320e3) ** 3)
    np.testing.assert_allclose(validity.ratio(SAT, 320e3, ATM), abs(a) / n**2, rtol=1e-14)


@pytest.fixture(scope="module")
def small_map():
    model = full_model.FullModel(orbits=3.0, step=0.3)
    return validity.validity_map(SAT, jax.random.key(0), (380e3, 250e3), (0.05,), 48, model=model, progress=False)


def test_a_second_map_compiles_nothing_and_repeats_the_first(small_map, compilations):
    """Same key, same table; the closed form's and the full model's programs are the module's,
    so a second map (as a user's next call) compiles nothing."""
    model = full_model.FullModel(orbits=3.0, step=0.3)
    with compilations() as compiled:
        again = validity.validity_map(SAT, jax.random.key(0), (380e3, 250e3), (0.05,), 48, model=model, progress=False)
    assert compiled == []
    assert again.table == small_map.table


def test_warnings_appear_where_the_map_says(small_map):
    """At 380 km (|a|/n² ≈ 3) the map shows the closed form off by more than the tolerance in p90
    and the closed-form study warns; at 250 km (≈ 43) both are quiet."""
    at = {p["H_m"]: p for p in small_map.table}
    assert abs(at[380e3]["delta_p90_deg"]) > validity.TOLERANCE_DEG
    assert at[380e3]["delta_mean_deg"] > validity.TOLERANCE_DEG  # the full model swings wider
    assert abs(at[250e3]["delta_p90_deg"]) < validity.TOLERANCE_DEG
    assert at[380e3]["ks"] > at[250e3]["ks"]
    assert small_map.threshold() == pytest.approx(at[380e3]["ratio"])
    assert at[380e3]["ratio"] < validity.MIN_RATIO < at[250e3]["ratio"]
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.05)))
    for H, expect in ((380e3, True), (250e3, False)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = nj.separation_study(SAT, sampler, jax.random.key(0), n=64, H=H, progress=False)
        said = [w for w in caught if "|a|/n²" in str(w.message)]
        assert bool(said) == expect and ("warning" in res.summary["validity"]) == expect
        assert res.summary["validity"]["abs_a_over_n2"] == pytest.approx(validity.ratio(SAT, H, ATM))
    # The full model never warns. (The study of test_cli_separation_full_model: key, n and model
    # as the CLI's, so the two share one compiled program.)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = nj.separation_study(SAT, sampler, jax.random.PRNGKey(0), n=8, H=380e3, progress=False,
                                  model=full_model.FullModel(orbits=0.5))
    assert "warning" not in res.summary["validity"]


def test_map_figure_and_save(small_map, tmp_path):
    from nanosat_jax import figures

    fig = figures.validity_map(small_map.table, 1.0, validity.MIN_RATIO)
    assert len(fig.axes) == 2
    saved = json.loads(small_map.save(tmp_path).read_text())
    assert saved["table"] == small_map.table and saved["provenance"]["inputs"]["study"] == "validity"


def test_cli_validity(tmp_path, capsys):
    out = tmp_path / "v"
    # n as small_map's: the closed form's program is shared with it.
    rc = cli.main(["validity", "--out", str(out), "--n", "48", "--orbits", "0.5", "--heights-km", "380", "250",
                   "--sigmas-deg", "0.05", "--quiet"])
    assert rc == 0
    data = json.loads((out / "summary.json").read_text())
    assert len(data["table"]) == 2 and (out / "validity.png").stat().st_size > 0
    assert "|a|/n²" in capsys.readouterr().out
    # A second run refuses to overwrite; a bad σ is one line and exit 2.
    assert cli.main(["validity", "--out", str(out), "--n", "8", "--quiet"]) == 2
    assert cli.main(["validity", "--out", str(tmp_path / "w"), "--sigmas-deg", "-1", "--quiet"]) == 2
    assert "error: " in capsys.readouterr().err


def test_cli_separation_full_model(tmp_path):
    out = tmp_path / "s"
    config = tmp_path / "c.toml"
    config.write_text("[study]\nn = 8\n")
    rc = cli.main(["separation", "--config", str(config), "--out", str(out), "--model", "full", "--orbits", "0.5", "--quiet"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["provenance"]["inputs"]["model"]["orbits"] == 0.5
    assert "warning" not in summary["summary"]["validity"]


def test_cli_study_of_a_cad_model(tmp_path):
    """[satellite] mesh: the shipped 3U OBJ with its centre of mass 2 cm ahead is the box satellite
    (m0 = −2Δ/l of the box primitive) in a CLI study."""
    from pathlib import Path

    obj = Path(__file__).parent.parent / "examples" / "meshes" / "cubesat_3u.obj"
    config = tmp_path / "c.toml"
    config.write_text(f'[satellite]\nmesh = {{ file = "{obj}", units = "mm", axis = "z", mass = 4.0, '
                      'center_of_mass = [0.02, 0.0, 0.0] }\n[study]\nn = 16\naltitude_km = 250.0\n'
                      '[descent]\nH_end_km = 240.0\ndH_km = 10.0\nreport_heights_km = [250, 240]\n')
    out = tmp_path / "s"
    assert cli.main(["separation", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    sat = json.loads((out / "summary.json").read_text())["provenance"]["inputs"]["satellite"]
    np.testing.assert_allclose(sat["m0"], -2 * 0.02 / 0.3405, rtol=1e-6)
    np.testing.assert_allclose(sat["mass"], 4.0)
    config.write_text(f'[satellite]\nmesh = {{ file = "{tmp_path / "missing.stl"}", mass = 4.0 }}\n')
    assert cli.main(["separation", "--config", str(config), "--out", str(tmp_path / "t"), "--quiet"]) == 2
