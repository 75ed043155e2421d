"""How good is an agent: the paper's relaxed optimum and the exact lattice optimum.

* :func:`relaxed_optimum` solves the seed's corrected eq. (8) (MODEL §4): drone
  positions at fixed height that minimise ``Σ_g log2 d_{a(g), g}``, exactly, by
  enumerating every assignment of users to drones and solving each drone alone
  (directly above one user; the closed form of §4 for two; a grid search with
  local refinement for more). It reports the interference-free value (the
  paper's benchmark; ×episode_length for an episode) and full eq. (4) at those
  positions with distinct pilots at p_max.
* :func:`exact_lattice_optimum` is the best team reward of the actual discrete
  problem, over every lattice position of every drone and every power-level
  matrix, by vectorised enumeration in chunks that bound the memory.
"""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import physics
from jaxuav.config import EnvConfig, EnvParams, float_dtype
from jaxuav.env import EnvState, network_reward

#: Largest enumeration :func:`exact_lattice_optimum` accepts by default
#: (positions x level matrices); 2 drones x 2 users x 2 pilots, n = 3 is 3.7e6.
MAX_ENUMERATION = 2e8


def log_distance_sum(drone_xy_m: np.ndarray, users_xy_m: np.ndarray, height_m: float) -> float:
    """``Σ_g log2 d(q, u_g)`` for one drone at ``drone_xy_m`` over ``users_xy_m [k, 2]``."""
    d2 = np.sum((users_xy_m - drone_xy_m) ** 2, axis=-1) + height_m**2
    return float(0.5 * np.sum(np.log2(d2)))


def best_single_drone_position(
    users_xy_m: np.ndarray, height_m: float, area_m: float, grid_step_m: float = 0.5
) -> tuple[np.ndarray, float]:
    """``argmin_q Σ_g log2 d(q, u_g)`` for one drone serving ``users_xy_m [k, 2]`` (k >= 1).

    One user: directly above it. Two users ``s`` apart: the midpoint if
    ``s <= 2h``, else ``(s ± sqrt(s² - 4h²)) / 2`` from the first user along the
    line joining them (MODEL §4; the midpoint is then a local maximum). More
    users: a ``grid_step_m`` grid over the area, then three rounds of a 10x finer
    local grid around the best point.
    """
    users = np.asarray(users_xy_m, np.float64)
    if len(users) == 1:
        return users[0].copy(), log_distance_sum(users[0], users, height_m)
    if len(users) == 2:
        u1, u2 = users
        s = float(np.linalg.norm(u2 - u1))
        if s <= 2 * height_m:
            q = (u1 + u2) / 2
        else:
            x = (s - math.sqrt(s * s - 4 * height_m**2)) / 2
            q = u1 + (u2 - u1) / s * x
        return q, log_distance_sum(q, users, height_m)
    axis = np.arange(0.0, area_m + grid_step_m / 2, grid_step_m)
    best, best_value = None, np.inf
    for x in axis:  # row by row keeps memory at one grid row
        row = np.stack([np.full_like(axis, x), axis], axis=-1)
        d2 = np.sum((users[None] - row[:, None]) ** 2, axis=-1) + height_m**2
        values = 0.5 * np.sum(np.log2(d2), axis=1)
        i = int(np.argmin(values))
        if values[i] < best_value:
            best, best_value = row[i].copy(), float(values[i])
    step = grid_step_m
    for _ in range(3):
        step /= 10
        offsets = np.arange(-10, 11) * step
        cand = best + np.stack(np.meshgrid(offsets, offsets, indexing="ij"), -1).reshape(-1, 2)
        cand = np.clip(cand, 0.0, area_m)
        d2 = np.sum((users[None] - cand[:, None]) ** 2, axis=-1) + height_m**2
        values = 0.5 * np.sum(np.log2(d2), axis=1)
        i = int(np.argmin(values))
        if values[i] < best_value:
            best, best_value = cand[i].copy(), float(values[i])
    return best, best_value


