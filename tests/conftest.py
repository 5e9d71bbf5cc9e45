import nanosat_jax  # noqa: F401  (enables float64 before any test builds arrays)
from nanosat_jax._cache import use_compilation_cache

# The suite is dominated by XLA compilation: the persistent cache makes reruns (and CI on a machine
# that ran the suite before) compile only what changed. NANOSAT_JAX_CACHE="" turns it off.
use_compilation_cache()
