"""The closed form of the article's model: roots, eq. (5), eq. (6) averages and the action eq. (7).

Rooms, in the order data flows: `roots` (the energy cubic), `moments` (period averages),
`action` (eq. 7), `oscillation` (the `Oscillation` pytree that delegates to them), `functions`
(the same as functions of the motion constants R, G, a, E) and `batch` (large batches, blockwise
and sharded). The slow change of the oscillation during the descent is `nanosat_jax.descent`.
"""

from .batch import SEPARATION_BLOCK, separation_outputs
from .functions import (
    action_integral,
    alpha_max,
    cos_alpha,
    mean_ballistic_coefficient,
    mean_cos_powers,
    period,
    turning_points,
)
from .oscillation import Oscillation

__all__ = [
    "Oscillation",
    "SEPARATION_BLOCK",
    "action_integral",
    "alpha_max",
    "cos_alpha",
    "mean_ballistic_coefficient",
    "mean_cos_powers",
    "period",
    "separation_outputs",
    "turning_points",
]
