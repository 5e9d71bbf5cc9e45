import os

from hypothesis import settings

import nanosat_jax  # noqa: F401  (enables float64 before any test builds arrays)
from nanosat_jax._cache import use_compilation_cache

# The suite is dominated by XLA compilation: the persistent cache makes reruns (and CI on a machine
# that ran the suite before) compile only what changed. NANOSAT_JAX_CACHE="" turns it off.
use_compilation_cache()

# Property tests draw the same examples on every run (seeded from each test), so CI is
# reproducible: a failure is the code's, not the draw's. Loaded before the test modules are
# imported, so a test's own @settings(max_examples=…, deadline=…) still applies on top of it.
# NANOSAT_JAX_HYPOTHESIS=random draws new examples every run (bug hunting: run the domain
# tests many times, then pin what they find with @example).
settings.register_profile("derandomized", derandomize=True)
settings.register_profile("random", derandomize=False)
settings.load_profile(os.environ.get("NANOSAT_JAX_HYPOTHESIS", "derandomized"))
