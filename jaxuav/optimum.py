"""How good is an agent: the paper's relaxed optimum and the exact lattice optimum.

* :func:`relaxed_optimum` solves the seed's corrected eq. (8) (docs/model.md §4): drone
  positions at fixed height that minimise ``Σ_g log2 d_{a(g), g}``, exactly, by
  solving each user subset for one drone (directly above one user; the closed form
  of §4 for two; a multi-start grid search with local refinement for more) and
  splitting the users among the drones by a DP over subsets. It reports the
  interference-free value (the paper's benchmark; ×episode_length for an episode)
  and full eq. (4) at those positions with distinct pilots at p_max.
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
from jaxuav.config import EnvConfig, EnvParams, float_dtype, power_levels_w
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
    line joining them (docs/model.md §4; the midpoint is then a local maximum). More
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


def subset_single_drone_values(
    users_xy_m: np.ndarray, height_m: float, area_m: float, coarse_step_m: float = 25.0
) -> tuple[np.ndarray, np.ndarray]:
    """``min_q Σ_{g∈S} log2 d(q, u_g)`` and its ``q`` for every non-empty user subset ``S``.

    Returns ``values [2^G]`` and ``positions [2^G, 2]`` indexed by the subset's bitmask
    (entry 0, the empty set, is 0). One or two users use the closed forms of
    :func:`best_single_drone_position`. Larger subsets are solved together: every subset
    is evaluated on a ``coarse_step_m`` grid at once (a ``[subsets, users] @ [users,
    points]`` product), and its four best grid points are refined by three rounds of a
    10× finer local grid down to ``coarse_step_m / 1000``. The objective is smooth on the
    scale of ``h``, so a 25 m grid lands in every basin (tested against the 0.5 m grid).
    """
    users = np.asarray(users_xy_m, np.float64)
    num_users = len(users)
    num_sets = 1 << num_users
    masks = np.arange(num_sets)
    member = ((masks[:, None] >> np.arange(num_users)) & 1).astype(np.float64)  # [2^G, G]
    sizes = member.sum(axis=1)
    values = np.zeros(num_sets)
    positions = np.zeros((num_sets, 2))
    for mask in np.flatnonzero((sizes >= 1) & (sizes <= 2)):
        positions[mask], values[mask] = best_single_drone_position(
            users[member[mask] > 0], height_m, area_m
        )
    big = np.flatnonzero(sizes >= 3)
    if len(big):
        axis = np.arange(0.0, area_m + coarse_step_m / 2, coarse_step_m)
        grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)

        def half_log2_d2(points):  # [..., P, 2] -> [..., P, G]
            d2 = np.sum((points[..., None, :] - users) ** 2, axis=-1) + height_m**2
            return 0.5 * np.log2(d2)

        coarse = member[big] @ half_log2_d2(grid).T  # [S, P]
        starts = np.argsort(coarse, axis=1)[:, :4]  # [S, 4]
        best = grid[starts]  # [S, 4, 2]
        best_value = np.take_along_axis(coarse, starts, axis=1)
        step = coarse_step_m
        offsets = np.arange(-10, 11)
        local = np.stack(np.meshgrid(offsets, offsets, indexing="ij"), -1).reshape(-1, 2)
        for _ in range(3):
            step /= 10
            cand = np.clip(best[:, :, None, :] + local * step, 0.0, area_m)  # [S, 4, 441, 2]
            vals = np.einsum("sg,sckg->sck", member[big], half_log2_d2(cand))
            i = np.argmin(vals, axis=2)
            best = np.take_along_axis(cand, i[..., None, None], axis=2)[:, :, 0]
            best_value = np.take_along_axis(vals, i[..., None], axis=2)[..., 0]
        pick = np.argmin(best_value, axis=1)
        values[big] = best_value[np.arange(len(big)), pick]
        positions[big] = best[np.arange(len(big)), pick]
    return values, positions


def best_partition(values: np.ndarray, num_users: int, num_groups: int) -> tuple[float, list]:
    """The split of the users into at most ``num_groups`` groups with the least total value.

    ``values [2^G]`` holds each subset's value (by bitmask). A DP over subsets: the best
    value of ``mask`` with ``k`` groups is the best over the group ``sub`` that holds the
    lowest user of ``mask``, of ``values[sub]`` plus the best of ``mask - sub`` with
    ``k - 1`` groups: about ``3^G · A`` steps. Returns ``(value, [group bitmasks])``.
    """
    full = (1 << num_users) - 1
    best = {0: (0.0, [])}
    layer = {0: (0.0, [])}
    for _ in range(num_groups):
        new = dict(layer)
        for mask in range(1, full + 1):
            low = mask & -mask
            rest = mask ^ low
            sub = rest
            while True:
                group = sub | low
                remainder = mask ^ group
                if remainder in layer:
                    value = values[group] + layer[remainder][0]
                    if mask not in new or value < new[mask][0] - 1e-12:
                        new[mask] = (value, [*layer[remainder][1], group])
                if sub == 0:
                    break
                sub = (sub - 1) & rest
        layer = new
        best = layer
    value, groups = best[full]
    return value, sorted(groups, key=lambda g: g & -g)


def relaxed_optimum(
    params: EnvParams, cfg: EnvConfig, grid_step_m: float = 0.5, method: str = "subsets"
) -> dict:
    """The seed's relaxed centralized solution (corrected eq. (8)) and its two values.

    ``method="subsets"`` (default) solves each of the ``2^G − 1`` user subsets once
    (:func:`subset_single_drone_values`) and finds the best split among the drones by a
    DP over subsets (:func:`best_partition`); ``method="enumerate"`` tries every one of
    the ``A^G`` assignments with :func:`best_single_drone_position` (``grid_step_m``), the
    reference the DP is tested against. The drone serving the group of user 0 is drone 0,
    the next group drone 1, and so on.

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
    solvers = {"subsets": _relaxed_by_subsets, "enumerate": _relaxed_by_enumeration}
    if method not in solvers:
        raise ValueError(f"method={method!r} is not known: allowed 'subsets', 'enumerate'")
    value, assignment, positions = solvers[method](users, height, cfg, grid_step_m)
    used = sorted(positions)
    # A drone with no users shares the position of the last used one: eq. (4) then sees
    # the same geometry whichever of the two co-located drones decodes.
    xy = np.stack([positions.get(a, positions[used[-1]]) for a in range(cfg.num_uavs)])
    alone, full = _relaxed_values(params, cfg, xy, assignment)
    return {
        "uav_xy_m": xy,
        "assignment": np.asarray(assignment),
        "log2_distance_sum": value,
        "interference_free_se": np.asarray(alone),
        "interference_free_per_step": float(sum(alone)),
        "full_eq4_per_step": full,
        "per_episode": cfg.episode_length * float(sum(alone)),
    }


