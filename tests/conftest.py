import os

import jax

import nanosat_jax  # noqa: F401  (enables float64 before any test builds arrays)

# The suite is dominated by XLA compilation: a persistent cache makes reruns (and CI on a machine
# that ran the suite before) compile only what changed. NANOSAT_JAX_CACHE="" turns it off.
_cache = os.environ.get("NANOSAT_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "nanosat_jax", "xla"))
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
