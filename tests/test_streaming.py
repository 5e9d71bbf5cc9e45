"""Streamed statistics (`statistics.StreamingSummary`) and studies that keep no samples.

The references are numpy/scipy on all the samples at once; the studies run with a small BLOCK
(monkeypatched) so that a few thousand samples span several blocks.
"""

import json

import jax
import numpy as np
import pytest
from scipy import stats

from nanosat_jax import cli, monte_carlo, sampling, statistics
from nanosat_jax.presets import samsat_qb50_like

P = statistics.PERCENTILES
SAT = samsat_qb50_like()
SMP = sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(0.2)), alpha0_range=(0.0, np.deg2rad(20.0)))


def _half_bins(x, q, grid):
    """Half the larger width of the bins of the two order statistics numpy interpolates between
    for percentile q: the bound on a histogram percentile."""
    xs = np.sort(x)
    rank = np.asarray(q) / 100 * (xs.size - 1)
    k = np.floor(rank).astype(int)
    widths = [np.subtract(*grid.bounds(grid.index(xs[i])[0])[::-1]) for i in (k, np.minimum(k + 1, xs.size - 1))]
    return 0.5 * np.maximum(*widths)


def _stream(x, grid=None, sizes=(1, 7, 1000, 4096, 65536)):
    """x fed in blocks of uneven sizes (a one-sample block included)."""
    s = statistics.StreamingSummary(grid, x.shape[1:])
    start, i = 0, 0
    while start < x.shape[0]:
        stop = start + sizes[i % len(sizes)]
        s.add(x[start:stop])
        start, i = stop, i + 1
    return s