def _relaxed_by_subsets(users, height, cfg: EnvConfig, grid_step_m):
    """Each user subset solved once, the best split by a DP over subsets."""
    values, subset_xy = subset_single_drone_values(users, height, cfg.area_m)
    value, groups = best_partition(values, cfg.num_users, cfg.num_uavs)
    assignment = [0] * cfg.num_users
    positions = {}
    for a, group in enumerate(groups):
        positions[a] = subset_xy[group]
        for g in range(cfg.num_users):
            if group >> g & 1:
                assignment[g] = a
    return value, tuple(assignment), positions


def _relaxed_by_enumeration(users, height, cfg: EnvConfig, grid_step_m):
    """Every one of the ``A^G`` assignments, each drone's position on a grid (the reference)."""
    best = None
    for assignment in itertools.product(range(cfg.num_uavs), repeat=cfg.num_users):
        value, positions = 0.0, {}
        for a in set(assignment):
            members = users[[g for g in range(cfg.num_users) if assignment[g] == a]]
            positions[a], v = best_single_drone_position(members, height, cfg.area_m, grid_step_m)
            value += v
        if best is None or value < best[0] - 1e-12:
            best = (value, assignment, positions)
    return best


def _relaxed_values(params: EnvParams, cfg: EnvConfig, xy, assignment):
    """``(each user's SE alone with its drone at p_max [G], the eq. (4) team reward)``."""
    users = np.asarray(params.user_xy_m, np.float64)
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
    return alone, full


def _team_reward(cell: jax.Array, level: jax.Array, params: EnvParams, cfg: EnvConfig):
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
        return _team_reward(cell, level, params, cfg)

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


# ----------------------------------------------------------------------------- heuristics


def _reward_fn(params: EnvParams, cfg: EnvConfig):
    """Jitted team reward of a batch of (cells [B, A, 2], levels [B, G, W])."""
    return jax.jit(jax.vmap(lambda cell, level: _team_reward(cell, level, params, cfg)))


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
