"""What every saved result carries: inputs, versions, commit, models (JSON-serialisable)."""

import datetime
import platform
import subprocess
from pathlib import Path

import jax
import numpy as np


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, or None outside a git work tree."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def record(**inputs) -> dict:
    """Provenance record: the given inputs plus package/JAX versions, commit, machine and time."""
    from . import __version__

    return {
        "inputs": inputs,
        "nanosat_jax": __version__,
        "git_commit": git_commit(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.platform(),
        "devices": [str(d) for d in jax.devices()],
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
