"""Heuristics that give feasible lower bounds where enumeration cannot go.

* :func:`best_response`: every drone in turn moves to its best lattice point and sets its
  users' best (pilot, level), in the spirit of Guan et al.'s distributed algorithm;
* :func:`gradient_ascent`: Adam on the continuous relaxation through the differentiable
  simulator, rounded to the lattice.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import physics
from jaxuav.config import EnvConfig, EnvParams, float_dtype, power_levels_w
from jaxuav.optimum.exact import team_reward_at


def _reward_fn(params: EnvParams, cfg: EnvConfig):
    """Jitted team reward of a batch of (cells [B, A, 2], levels [B, G, W])."""
    return jax.jit(jax.vmap(lambda cell, level: team_reward_at(cell, level, params, cfg)))


def best_response(
    params: EnvParams, cfg: EnvConfig, key: jax.Array, num_starts: int = 4, max_rounds: int = 50
) -> dict:
    """Distributed best-response heuristic in the spirit of Guan et al.: a feasible lower bound.

    From each start (the first at the configured start points with every user on
    its own pilot at full power, the others random), every drone in turn
    (i) moves to its best lattice point with the others fixed, then (ii) for
    each user it serves (association recomputed) picks the best single (pilot,
    level), or off, for that user. Rounds repeat until no drone improves the team
    reward. Returns the best ``team_reward``, ``uav_xy_m``, ``power_level``,
    ``rounds`` and ``per_start`` values.
    """
    evaluate = _reward_fn(params, cfg)
    side, n = cfg.lattice_side, cfg.num_power_levels
    all_cells = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1)
    all_cells = all_cells.reshape(-1, 2).astype(np.int32)
    # Candidate rows for one user: off, or one pilot at one level (the original problem's
    # one-pilot-per-user constraint).
    rows = [np.zeros(cfg.num_pilots, np.int32)]
    for w in range(cfg.num_pilots):
        for level in range(1, n + 1):
            row = np.zeros(cfg.num_pilots, np.int32)
            row[w] = level
            rows.append(row)
    rows = np.stack(rows)

    def score(cells, levels):
        return np.asarray(evaluate(jnp.asarray(cells), jnp.asarray(levels)))

    results = []
    for start in range(num_starts):
        if start == 0:
            cells = np.round(np.asarray(params.uav_start_xy_m) / cfg.lattice_spacing_m)
        else:
            key, sub = jax.random.split(key)
            cells = np.asarray(jax.random.randint(sub, (cfg.num_uavs, 2), 0, side))
        cells = cells.astype(np.int32)
        levels = np.zeros((cfg.num_users, cfg.num_pilots), np.int32)
        levels[np.arange(cfg.num_users), np.arange(cfg.num_users) % cfg.num_pilots] = n
        value = float(score(cells[None], levels[None])[0])
        rounds = 0
        while rounds < max_rounds:
            rounds += 1
            improved = False
            for a in range(cfg.num_uavs):
                trial = np.repeat(cells[None], len(all_cells), axis=0)
                trial[:, a] = all_cells
                values = score(trial, np.repeat(levels[None], len(trial), axis=0))
                i = int(np.argmax(values))
                if values[i] > value + 1e-9:
                    cells, value, improved = trial[i], float(values[i]), True
                xy = cells.astype(np.float64) * cfg.lattice_spacing_m
                beta = physics.gains(
                    jnp.asarray(xy, float_dtype()), params.user_xy_m, params, cfg.beta_convention
                )
                served = np.flatnonzero(np.asarray(physics.associate(beta)) == a)
                for g in served:
                    trial_levels = np.repeat(levels[None], len(rows), axis=0)
                    trial_levels[:, g] = rows
                    values = score(np.repeat(cells[None], len(rows), axis=0), trial_levels)
                    i = int(np.argmax(values))
                    if values[i] > value + 1e-9:
                        levels, value, improved = trial_levels[i], float(values[i]), True
            if not improved:
                break
        results.append((value, cells.copy(), levels.copy(), rounds))
    value, cells, levels, rounds = max(results, key=lambda r: r[0])
    return {
        "team_reward": value,
        "uav_xy_m": cells * cfg.lattice_spacing_m,
        "power_level": levels,
        "rounds": rounds,
        "per_start": [r[0] for r in results],
    }


def gradient_ascent(
    params: EnvParams,
    cfg: EnvConfig,
    key: jax.Array,
    num_starts: int = 8,
    num_steps: int = 400,
    learning_rate: float = 0.05,
) -> dict:
    """Gradient ascent on the continuous relaxation through the differentiable simulator.

    Drone positions ``area · sigmoid(z)`` and, per user, a softmax over its pilots
    and "off" scaled to ``p_max`` (so the per-user budget holds by construction)
    are optimised with Adam on the eq. (5) team reward by ``jax.grad``, from
    ``num_starts`` random starts at once (``vmap``). Each result is rounded to the
    lattice (nearest point; nearest power level, off below ``p_min / 2``) and
    evaluated with the environment's reward; the best feasible value is
    returned with ``continuous_team_reward`` (before rounding) for reference.
    """
    import optax  # a core dependency; imported here to keep jaxuav's import light

    dtype = float_dtype()
    area, p_max = cfg.area_m, params.p_max_w

    def decode(z):
        xy = area * jax.nn.sigmoid(z["xy"])
        share = jax.nn.softmax(z["power"], axis=-1)[:, : cfg.num_pilots]  # drop "off"
        return xy, share * p_max

    def objective(z):
        xy, power_w = decode(z)
        gamma = physics.sinr(
            xy,
            params.user_xy_m,
            power_w,
            params,
            mu_mode=cfg.mu_mode,
            beta_convention=cfg.beta_convention,
            pilot_power_mode=cfg.pilot_power,
        )
        return jnp.sum(physics.stream_reward(gamma, power_w, p_max))

    optimizer = optax.adam(learning_rate)

    def run(key):
        k1, k2 = jax.random.split(key)
        z = {
            "xy": jax.random.normal(k1, (cfg.num_uavs, 2), dtype),
            "power": jax.random.normal(k2, (cfg.num_users, cfg.num_pilots + 1), dtype),
        }

        def step(carry, _):
            z, opt_state = carry
            grads = jax.grad(objective)(z)
            updates, opt_state = optimizer.update(jax.tree.map(jnp.negative, grads), opt_state)
            return (optax.apply_updates(z, updates), opt_state), None

        (z, _), _ = jax.lax.scan(step, (z, optimizer.init(z)), None, num_steps)
        return z, objective(z)

    zs, continuous = jax.jit(jax.vmap(run))(jax.random.split(key, num_starts))
    xy, power_w = jax.vmap(decode)(zs)
    cells = np.clip(np.round(np.asarray(xy) / cfg.lattice_spacing_m), 0, cfg.lattice_side - 1)
    # Nearest level; level 0 ("off") is nearest below p_min / 2.
    levels_w = np.asarray(power_levels_w(params, cfg))
    nearest = np.argmin(np.abs(np.asarray(power_w)[..., None] - levels_w), axis=-1)
    values = np.asarray(
        _reward_fn(params, cfg)(jnp.asarray(cells, jnp.int32), jnp.asarray(nearest, jnp.int32))
    )
    best = int(np.argmax(values))
    return {
        "team_reward": float(values[best]),
        "continuous_team_reward": float(np.asarray(continuous)[best]),
        "uav_xy_m": cells[best] * cfg.lattice_spacing_m,
        "power_level": nearest[best].astype(np.int32),
        "per_start": values.tolist(),
    }
