"""Checkpoints and result files under faults: interruption, full disk, corrupt/swapped/foreign blocks.

BLOCK is patched down to 256 samples so that a study of a few blocks costs milliseconds; the
block function is the real `separation_outputs`, compiled once for the module.
"""

import errno
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nanosat_jax import _io, monte_carlo, sampling
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.presets import samsat_qb50_like

SAT, ATM = samsat_qb50_like(), USSA76()
SMALL = 256
N = 3 * SMALL + 10  # four blocks, the last one short
KEY = jax.random.PRNGKey(3)
ARGS = (SAT, jnp.asarray(380e3), ATM, None)


@pytest.fixture(autouse=True)
def small_blocks(monkeypatch):
    monkeypatch.setattr(monte_carlo, "BLOCK", SMALL)


def _sampler(sigma_deg):
    return sampling.SeparationSampler(sampling.NormalRates.article(np.deg2rad(sigma_deg)))


def _run(d, sigma=0.2, **kw):
    return monte_carlo.run_chunks(monte_carlo.separation_outputs, ARGS, _sampler(sigma), KEY, N, progress=False, checkpoint_dir=d, **kw)


def _result(sigma):
    """A `StudyResult` of the module's block function at σ (deg/s), without checkpoints: the
    program `_run` compiles, not a study's (the result files do not depend on what made them)."""
    samples = monte_carlo.run_chunks(monte_carlo.separation_outputs, ARGS, _sampler(sigma), KEY, N, progress=False)
    return monte_carlo.StudyResult(samples, {"count": N}, {"inputs": {"sigma_deg_s": sigma}})


@pytest.fixture(scope="module")
def reference():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(monte_carlo, "BLOCK", SMALL)
        return dict(monte_carlo.run_chunks(monte_carlo.separation_outputs, ARGS, _sampler(0.2), KEY, N, progress=False))


def _assert_equal(a, b):
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


class _Interrupt:
    """``on_block`` hook that raises KeyboardInterrupt at its call ``at`` (after that block was
    checkpointed: run_chunks saves a block before handing it on)."""

    def __init__(self, at):
        self.calls, self.at = 0, at

    def __call__(self, part):
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt("simulated interruption")
        return part


def test_interrupted_run_resumes_to_identical_numbers(tmp_path, reference):
    # The reference is a run without checkpoints; independent of them by construction.
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, on_block=_Interrupt(at=3))
    assert len(list(tmp_path.glob("block_*.npz"))) == 3
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind
    resumed = _run(tmp_path)
    assert resumed.resumed_blocks == 3  # of 4: only the missing block was computed
    _assert_equal(resumed, reference)


def test_other_study_refuses_the_folder_and_force_clears_only_checkpoints(tmp_path, reference):
    _run(tmp_path, sigma=0.2)
    (tmp_path / "notes.txt").write_text("the user's own file")
    with pytest.raises(_io.CheckpointMismatch, match="another study.*sampler"):
        _run(tmp_path, sigma=0.05)
    # Through the study API too (the σ = 0.05 study must not get the σ = 0.2 numbers).
    with pytest.raises(ValueError, match="another study"):
        monte_carlo.separation_study(SAT, _sampler(0.05), KEY, N, progress=False, checkpoint_dir=tmp_path)
    other = _run(tmp_path, sigma=0.05, discard_checkpoints=True)
    assert (tmp_path / "notes.txt").read_text() == "the user's own file"
    fresh = monte_carlo.run_chunks(monte_carlo.separation_outputs, ARGS, _sampler(0.05), KEY, N, progress=False)
    _assert_equal(other, fresh)
    assert not np.array_equal(other["alpha_max"], reference["alpha_max"])


def test_a_stamp_without_blocks_is_taken_over(tmp_path, reference):
    _io.CheckpointStore(tmp_path, {"some": "failed run"})
    assert (tmp_path / "stamp.json").exists() and not list(tmp_path.glob("block_*"))
    _assert_equal(_run(tmp_path), reference)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "swapped", "foreign", "mis-sized", "unchecksummed"])
