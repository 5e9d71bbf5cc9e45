"""nanosat_jax: differentiable models of passively aerodynamically stabilized CubeSats.

Importing the package enables float64 in JAX (``jax_enable_x64``): the physics needs it.
The data path runs geometry (`geometry`) → aerodynamics (`aero`) → `Satellite` → environment
(`atmosphere`, `orbit`) → equations of motion (`motion`, `rigid_body`) → direct integration
(`integrate`) or the closed form (`elliptic`, `closed_form`, `descent`) and the full model (`full_model`) → Monte Carlo (`sampling`,
`monte_carlo`, `statistics`) → design (`probability`, `design`, `optimise`).
"""

import jax

jax.config.update("jax_enable_x64", True)

from . import (  # noqa: E402
    aero,
    atmosphere,
    closed_form,
    constants,
    descent,
    design,
    elliptic,
    geometry,
    integrate,
    monte_carlo,
    motion,
    optimise,
    orbit,
    presets,
    probability,
    rate_noise,
    rigid_body,
    sampling,
    statistics,
)
from ._cache import use_compilation_cache  # noqa: E402
from .atmosphere import NRLMSIS, USSA76  # noqa: E402
from .ballistic import BallisticModel, CosSeries, ExactBallistic  # noqa: E402
from .closed_form import Oscillation  # noqa: E402
from .design import Bounds, CubeSatDesign, Requirement, confirm  # noqa: E402
from .integrate import (  # noqa: E402
    SaveExtremes,
    SaveFinal,
    SaveSeries,
    simulate_angle_of_attack,
    simulate_descent,
    simulate_rigid_body,
    simulate_separation,
)
from .monte_carlo import descent_study, separation_study  # noqa: E402
from .motion import energy, motion_constants  # noqa: E402
from .optimise import OptimisationResult, optimise_multistart, sensitivities  # noqa: E402
from .rate_noise import RateNoise  # noqa: E402
from .rigid_body import RigidBodyModel  # noqa: E402
from .sampling import AbstractRates, NormalRates, RayleighRates, SeparationSampler, UniformRates  # noqa: E402
from .satellite import Satellite  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "AbstractRates",
    "BallisticModel",
    "Bounds",
    "CosSeries",
    "CubeSatDesign",
    "ExactBallistic",
    "NRLMSIS",
    "NormalRates",
    "OptimisationResult",
    "Oscillation",
    "RateNoise",
    "RayleighRates",
    "Requirement",
    "RigidBodyModel",
    "Satellite",
    "SaveExtremes",
    "SaveFinal",
    "SaveSeries",
    "SeparationSampler",
    "USSA76",
    "UniformRates",
    "use_compilation_cache",
    "confirm",
    "descent_study",
    "energy",
    "motion_constants",
    "optimise_multistart",
    "sensitivities",
    "separation_study",
    "simulate_angle_of_attack",
    "simulate_descent",
    "simulate_rigid_body",
    "simulate_separation",
    "aero",
    "atmosphere",
    "closed_form",
    "constants",
    "descent",
    "design",
    "elliptic",
    "geometry",
    "integrate",
    "monte_carlo",
    "motion",
    "optimise",
    "orbit",
    "presets",
    "probability",
    "rate_noise",
    "rigid_body",
    "sampling",
    "statistics",
    "__version__",
]
