"""Potential-based reward shaping towards the users (docs/model.md B3).

A step towards a user changes the team reward by little against switching a user on or
off (docs/study.md, "One policy for every user drop"), so the move actions' Q-values
differ little. Shaping adds ``F = γ Φ(s') − Φ(s)`` to every stored reward, with the
potential

    Φ(s) = −w · mean_g min_i ‖x_i − u_g‖ / area_m,

``x_i [A, 2]`` the drones' and ``u_g [G, 2]`` the users' ground positions in metres
(``"coverage"``), or

    Φ(s) = −w · min_π mean_i ‖x_i − u_π(i)‖ / area_m

over the one-to-one assignments ``π`` of drones to distinct users (``"matching"``; of
users to distinct drones when there are fewer users than drones). Under ``"coverage"`` a
drone far from every user changes Φ only once it is some user's nearest drone, so while
one drone serves both users of a drop the other has no pull; under ``"matching"`` every
drone is always pulled towards a user of its own. A potential-based term leaves the
optimal policies of the MDP unchanged (Ng, Harada and Russell 1999); with time-limit
truncation the trainer bootstraps, so ``F`` keeps ``γ Φ(s')`` on an episode's last step
too. The learner stores the shaped reward; every reported reward (the metrics,
``train.evaluate``) is the environment's own.
"""

from __future__ import annotations

import itertools

import chex
import jax
import jax.numpy as jnp
import numpy as np

from train.config import MAX_ASSIGNMENTS, POTENTIALS, num_assignments  # noqa: F401  (public here too)


def assignments(num_uavs: int, num_users: int) -> np.ndarray:
    """Every one-to-one assignment as ``[P, k, 2]`` (drone, user) pairs, ``k = min(A, G)``."""
    small, large = sorted((num_uavs, num_users))
    table = np.array(list(itertools.permutations(range(large), small)), np.int32)
    own = np.broadcast_to(np.arange(small, dtype=np.int32), table.shape)
    pairs = (own, table) if num_uavs <= num_users else (table, own)
    return np.stack(pairs, axis=-1)


def coverage_potential(uav_xy_m: jax.Array, user_xy_m: jax.Array, area_m, weight) -> jax.Array:
    """``Φ = −weight · mean_g min_i ‖x_i − u_g‖ / area_m``, a scalar.

    Args:
      uav_xy_m: ``[A, 2]`` drone ground positions, m.
      user_xy_m: ``[G, 2]`` user positions, m.
      area_m: side of the area, m (normalises the distance to about [0, √2]).
      weight: ``w ≥ 0``.
    """
    chex.assert_rank([uav_xy_m, user_xy_m], 2)
    distance_m = jnp.linalg.norm(uav_xy_m[:, None, :] - user_xy_m[None, :, :], axis=-1)
    return -weight * jnp.mean(jnp.min(distance_m, axis=0)) / area_m


def matching_potential(uav_xy_m: jax.Array, user_xy_m: jax.Array, area_m, weight) -> jax.Array:
    """``Φ = −weight · min_π mean_i ‖x_i − u_π(i)‖ / area_m``, a scalar (arguments as above).

    The minimum runs over every one-to-one assignment (:func:`assignments`, a table of
    ``n! / (n - k)!`` rows fixed by the shapes).
    """
    chex.assert_rank([uav_xy_m, user_xy_m], 2)
    distance_m = jnp.linalg.norm(uav_xy_m[:, None, :] - user_xy_m[None, :, :], axis=-1)
    pairs = assignments(uav_xy_m.shape[0], user_xy_m.shape[0])  # [P, k, 2]
    mean_m = jnp.mean(distance_m[pairs[..., 0], pairs[..., 1]], axis=-1)  # [P]
    return -weight * jnp.min(mean_m) / area_m


def shaping_term(
    uav_xy_before_m, uav_xy_after_m, user_xy_m, area_m, weight, discount, potential="coverage"
) -> jax.Array:
    """``F = γ Φ(s') − Φ(s)`` of one step (scalar), the same for every drone."""
    phi = {"coverage": coverage_potential, "matching": matching_potential}[potential]
    before = phi(uav_xy_before_m, user_xy_m, area_m, weight)
    after = phi(uav_xy_after_m, user_xy_m, area_m, weight)
    return discount * after - before