def test_bad_block_is_named_and_recomputed(tmp_path, damage, reference):
    d = tmp_path / "study"
    _run(d)
    target = d / f"block_{1:06d}_{SMALL}.npz"
    if damage == "garbage":
        target.write_bytes(b"not a zip file at all")
    elif damage == "truncated":
        target.write_bytes(target.read_bytes()[:500])
    elif damage == "swapped":
        shutil.copy(d / f"block_{0:06d}_{SMALL}.npz", target)
    elif damage == "foreign":
        other = tmp_path / "other"
        _run(other, sigma=0.05)
        shutil.copy(other / target.name, target)
    elif damage == "mis-sized":
        # A block written by this very study but with the arrays of a shorter batch.
        store = _io.CheckpointStore(d, json.loads((d / "stamp.json").read_text()))
        short = {k: v[:10] for k, v in reference.items()}
        store.save(1, SMALL, short)
    elif damage == "unchecksummed":
        with np.load(target) as data:
            plain = {k: data[k] for k in data.files if not k.startswith("__")}
        np.savez(target, **{**plain, "beta_bar": plain["beta_bar"] * 0 - 1.0})
    with pytest.warns(_io.CheckpointWarning, match=f"{target.name}.*recomputing"):
        out = _run(d)
    _assert_equal(out, reference)
    assert out.resumed_blocks == 3
    # The recomputed block was saved again, valid: the next run reads all four.
    assert _run(d).resumed_blocks == 4


def test_a_valid_block_is_read_back_not_recomputed(tmp_path, reference):
    _run(tmp_path)
    store = _io.CheckpointStore(tmp_path, json.loads((tmp_path / "stamp.json").read_text()))
    marked = store.load(0, SMALL)
    marked["beta_bar"] = marked["beta_bar"] * 0 - 1.0
    store.save(0, SMALL, marked)
    out = _run(tmp_path)
    assert np.all(out["beta_bar"][:SMALL] == -1.0)
    np.testing.assert_array_equal(out["beta_bar"][SMALL:], reference["beta_bar"][SMALL:])


FULL = 1024
"""The file size (bytes) at which the simulated disk is full: below every block and sample file."""


class _DiskFullAfter:
    """``on_block`` hook that fills the disk (`file_size_limit`) once ``at`` blocks were checkpointed."""

    def __init__(self, at, limit):
        self.calls, self.at, self.limit = 0, at, limit

    def __call__(self, part):
        self.calls += 1
        if self.calls == self.at:
            self.limit(FULL)
        return part


def test_disk_full_while_checkpointing_keeps_previous_blocks(tmp_path, reference, file_size_limit):
    with pytest.raises(OSError) as err:
        _run(tmp_path, on_block=_DiskFullAfter(2, file_size_limit))
    file_size_limit.lift()
    assert err.value.errno == errno.EFBIG  # the kernel's, for a file that cannot grow
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("block")) == [
        f"block_{0:06d}_{SMALL}.npz", f"block_{1:06d}_{SMALL}.npz"
    ]
    assert not list(tmp_path.glob(".*.tmp"))  # the part of block 2 that was written is gone
    out = _run(tmp_path)
    _assert_equal(out, reference)
    assert out.resumed_blocks == 2


def test_study_result_save_disk_full_leaves_previous_result(tmp_path, file_size_limit):
    res = _result(0.2)
    res.save(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    res2 = _result(0.1)
    file_size_limit(FULL)
    with pytest.raises(OSError) as err:
        res2.save(tmp_path, force=True)
    file_size_limit.lift()
    assert err.value.errno == errno.EFBIG
    # The old samples are intact; the old summary (commit marker) was withdrawn first, so the
    # folder never pairs the old summary with other samples.
    assert (tmp_path / "samples.npz").read_bytes() == before["samples.npz"]
    assert not (tmp_path / "summary.json").exists()
    assert not list(tmp_path.glob(".*.tmp"))
    res2.save(tmp_path)  # no force needed: the folder holds no committed result
    with np.load(tmp_path / "samples.npz") as data:
        np.testing.assert_array_equal(data["alpha_max"], res2.samples["alpha_max"])
        units = json.loads(str(data["units"]))
    assert units["alpha_max"] == "rad" and units["beta_bar"] == "m^2/kg" and units["stabilized"] == "bool"
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["units"] == units and saved["provenance"]["resumed_blocks"] == 0


def test_save_never_overwrites_a_users_file_without_force(tmp_path):
    res = _result(0.2)
    mine = tmp_path / "samples.npz"
    mine.write_bytes(b"the user's own data")
    with pytest.raises(FileExistsError, match="not written by nanosat_jax"):
        res.save(tmp_path)
    assert mine.read_bytes() == b"the user's own data"
    res.save(tmp_path, force=True)
    # A result file the user changed afterwards is theirs now.
    res.save(tmp_path, force=True)
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(FileExistsError, match="summary.json exists and was not written"):
        res.save(tmp_path)


def test_worker_holds_nothing_and_merge_assembles(tmp_path, reference):
    assert _run(tmp_path, worker=(0, 2)) is None
    assert _run(tmp_path, worker=(1, 2)) is None
    merged = _run(tmp_path)
    assert merged.resumed_blocks == 4  # nothing computed
    _assert_equal(merged, reference)
