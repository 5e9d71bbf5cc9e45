"""Shared helpers of the benchmark scripts: machine record and JSON output."""

import json
import os
import platform
from pathlib import Path

import jax
import numpy as np


def machine() -> dict:
    import diffrax, equinox, scipy  # noqa: E401

    from nanosat_jax import __version__
    from nanosat_jax.provenance import git_commit

    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "devices": [str(d) for d in jax.devices()],
        "nanosat_jax": __version__,
        "git_commit": git_commit(),
        "jax": jax.__version__,
        "diffrax": diffrax.__version__,
        "equinox": equinox.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }


def write(name: str, result: dict) -> Path:
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **result}, indent=2))
    return path
