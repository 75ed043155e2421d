"""Potential-based reward shaping towards the users (docs/model.md B3).

A step towards a user changes the team reward by little against switching a user on or
off (docs/study.md, "One policy for every user drop"), so the move actions' Q-values
differ little. Shaping adds ``F = γ Φ(s') − Φ(s)`` to every stored reward, with the
potential

    Φ(s) = −w · mean_g min_i ‖x_i − u_g‖ / area_m,

``x_i [A, 2]`` the drones' and ``u_g [G, 2]`` the users' ground positions in metres. A
potential-based term leaves the optimal policies of the MDP unchanged (Ng, Harada and
Russell 1999); with time-limit truncation the trainer bootstraps, so ``F`` keeps ``γ Φ(s')``
on an episode's last step too. The learner stores the shaped reward; every reported
reward (the metrics, ``train.evaluate``) is the environment's own.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp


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


def shaping_term(uav_xy_before_m, uav_xy_after_m, user_xy_m, area_m, weight, discount) -> jax.Array:
    """``F = γ Φ(s') − Φ(s)`` of one step (scalar), the same for every drone."""
    before = coverage_potential(uav_xy_before_m, user_xy_m, area_m, weight)
    after = coverage_potential(uav_xy_after_m, user_xy_m, area_m, weight)
    return discount * after - before
