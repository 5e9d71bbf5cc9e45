"""nanosat_jax: differentiable models of passively aerodynamically stabilized CubeSats.

Importing the package enables float64 in JAX (``jax_enable_x64``): the physics needs it.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
