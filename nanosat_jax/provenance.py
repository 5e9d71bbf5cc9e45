"""What every saved result carries: inputs, versions, commit, models (JSON-serialisable)."""

import datetime
import functools
import importlib.metadata
import platform
import subprocess
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

__all__ = ["PACKAGES", "NUMERIC_PACKAGES", "versions", "git_commit", "git_dirty", "record"]

PACKAGES = ("nanosat_jax", "jax", "jaxlib", "numpy", "equinox", "diffrax", "jaxtyping", "scipy", "optax", "pymsis", "tqdm")
"""Distributions whose versions every result records (None where not installed)."""

NUMERIC_PACKAGES = ("nanosat_jax", "jax", "jaxlib", "numpy", "equinox")
"""The ones the studies' numbers depend on (part of the checkpoint stamp): the study arithmetic
is jax/XLA; pymsis and scipy enter only through tables whose values the stamp hashes directly."""

_PACKAGE_DIR = Path(__file__).resolve().parent


def versions(packages: Sequence[str] = PACKAGES) -> dict:
    """{distribution: version or None} for ``packages``."""
    return {name: _version(name) for name in packages}


@functools.cache
def _version(name: str) -> str | None:
    # Once per process: the code a process runs is what it imported, whatever is installed later;
    # reading the metadata of 11 distributions costs ~20 ms, a sixth of a 10⁶-sample study.
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git(*args) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=_PACKAGE_DIR, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _checkout() -> tuple[Path, str] | None:
    """(work tree, HEAD commit) of this package's own git checkout, or None (one git call).

    A package installed inside some other repository (a virtualenv in a user's project) must not
    report that repository's commit: the top level must hold the pyproject.toml of nanosat_jax
    and this package directory.
    """
    out = _git("rev-parse", "--show-toplevel", "HEAD")
    lines = out.splitlines() if out else []
    if len(lines) != 2:
        return None
    root = Path(lines[0]).resolve()
    try:
        with open(root / "pyproject.toml", "rb") as f:
            name = tomllib.load(f).get("project", {}).get("name")
    except (OSError, tomllib.TOMLDecodeError):
        return None
    if name != "nanosat_jax" or _PACKAGE_DIR != root / "nanosat_jax":
        return None
    return root, lines[1]


def git_commit() -> str | None:
    """The commit of the nanosat_jax checkout this package runs from, or None (not a checkout)."""
    checkout = _checkout()
    return None if checkout is None else checkout[1]


def _dirty() -> bool | None:
    status = _git("status", "--porcelain", "--untracked-files=no")
    return None if status is None else bool(status)


def git_dirty() -> bool | None:
    """True if the checkout has uncommitted changes to tracked files, None outside a checkout."""
    return None if _checkout() is None else _dirty()


def record(**inputs) -> dict:
    """Provenance record: the given inputs plus package versions, commit (and whether the checkout
    was modified), command line, machine and time."""
    from . import __version__

    checkout = _checkout()  # two git calls in all: a record is written by every study
    return {
        "inputs": inputs,
        "nanosat_jax": __version__,
        "git_commit": None if checkout is None else checkout[1],
        "git_dirty": None if checkout is None else _dirty(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "versions": versions(),
        "python": platform.python_version(),
        "argv": list(sys.argv),
        "machine": platform.platform(),
        "devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
