"""Provenance records (`nanosat_jax.provenance`): the commit and the dirty flag of the package's own
checkout, against git run here, and None for a package that lies in some other repository."""

import subprocess
from pathlib import Path

import pytest

from nanosat_jax import provenance

ROOT = Path(provenance.__file__).resolve().parents[1]


def _git(cwd, *args):
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


def test_record_names_the_checkout_commit_and_whether_it_is_modified():
    if not (ROOT / ".git").exists():
        pytest.skip("the package does not run from a git checkout")
    record = provenance.record(study="test")
    assert record["git_commit"] == _git(ROOT, "rev-parse", "HEAD") == provenance.git_commit()
    dirty = bool(_git(ROOT, "status", "--porcelain", "--untracked-files=no"))
    assert record["git_dirty"] is dirty is provenance.git_dirty()
    assert record["inputs"] == {"study": "test"}


def test_a_package_inside_another_repository_reports_no_commit(tmp_path, monkeypatch):
    """A virtualenv in a user's project: that repository's commit is not the package's."""
    _git(tmp_path, "init", "-q")
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "someone_elses_project"\n')
    (tmp_path / "nanosat_jax").mkdir()
    package = (tmp_path / "nanosat_jax").resolve()  # as the module's own path is
    _git(tmp_path, "add", "pyproject.toml")
    _git(tmp_path, "-c", "user.name=u", "-c", "user.email=u@example.com", "commit", "-qm", "x")
    monkeypatch.setattr(provenance, "_PACKAGE_DIR", package)
    assert provenance.git_commit() is None and provenance.git_dirty() is None
    record = provenance.record()
    assert record["git_commit"] is None and record["git_dirty"] is None
    # The same tree named nanosat_jax is the package's own checkout.
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "nanosat_jax"\n')
    assert provenance.git_commit() == _git(tmp_path, "rev-parse", "HEAD")
    assert provenance.git_dirty() is True  # pyproject.toml changed since the commit
