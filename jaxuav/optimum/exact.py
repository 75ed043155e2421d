"""The exact optimum of the discrete problem, by enumeration of every lattice candidate.

:func:`exact_lattice_optimum` is the best team reward over every lattice position of every
drone and every power-level matrix, evaluated with the environment's own reward in
vectorised chunks that bound the memory.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav.config import EnvConfig, EnvParams
from jaxuav.env import EnvState, network_reward

#: Largest enumeration :func:`exact_lattice_optimum` accepts by default
#: (positions x level matrices); 2 drones x 2 users x 2 pilots, n = 3 is 3.7e6.
MAX_ENUMERATION = 2e8


def team_reward_at(cell: jax.Array, level: jax.Array, params: EnvParams, cfg: EnvConfig):
    """The environment's team reward for drones at lattice ``cell [A, 2]`` and ``level [G, W]``."""
    state = EnvState(
        uav_cell=cell,
        power_level=level,
        cursor=jnp.zeros((cfg.num_uavs, 2), jnp.int32),
        time=jnp.zeros((), jnp.int32),
    )
    return network_reward(state, params, cfg)["team_reward"]


def lattice_candidates(cfg: EnvConfig) -> float:
    """Candidates :func:`exact_lattice_optimum` would evaluate: ``cells^A × (n+1)^(G·W)``."""
    return float(cfg.num_cells) ** cfg.num_uavs * float(cfg.num_power_levels + 1) ** cfg.num_streams


def _enumeration(cfg: EnvConfig, chunk_size: int, max_enumeration: float):
    """``(levels [L, G, W], cells_of, best_in_chunk(start, params))`` of the enumeration.

    ``best_in_chunk`` returns ``(best team reward, its flat position tuple, its level
    index)`` among the ``chunk_size`` position tuples from ``start``; ``params`` is an
    argument, so one compiled program serves every drop (and a vmap over drops).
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

    level_table = jnp.asarray(levels)

    def best_in_chunk(start, params):
        flats = start + jnp.arange(chunk_size)
        valid = flats < num_positions
        cells = jax.vmap(cells_of)(jnp.minimum(flats, num_positions - 1))

        def reward(cell, level):
            return team_reward_at(cell, level, params, cfg)

        rewards = jax.vmap(lambda c: jax.vmap(lambda lv: reward(c, lv))(level_table))(cells)
        rewards = jnp.where(valid[:, None], rewards, -jnp.inf)
        i = jnp.argmax(rewards)
        return rewards.reshape(-1)[i], flats[i // num_levels], i % num_levels

    return levels, cells_of, best_in_chunk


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
    out = exact_lattice_optima(params, cfg, params.user_xy_m[None], chunk_size, max_enumeration)
    return {
        "team_reward": float(out["team_reward"][0]),
        "uav_xy_m": out["uav_xy_m"][0],
        "power_level": out["power_level"][0],
        "num_evaluated": out["num_evaluated"],
    }


def exact_lattice_optima(
    params: EnvParams,
    cfg: EnvConfig,
    user_xy_m,
    chunk_size: int = 4096,
    max_enumeration: float = MAX_ENUMERATION,
) -> dict:
    """:func:`exact_lattice_optimum` of every drop ``user_xy_m [D, G, 2]`` m, vmapped.

    ``params`` gives the physics (its own drop is not used). Returns ``team_reward
    [D]``, ``uav_xy_m [D, A, 2]``, ``power_level [D, G, W]`` and ``num_evaluated`` (per
    drop). Memory is ``D × chunk_size × (n+1)^(G·W)`` rewards.
    """
    levels, cells_of, best_in_chunk = _enumeration(cfg, chunk_size, max_enumeration)
    drops = jnp.asarray(user_xy_m, params.user_xy_m.dtype)
    batched = jax.jit(
        jax.vmap(
            lambda start, users: best_in_chunk(start, params.replace(user_xy_m=users)),
            in_axes=(None, 0),
        )
    )
    num_positions = cfg.num_cells**cfg.num_uavs
    best = np.full(len(drops), -np.inf), np.zeros(len(drops), np.int64), np.zeros(len(drops), int)
    for start in range(0, num_positions, chunk_size):
        value, flat, level_index = (np.asarray(x) for x in batched(start, drops))
        better = value > best[0]
        for held, new in zip(best, (value, flat, level_index), strict=True):
            held[better] = new[better]
    value, flat, level_index = best
    cells = np.asarray(jax.vmap(cells_of)(jnp.asarray(flat, jnp.int32)))
    return {
        "team_reward": value,
        "uav_xy_m": cells * cfg.lattice_spacing_m,
        "power_level": levels[level_index],
        "num_evaluated": num_positions * len(levels),
    }