def relaxed_optimum(params: EnvParams, cfg: EnvConfig, grid_step_m: float = 0.5) -> dict:
    """The seed's relaxed centralized solution (corrected eq. (8)) and its two values.

    Returns a dict with ``uav_xy_m [A, 2]``, ``assignment [G]`` (serving drone of
    each user), ``log2_distance_sum`` (the minimised objective),
    ``interference_free_se [G]`` and ``interference_free_per_step`` (each user
    alone with its drone at p_max: the paper's benchmark per step),
    ``full_eq4_per_step`` (eq. (4) team reward at those positions, users on
    distinct pilots at p_max; pilots reused round-robin if users outnumber them)
    and ``per_episode`` (``episode_length ×`` the interference-free value).
    """
    users = np.asarray(params.user_xy_m, np.float64)
    height = float(params.height_m)
    best = None
    for assignment in itertools.product(range(cfg.num_uavs), repeat=cfg.num_users):
        value, positions = 0.0, {}
        for a in set(assignment):
            members = users[[g for g in range(cfg.num_users) if assignment[g] == a]]
            positions[a], v = best_single_drone_position(members, height, cfg.area_m, grid_step_m)
            value += v
        if best is None or value < best[0] - 1e-12:
            best = (value, assignment, positions)
    value, assignment, positions = best
    used = sorted(positions)
    # A drone with no users shares the position of the last used one: eq. (4) then sees
    # the same geometry whichever of the two co-located drones decodes.
    xy = np.stack([positions.get(a, positions[used[-1]]) for a in range(cfg.num_uavs)])

    dtype = float_dtype()
    alone = []
    for g in range(cfg.num_users):
        gamma = physics.sinr(
            jnp.asarray(xy[[assignment[g]]], dtype),
            jnp.asarray(users[[g]], dtype),
            jnp.full((1, 1), params.p_max_w, dtype),
            params,
            mu_mode=cfg.mu_mode,
            beta_convention=cfg.beta_convention,
            pilot_power_mode=cfg.pilot_power,
        )
        alone.append(float(physics.spectral_efficiency(gamma)[0, 0]))
    pilots = np.zeros((cfg.num_users, cfg.num_pilots))
    pilots[np.arange(cfg.num_users), np.arange(cfg.num_users) % cfg.num_pilots] = 1.0
    power_w = jnp.asarray(pilots, dtype) * params.p_max_w
    gamma = physics.sinr(
        jnp.asarray(xy, dtype),
        params.user_xy_m,
        power_w,
        params,
        mu_mode=cfg.mu_mode,
        beta_convention=cfg.beta_convention,
        pilot_power_mode=cfg.pilot_power,
    )
    full = float(jnp.sum(physics.stream_reward(gamma, power_w, params.p_max_w)))
    return {
        "uav_xy_m": xy,
        "assignment": np.asarray(assignment),
        "log2_distance_sum": value,
        "interference_free_se": np.asarray(alone),
        "interference_free_per_step": float(sum(alone)),
        "full_eq4_per_step": full,
        "per_episode": cfg.episode_length * float(sum(alone)),
    }


def exact_lattice_optimum(
    params: EnvParams,
    cfg: EnvConfig,
    chunk_size: int = 4096,
    max_enumeration: float = MAX_ENUMERATION,
) -> dict:
    """Best team reward over every lattice position of every drone × every level matrix.

    ``cells^A × (n+1)^(G·W)`` candidates are evaluated with
    :func:`jaxuav.env.network_reward` (budget, association and eq. (4) as in the
    environment), ``chunk_size`` position tuples at a time against all level
    matrices, so memory stays at ``chunk_size × (n+1)^(G·W)`` rewards.

    Returns ``team_reward`` (per step), ``uav_xy_m [A, 2]``, ``power_level [G, W]``
    and ``num_evaluated``.

    Raises:
      ValueError: if the enumeration exceeds ``max_enumeration`` candidates.
    """
    num_positions = cfg.num_cells**cfg.num_uavs
    num_levels = (cfg.num_power_levels + 1) ** cfg.num_streams
    total = num_positions * num_levels
    if total > max_enumeration:
        raise ValueError(
            f"exact enumeration of {num_positions} position tuples x {num_levels} level "
            f"matrices = {total:.3g} is out of range: allowed <= max_enumeration="
            f"{max_enumeration:.3g}; use a heuristic for this configuration"
        )
    levels = np.array(
        list(itertools.product(range(cfg.num_power_levels + 1), repeat=cfg.num_streams)),
        np.int32,
    ).reshape(num_levels, cfg.num_users, cfg.num_pilots)
    side = cfg.lattice_side

    def cells_of(flat):  # flat position-tuple index -> [A, 2] lattice cells
        digits = []
        for _ in range(cfg.num_uavs):
            digits.append(flat % cfg.num_cells)
            flat = flat // cfg.num_cells
        cell = jnp.stack(digits)
        return jnp.stack([cell % side, cell // side], axis=-1).astype(jnp.int32)

    def reward(cell, level):
        state = EnvState(
            uav_cell=cell,
            power_level=level,
            cursor=jnp.zeros((cfg.num_uavs, 2), jnp.int32),
            time=jnp.zeros((), jnp.int32),
        )
        return network_reward(state, params, cfg)["team_reward"]

    level_table = jnp.asarray(levels)

    @jax.jit
    def best_in_chunk(start):
        flats = start + jnp.arange(chunk_size)
        valid = flats < num_positions
        cells = jax.vmap(cells_of)(jnp.minimum(flats, num_positions - 1))
        rewards = jax.vmap(lambda c: jax.vmap(lambda lv: reward(c, lv))(level_table))(cells)
        rewards = jnp.where(valid[:, None], rewards, -jnp.inf)
        i = jnp.argmax(rewards)
        return rewards.reshape(-1)[i], flats[i // num_levels], i % num_levels

    best = (-np.inf, 0, 0)
    for start in range(0, num_positions, chunk_size):
        value, flat, level_index = (np.asarray(x) for x in best_in_chunk(start))
        if float(value) > best[0]:
            best = (float(value), int(flat), int(level_index))
    value, flat, level_index = best
    cell = np.asarray(cells_of(jnp.int32(flat)))
    return {
        "team_reward": value,
        "uav_xy_m": cell * cfg.lattice_spacing_m,
        "power_level": levels[level_index],
        "num_evaluated": total,
    }
