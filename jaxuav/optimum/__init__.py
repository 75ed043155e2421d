"""How good is an agent: one module per solver of the drone-placement problem.

* :mod:`~jaxuav.optimum.relaxed`: the paper's relaxed centralized optimum (corrected
  eq. (8), docs/model.md §4), an upper bound on the interference-free value;
* :mod:`~jaxuav.optimum.exact`: the exact optimum of the discrete problem, by enumeration;
* :mod:`~jaxuav.optimum.heuristics`: best response and gradient ascent, feasible lower
  bounds for problems too large to enumerate.
"""

from jaxuav.optimum.exact import (
    MAX_ENUMERATION,
    exact_lattice_optima,
    exact_lattice_optimum,
    lattice_candidates,
    team_reward_at,
)
from jaxuav.optimum.heuristics import best_response, gradient_ascent
from jaxuav.optimum.relaxed import (
    best_partition,
    best_single_drone_position,
    log_distance_sum,
    relaxed_optimum,
    require_power_law,
    subset_single_drone_values,
)

__all__ = [
    "MAX_ENUMERATION",
    "best_partition",
    "best_response",
    "best_single_drone_position",
    "exact_lattice_optima",
    "exact_lattice_optimum",
    "gradient_ascent",
    "lattice_candidates",
    "log_distance_sum",
    "relaxed_optimum",
    "require_power_law",
    "subset_single_drone_values",
    "team_reward_at",
]
