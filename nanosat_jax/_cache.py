"""The persistent XLA compilation cache shared by the CLI, the notebooks and the test suite.

Why a module of its own: on a small machine compiling a study or an estimator takes seconds to a
minute, far longer than running it at interactive sizes. JAX can store compiled executables on
disk and load them in the next process; `use_compilation_cache` turns that on in one place, so the
CLI (``--no-cache`` opts out), the first cell of every notebook and ``tests/conftest.py`` share one
folder and one switch: the environment variable ``NANOSAT_JAX_CACHE`` (a folder; empty: off).

The cache is trusted code: never point it at a folder that others can write to.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["CACHE_ENV", "MIN_COMPILE_TIME_S", "default_cache_dir", "use_compilation_cache"]

CACHE_ENV = "NANOSAT_JAX_CACHE"
"""Environment variable naming the cache folder; set to the empty string it turns the cache off."""

MIN_COMPILE_TIME_S = 0.1
"""Only executables that took at least this long (s) to compile are stored: the many tiny ones
(single operations, ~0.01 s) load no faster than they compile, but a CLI run also compiles dozens
of 0.1–1 s pieces (samplers, atmosphere tables) whose sum is seconds."""


def default_cache_dir() -> Path:
    """``$NANOSAT_JAX_CACHE`` if set and non-empty, else ``~/.cache/nanosat_jax/xla``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "nanosat_jax" / "xla")


def use_compilation_cache(enabled: bool = True, path: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on (in ``path``, default `default_cache_dir`) or off.

    ``NANOSAT_JAX_CACHE=""`` in the environment turns it off whatever ``enabled`` says. Returns the
    cache folder, or None when the cache is off. Call it before the first computation; calling it
    again with another folder (or to turn the cache off) takes effect for later compilations.
    """
    if not isinstance(enabled, bool):
        raise ValueError(f"use_compilation_cache: enabled must be True or False, got {enabled!r}")
    from jax.experimental.compilation_cache import compilation_cache

    if enabled and os.environ.get(CACHE_ENV, None) == "":
        enabled = False
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    changed = jax.config.jax_enable_compilation_cache != enabled or (
        enabled and jax.config.jax_compilation_cache_dir != str(folder))
    jax.config.update("jax_enable_compilation_cache", enabled)
    if enabled:
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    if changed:
        # JAX opens its cache once per process, at the first compilation: a later change needs a reset.
        compilation_cache.reset_cache()
    return folder if enabled else None
