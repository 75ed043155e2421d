"""The paper's relaxed centralized optimum: corrected eq. (8), solved exactly.

:func:`relaxed_optimum` places drones at fixed height to minimise ``Σ_g log2 d_{a(g), g}``
(docs/model.md §4): each user subset is solved for one drone (directly above one user;
the closed form of §4 for two; a multi-start grid search with local refinement for more),
and a DP over subsets splits the users among the drones. It reports the
interference-free value (the paper's benchmark; ×episode_length for an episode) and full
eq. (4) at those positions with distinct pilots at p_max. The closed forms hold for a
gain that is a power law of distance, β ∝ d^-α, and :func:`require_power_law` refuses
any other.
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np

from jaxuav import physics
from jaxuav.config import EnvConfig, EnvParams, float_dtype

#: Horizontal offsets (m) at which :func:`require_power_law` probes the gain.
_PROBE_OFFSETS_M = (0.0, 30.0, 100.0, 300.0, 1000.0)


def require_power_law(params: EnvParams, cfg: EnvConfig) -> None:
    """``ValueError`` unless ``physics.gains`` under ``params`` is ``β = ζ d^-α'``.

    The closed forms of :func:`best_single_drone_position` and the log-distance objective
    of eq. (8) are derived for a gain that is a power law of the 3-D distance (any
    exponent: both beta conventions qualify). A gain of another shape (a breakpoint, a
    line-of-sight probability, shadowing) would make them silently wrong, so the probe
    checks that ``log β`` is affine in ``log d`` with a negative slope.
    """
    offsets = np.asarray(_PROBE_OFFSETS_M)
    users = np.stack([offsets, np.zeros_like(offsets)], axis=-1)
    beta = np.asarray(
        physics.gains(jnp.zeros((1, 2)), jnp.asarray(users), params, cfg.beta_convention),
        np.float64,
    )[:, 0]
    log_d = 0.5 * np.log(offsets**2 + float(params.height_m) ** 2)
    log_beta = np.log(beta)
    slope = np.diff(log_beta) / np.diff(log_d)
    if not (np.all(np.isfinite(slope)) and slope[0] < 0 and np.ptp(slope) <= 1e-3 * -slope[0]):
        raise ValueError(
            "relaxed_optimum: the closed forms of docs/model.md §4 hold for a gain "
            "β = ζ d^-α only, and physics.gains under these params is not a power law of "
            f"distance (local exponents {np.round(-slope, 4).tolist()}): use "
            "exact_lattice_optimum or best_response instead"
        )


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
    require_power_law(params, cfg)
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