def test_streamed_moments_equal_numpy_and_scipy():
    rng = np.random.default_rng(1)
    # Offset far from zero: a naive sum of squares would lose ~8 digits here; the merge must not.
    x = 1e4 + rng.gamma(2.0, 1.5, 200_003)
    r = _stream(x, statistics.HistogramGrid.linear(1e4, 1e4 + 100, 0.01)).summary()
    np.testing.assert_allclose(r["mean"], x.mean(), rtol=1e-12)
    np.testing.assert_allclose(r["std"], x.std(ddof=1), rtol=1e-12)
    np.testing.assert_allclose(r["skewness"], stats.skew(x), rtol=1e-9)
    np.testing.assert_allclose(r["excess_kurtosis"], stats.kurtosis(x), rtol=1e-9)
    assert (r["min"], r["max"], r["count"], r["finite"]) == (x.min(), x.max(), x.size, x.size)
    cols = rng.normal(3.0, [1.0, 2.0, 1e-3], size=(50_001, 3))
    v = _stream(cols)
    np.testing.assert_allclose(v.mean, cols.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(v.std, cols.std(axis=0, ddof=1), rtol=1e-12)


def test_non_finite_values_are_counted_but_not_used():
    x = np.random.default_rng(2).normal(size=10_000)
    x[::97] = np.nan
    x[5] = np.inf
    r = _stream(x, statistics.HistogramGrid.linear(-10, 10, 1e-3)).summary()
    ok = x[np.isfinite(x)]
    assert r["count"] == x.size and r["finite"] == ok.size
    np.testing.assert_allclose([r["mean"], r["std"]], [ok.mean(), ok.std(ddof=1)], rtol=1e-12)


def test_block_statistics_under_jit_with_a_valid_mask_equal_numpy():
    """The in-program path (`block_statistics` on traced JAX arrays, padding rows masked out)
    against numpy and np.histogram on the valid finite rows alone."""
    rng = np.random.default_rng(3)
    x = rng.lognormal(0.0, 1.0, 5000)
    x[::101] = np.nan
    valid = np.arange(x.size) < 4321
    grid = statistics.HistogramGrid.linear(0.5, 5.0, 0.01)
    b = jax.jit(lambda x, v: statistics.block_statistics(x, v, grid))(jax.numpy.asarray(x), jax.numpy.asarray(valid))
    ok = x[valid & np.isfinite(x)]
    assert int(b["count"]) == valid.sum() and float(b["finite"]) == ok.size
    np.testing.assert_allclose(b["mean"], ok.mean(), rtol=1e-13)
    np.testing.assert_allclose([b["m2"], b["m3"], b["m4"]], [np.sum((ok - ok.mean()) ** k) for k in (2, 3, 4)], rtol=1e-11)
    assert (float(b["min"]), float(b["max"])) == (ok.min(), ok.max())
    # A value outside the grid is counted in the nearest end bin (and in ``outside``).
    expected, _ = np.histogram(ok, bins=grid.bins, range=(grid.lo, grid.hi))
    expected[0] += np.count_nonzero(ok < grid.lo)
    expected[-1] += np.count_nonzero(ok > grid.hi)
    np.testing.assert_array_equal(b["histogram"], expected)
    assert int(b["outside"]) == np.count_nonzero((ok < grid.lo) | (ok > grid.hi))


@pytest.mark.parametrize("law", ["uniform", "lognormal"])
def test_histogram_percentiles_within_half_a_bin_of_numpy(law):
    rng = np.random.default_rng(3)
    if law == "uniform":
        x, grid = rng.uniform(0, 180, 300_000), monte_carlo.ALPHA_GRID
    else:
        x, grid = rng.lognormal(12.0, 2.0, 300_000), monte_carlo.TIME_GRID
    s = _stream(x, grid)
    q = np.linspace(0, 100, 401)
    exact = np.percentile(x, q)
    assert np.all(np.abs(s.percentile(q) - exact) <= _half_bins(x, q, grid) * (1 + 1e-12))
    assert s.percentile([0])[0] == x.min() and s.percentile([100])[0] == x.max()


def test_histogram_percentiles_exact_for_values_at_bin_centres():
    # Every order statistic at its bin's centre: the interpolation must then give numpy's value.
    grid = statistics.HistogramGrid.linear(0.0, 10.0, 0.5)
    x = np.random.default_rng(4).integers(0, 20, 5_001) * 0.5 + 0.25
    q = np.array([0.3, 1, 12.5, 50, 77.7, 99, 99.9])
    np.testing.assert_allclose(_stream(x, grid).percentile(q), np.percentile(x, q), rtol=0, atol=1e-12)


def test_grid_bins_and_bad_grids():
    assert monte_carlo.ALPHA_GRID.bins == 18_000
    g = monte_carlo.TIME_GRID
    lo, hi = g.bounds(np.arange(g.bins))
    np.testing.assert_allclose(lo[1:], hi[:-1], rtol=1e-12)
    assert lo[0] == 0.0 and hi[-1] >= 1e12 and np.allclose(hi[2:] / lo[2:], 1 + 1e-4, rtol=1e-12, atol=0)
    for bad in (lambda: statistics.HistogramGrid.linear(1, 0, 0.1), lambda: statistics.HistogramGrid.log(0, 1, 1.1),
                lambda: statistics.HistogramGrid.log(1, 10, 1.0)):
        with pytest.raises(ValueError):
            bad()


@pytest.fixture
def small_blocks(monkeypatch):
    monkeypatch.setattr(monte_carlo, "BLOCK", 1024)


def test_separation_keep_nothing_streams_the_summary_of_the_kept_samples(small_blocks):
    key, n = jax.random.PRNGKey(5), 2_500  # three blocks of 1024
    full = monte_carlo.separation_study(SAT, SMP, key, n, progress=False)
    assert set(full.samples) == set(monte_carlo.OUTPUT_NAMES) - {"time", "lifetime"}  # as OUTPUT_NAMES says
    streamed = monte_carlo.separation_study(SAT, SMP, key, n, progress=False, keep=())
    assert dict(streamed.samples) == {} and streamed.provenance["inputs"]["kept_samples"] == []
    assert full.samples["converged"].all() and streamed.summary["solver"]["unconverged_samples"] == 0
    alpha, beta = np.rad2deg(full.samples["alpha_max"]), full.samples["beta_bar"]
    for s, x in ((streamed.summary["alpha_max"], alpha), (streamed.summary["beta_bar"], beta)):
        np.testing.assert_allclose([s["mean"], s["std"]], [x.mean(), x.std(ddof=1)], rtol=1e-12)
        np.testing.assert_allclose([s["skewness"], s["excess_kurtosis"]], [stats.skew(x), stats.kurtosis(x)], rtol=1e-9)
        assert "histogram" in s["method"]["percentiles"]
    half_beta = 0.5 * monte_carlo.beta_grid(SAT).step
    for p in P:
        assert abs(streamed.summary["alpha_max"]["percentiles"][str(p)] - np.percentile(alpha, p)) <= 0.005 * (1 + 1e-9)
        assert abs(streamed.summary["beta_bar"]["percentiles"][str(p)] - np.percentile(beta, p)) <= half_beta * (1 + 1e-9)
        assert full.summary["alpha_max"]["percentiles"][str(p)] == np.percentile(alpha, p)  # kept: exact
    assert streamed.summary["fraction_not_stabilized"] == np.mean(~full.samples["stabilized"])
    for x, prob in streamed.summary["probability_alpha_max_above_deg"].items():
        assert prob == np.mean(alpha > float(x))
    assert "exact" in full.summary["alpha_max"]["method"]["percentiles"]
    only = monte_carlo.separation_study(SAT, SMP, key, n, progress=False, keep=("alpha_max",))
    assert list(only.samples) == ["alpha_max"]
    np.testing.assert_array_equal(only.samples["alpha_max"], full.samples["alpha_max"])


def test_descent_keep_nothing_streams_times_and_mean_beta_by_height(small_blocks):
    key, n = jax.random.PRNGKey(6), 1_500
    kw = dict(H0=380e3, H_end=370e3, dH=5e3, report_heights=(380e3, 375e3), progress=False)
    full = monte_carlo.descent_study(SAT, SMP, key, n, **kw)
    assert set(full.samples) - {"heights"} == {"alpha_max", "beta_bar", "time", "stabilized", "lifetime", "converged"}
    streamed = monte_carlo.descent_study(SAT, SMP, key, n, keep=(), **kw)
    assert set(streamed.samples) == {"heights"}
    assert full.samples["converged"].all() and streamed.summary["solver"]["unconverged_samples"] == 0
    np.testing.assert_allclose(streamed.summary["mean_beta_bar_vs_height"]["mean"], full.samples["beta_bar"].mean(axis=0), rtol=1e-12)
    life, s = full.samples["lifetime"], streamed.summary["lifetime_to_H_end"]
    np.testing.assert_allclose([s["mean"], s["std"]], [life.mean(), life.std(ddof=1)], rtol=1e-12)
    for p in P:
        assert abs(s["percentiles"][str(p)] - np.percentile(life, p)) <= _half_bins(life, p, monte_carlo.TIME_GRID) * (1 + 1e-12)
    at = streamed.summary["at_height"]["380km"]["time_to_height"]
    assert at["percentiles"]["50"] == 0.0 and at["max"] == 0.0  # the separation height itself
    a375 = np.rad2deg(full.samples["alpha_max"][:, 1])
    np.testing.assert_allclose(streamed.summary["at_height"]["375km"]["alpha_max"]["mean"], a375.mean(), rtol=1e-12)


def test_bad_keep_lists_and_the_sample_bound(small_blocks, compilations):
    key = jax.random.PRNGKey(7)
    with pytest.raises(ValueError, match="keep must be"):
        monte_carlo.separation_study(SAT, SMP, key, 10, progress=False, keep="alpha_max")
    # Unknown names are refused before a block is compiled; which names exist depends on the
    # study (lifetime: descent only) and on the model (full_alpha_max: with a full model only).
    kw = dict(H0=380e3, H_end=370e3, dH=5e3, report_heights=(370e3,), progress=False)
    with compilations() as compiled:
        with pytest.raises(ValueError, match=r"keep names \['alpha_mx'\]"):
            monte_carlo.separation_study(SAT, SMP, key, 10, progress=False, keep=("alpha_max", "alpha_mx"))
        with pytest.raises(ValueError, match=r"keep names \['lifetime'\]"):
            monte_carlo.separation_study(SAT, SMP, key, 10, progress=False, keep=("lifetime",))
        with pytest.raises(ValueError, match=r"keep names \['full_alpha_max'\]"):
            monte_carlo.descent_study(SAT, SMP, key, 10, keep=("lifetime", "full_alpha_max"), **kw)
    assert [c for c in compiled if "_evaluate_block" in c] == []
    with pytest.raises(ValueError, match="max_samples"):
        monte_carlo.separation_study(SAT, SMP, key, 20, progress=False, max_samples=10)
    # Nothing kept, nothing held: the bound on held samples does not apply.
    assert monte_carlo.separation_study(SAT, SMP, key, 20, progress=False, max_samples=10, keep=()).summary["alpha_max"]["count"] == 20


def test_cli_no_samples_writes_only_the_streamed_summary(tmp_path, small_blocks):
    cfg = tmp_path / "c.toml"
    # SMP and small blocks: the keep=() study of the tests above, so they share one compiled program.
    cfg.write_text("[study]\nn = 300\n[sampler]\nsigma_deg_s = 0.2\nalpha0_range_deg = [0.0, 20.0]\n")
    out = tmp_path / "out"
    assert cli.main(["separation", "--config", str(cfg), "--out", str(out), "--quiet", "--no-samples"]) == 0
    assert {p.name for p in out.iterdir() if p.is_file() and not p.name.startswith(".")} == {"summary.json"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["alpha_max"]["count"] == 300
    assert "histogram" in summary["summary"]["alpha_max"]["method"]["percentiles"]
