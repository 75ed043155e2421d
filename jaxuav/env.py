"""The multi-drone RL environment of docs/model.md §5 as pure functions.

One step, for every drone ``a`` acting in index order:

* **actions** (per drone, ``4 + 2|G||W|`` of them, A15): ``0..3`` move one
  lattice step N (+y), S (-y), E (+x), W (-x); a move off the area leaves the
  drone where it is. ``4 + 2s`` / ``5 + 2s`` raise / lower the power level of
  stream ``s = g·|W| + w`` by one (clipped to ``0..n``) and put the drone's
  cursor on ``(g, w)``. An action outside ``0 .. num_actions - 1`` is a no-op,
  also under ``jit``; with ``power_action_scope="own_users"`` a power action on
  a user the drone does not serve is a no-op too.
* then association to the nearest drone, the per-user power budget, eq. (4),
  and the reward of seed eq. (5): the team sum over distinct streams,
  given to every drone (or each drone's own users' streams, ``per_agent``).
* **observation** per drone: ``"index"`` mode is the paper's one-hot state as
  an int32 index ``((cell·|G| + g)·|W| + w)·(n+1) + L[g, w]`` of own lattice
  cell, cursor user and pilot and that stream's level (A14; a network gathers
  a weight row instead of multiplying a one-hot vector). ``"features"`` mode
  is ``[x/area, y/area, onehot(g), onehot(w), L/n]`` (float, size
  ``2 + |G| + |W| + |G||W|``), all in ``[0, 1]``. ``"relative"`` mode (beyond the
  paper) is ``"features"`` followed by ``[(u_g - q_a) / area for every user g,
  (q_b - q_a) / area for every other drone b]`` (each an ``(x, y)`` pair, in
  ``[-1, 1]``; size ``"features" + 2|G| + 2(|A| - 1)``): a drone sees where every user
  and every other drone is, and (through the levels) each user's pilot and level.
* **users**: one drop for the whole run (``users="fixed"``, ``params.user_xy_m``), or a
  new drop at every reset (``users="per_episode"``, kept in ``state.user_xy_m`` and
  reported in ``info["user_xy_m"]``).
* **episode**: ``episode_length`` steps, ended by truncation, never termination.

:func:`step` auto-resets: when ``truncated`` it returns the reset state and
observation, with the last observation of the finished episode in
``info["final_observation"]``. The reset branch is computed every step (it is
cheap: no randomness unless ``start="random"``) and selected with ``lax.select``.

Example::

    cfg = jaxuav.EnvConfig()
    params = jaxuav.default_params(cfg, jax.random.key(0))
    obs, state = jaxuav.reset(key, params, cfg)
    action = jnp.array([0, 4], jnp.int32)       # drone 0 flies north, drone 1 raises (u0, w0)
    obs, state, reward, terminated, truncated, info = jaxuav.step(key, state, action, params, cfg)
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxuav import physics
from jaxuav.config import EnvConfig, EnvParams, default_params, float_dtype, level_power_w
from jaxuav.drops import sample_drop
from jaxuav.spaces import Box, Discrete

# N, S, E, W as (dx, dy) lattice steps.
MOVES = ((0, 1), (0, -1), (1, 0), (-1, 0))
NUM_MOVES = len(MOVES)


@struct.dataclass
class EnvState:
    """Immutable environment state; every field has an explicit dtype.

    Attributes:
      uav_cell: ``[num_uavs, 2]`` int32 lattice indices ``(ix, iy)``; position = index · Δ.
      power_level: ``[num_users, num_pilots]`` int32 level ``L`` in ``0..n`` (0 = off).
      cursor: ``[num_uavs, 2]`` int32 ``(user, pilot)`` each drone last acted on.
      time: ``[]`` int32 steps taken in this episode.
      user_xy_m: ``[num_users, 2]`` m, this episode's drop with ``users="per_episode"``;
        ``None`` with ``users="fixed"``, where the drop is ``params.user_xy_m`` (so the
        paper's state, and its checkpoints, are unchanged).
    """

    uav_cell: jax.Array
    power_level: jax.Array
    cursor: jax.Array
    time: jax.Array
    user_xy_m: jax.Array | None = None


def observation_size(cfg: EnvConfig) -> int:
    """Length of one drone's float observation (``"features"`` or ``"relative"``)."""
    features = 2 + cfg.num_users + cfg.num_pilots + cfg.num_streams
    if cfg.obs_mode == "relative":
        return features + 2 * cfg.num_users + 2 * (cfg.num_uavs - 1)
    return features


def observation_space(cfg: EnvConfig) -> Discrete | Box:
    """One drone's observation space: ``Discrete(num_states)``, or a ``Box`` of floats.

    ``"features"`` lies in ``[0, 1]``; ``"relative"`` in ``[-1, 1]`` (its offsets).
    """
    if cfg.obs_mode == "index":
        return Discrete(cfg.num_states)
    low = -1.0 if cfg.obs_mode == "relative" else 0.0
    return Box(low, 1.0, (observation_size(cfg),))


def action_space(cfg: EnvConfig) -> Discrete:
    """Joint action space, one ``Discrete(num_actions)`` entry per drone."""
    return Discrete(cfg.num_actions, (cfg.num_uavs,))


def uav_xy_m(state: EnvState, cfg: EnvConfig) -> jax.Array:
    """Drone ground positions ``[num_uavs, 2]`` m."""
    return state.uav_cell.astype(float_dtype()) * cfg.lattice_spacing_m


def users_xy_m(state: EnvState, params: EnvParams | None) -> jax.Array:
    """This episode's drop ``[num_users, 2]`` m: the state's, else ``params.user_xy_m``."""
    if state.user_xy_m is not None:
        return state.user_xy_m
    if params is None:
        raise ValueError("the drop is params.user_xy_m (users='fixed'): pass params")
    return params.user_xy_m


def relative_offsets(state: EnvState, user_xy_m: jax.Array, cfg: EnvConfig) -> jax.Array:
    """Each drone's offsets ``[num_uavs, 2G + 2(A-1)]`` in ``[-1, 1]``, over ``area_m``.

    First ``(x_g - x_a, y_g - y_a)`` for every user ``g``, then the same for every other
    drone in index order (drone ``a`` itself left out).
    """
    dtype = float_dtype()
    xy = uav_xy_m(state, cfg)
    to_users = (user_xy_m[None, :, :] - xy[:, None, :]) / cfg.area_m  # [A, G, 2]
    to_uavs = (xy[None, :, :] - xy[:, None, :]) / cfg.area_m  # [A, A, 2]
    others = np.array(  # int32 even when empty: one drone has no other drones
        [[b for b in range(cfg.num_uavs) if b != a] for a in range(cfg.num_uavs)], np.int32
    )
    to_others = jnp.take_along_axis(to_uavs, others.reshape(cfg.num_uavs, -1, 1), axis=1)
    return jnp.concatenate(
        [to_users.reshape(cfg.num_uavs, -1), to_others.reshape(cfg.num_uavs, -1)], axis=1
    ).astype(dtype)


def observe(state: EnvState, cfg: EnvConfig, params: EnvParams | None = None) -> jax.Array:
    """Per-drone observations: ``[num_uavs]`` int32 (index) or ``[num_uavs, F]`` float.

    ``"relative"`` needs the drop: the state's, or ``params.user_xy_m`` (pass ``params``).
    """
    g, w = state.cursor[:, 0], state.cursor[:, 1]
    under_cursor = jax.vmap(_stream_mask, in_axes=(0, 0, None))(g, w, cfg)  # [A, G, W]
    level = jnp.sum(jnp.where(under_cursor, state.power_level, 0), axis=(1, 2))
    if cfg.obs_mode == "index":
        cell = state.uav_cell[:, 1] * cfg.lattice_side + state.uav_cell[:, 0]
        index = ((cell * cfg.num_users + g) * cfg.num_pilots + w) * (cfg.num_power_levels + 1)
        return (index + level).astype(jnp.int32)
    dtype = float_dtype()
    position = state.uav_cell.astype(dtype) / (cfg.lattice_side - 1)
    levels = state.power_level.reshape(-1).astype(dtype) / cfg.num_power_levels
    features = [
        position,
        jax.nn.one_hot(g, cfg.num_users, dtype=dtype),
        jax.nn.one_hot(w, cfg.num_pilots, dtype=dtype),
        jnp.broadcast_to(levels, (cfg.num_uavs, cfg.num_streams)),
    ]
    if cfg.obs_mode == "relative":
        features.append(relative_offsets(state, users_xy_m(state, params), cfg))
    return jnp.concatenate(features, axis=1)


def reset_env(key: jax.Array, params: EnvParams, cfg: EnvConfig) -> tuple[jax.Array, EnvState]:
    """Start an episode: drones at their start points, every power level off, cursors at (0, 0).

    Users never move within an episode. With ``cfg.users == "fixed"`` (the paper's) they
    stand on ``params.user_xy_m`` for the whole run (docs/model.md §5); with
    ``"per_episode"`` the reset draws a new drop from ``key``
    (:func:`jaxuav.drops.sample_drop`) and keeps it in the state, so the auto-reset of
    :func:`step` starts every episode on a new drop. With ``cfg.start == "random"`` the
    drones start on distinct lattice points drawn from ``key``.

    Returns:
      ``(obs, state)``.
    """
    user_xy_m = None
    if cfg.users == "per_episode":  # the fixed path keeps its key (and its numbers)
        key, key_drop = jax.random.split(key)
        user_xy_m = sample_drop(key_drop, cfg)
    if cfg.start == "random":
        flat = jax.random.choice(key, cfg.num_cells, (cfg.num_uavs,), replace=False)
        cell = jnp.stack([flat % cfg.lattice_side, flat // cfg.lattice_side], axis=-1)
    else:
        cell = jnp.round(params.uav_start_xy_m / cfg.lattice_spacing_m)
    state = EnvState(
        uav_cell=cell.astype(jnp.int32),
        power_level=jnp.zeros((cfg.num_users, cfg.num_pilots), jnp.int32),
        cursor=jnp.zeros((cfg.num_uavs, 2), jnp.int32),
        time=jnp.zeros((), jnp.int32),
        user_xy_m=user_xy_m,
    )
    return observe(state, cfg, params), state


def apply_actions(
    state: EnvState, action: jax.Array, params: EnvParams, cfg: EnvConfig
) -> EnvState:
    """Apply every drone's action, in drone-index order, to positions, levels and cursors."""
    action = as_action_index(action, cfg)
    chex.assert_shape(action, (cfg.num_uavs,))
    valid = (action >= 0) & (action < cfg.num_actions)
    # One gather from a static decode table: integer // and % would be re-expanded (sign
    # fix-ups and all) into every fused consumer of the decoded values.
    decoded = jnp.asarray(action_table(cfg))[jnp.where(valid, action, cfg.num_actions)]
    step_xy, user, pilot, delta = decoded[:, 0:2], decoded[:, 2], decoded[:, 3], decoded[:, 4]
    uav_cell = jnp.clip(state.uav_cell + step_xy, 0, cfg.lattice_side - 1)
    is_power = delta != 0
    if cfg.power_action_scope == "own_users":
        beta = _gains(uav_xy_m(state, cfg), users_xy_m(state, params), params, cfg)
        is_power &= physics.associate(beta)[user] == jnp.arange(cfg.num_uavs)
        delta = delta * is_power

    level = state.power_level
    # Drones act one after another (docs/model.md §5); the loop is over a static, small count, and
    # a mask update instead of a scatter keeps the step one fused elementwise kernel.
    for agent in range(cfg.num_uavs):
        target = _stream_mask(user[agent], pilot[agent], cfg)
        level = jnp.where(target, jnp.clip(level + delta[agent], 0, cfg.num_power_levels), level)
    cursor = jnp.where(is_power[:, None], jnp.stack([user, pilot], axis=-1), state.cursor)
    return state.replace(uav_cell=uav_cell, power_level=level, cursor=cursor)


def as_action_index(action, cfg: EnvConfig) -> jax.Array:
    """``action`` as int32 indices, every out-of-range value kept out of range.

    Actions are indices: a float, bool or complex dtype raises ``TypeError`` naming it (a
    static check, free under jit). A wider integer is clipped to ``[-1, num_actions]``
    before it is narrowed to int32, so that no value wraps around onto a real action;
    a concrete array is clipped on the host, before JAX narrows it (x64 off).
    """
    xp = jnp if isinstance(action, jax.Array) else np
    action = xp.asarray(action)
    if not np.issubdtype(action.dtype, np.integer):
        raise TypeError(
            f"action has dtype {action.dtype}: allowed an integer dtype (indices "
            f"0..{cfg.num_actions - 1}; any other integer is a no-op)"
        )
    if action.dtype != np.int32:
        low = 0 if np.issubdtype(action.dtype, np.unsignedinteger) else -1
        action = xp.clip(action, np.asarray(low, action.dtype), cfg.num_actions)
    return jnp.asarray(action).astype(jnp.int32)


@functools.lru_cache(maxsize=64)
def action_table(cfg: EnvConfig) -> np.ndarray:
    """Decode table ``[num_actions + 1, 5]`` int32 of ``(dx, dy, user, pilot, delta)``.

    Row ``a`` is action ``a`` (module docstring); the last row is the no-op that every
    out-of-range action maps to.
    """
    table = np.zeros((cfg.num_actions + 1, 5), np.int32)
    table[:NUM_MOVES, 0:2] = MOVES
    for stream in range(cfg.num_streams):
        user, pilot = divmod(stream, cfg.num_pilots)
        for sign, offset in ((1, 0), (-1, 1)):
            table[NUM_MOVES + 2 * stream + offset, 2:5] = (user, pilot, sign)
    return table


def _stream_mask(user: jax.Array, pilot: jax.Array, cfg: EnvConfig) -> jax.Array:
    """``[G, W]`` bool, True only at ``(user, pilot)``."""
    return (jnp.arange(cfg.num_users)[:, None] == user) & (
        jnp.arange(cfg.num_pilots)[None, :] == pilot
    )


def _gains(xy_m: jax.Array, user_xy_m: jax.Array, params: EnvParams, cfg: EnvConfig):
    return physics.gains(xy_m, user_xy_m, params, cfg.beta_convention)


def network_reward(state: EnvState, params: EnvParams, cfg: EnvConfig) -> dict[str, jax.Array]:
    """Association, budget-scaled powers, eq. (4) SINR and the eq. (5) rewards for a state.

    Returns a dict of ``association [G]`` int32, ``power_w [G, W]`` (after the
    budget), ``sinr [G, W]``, ``stream_reward [G, W]`` (``SE · p / p_max``),
    ``team_reward []`` and ``agent_reward [A]`` (per ``cfg.reward_mode``).
    """
    xy_m = uav_xy_m(state, cfg)
    beta = _gains(xy_m, users_xy_m(state, params), params, cfg)
    association = physics.associate(beta)
    requested_w = level_power_w(state.power_level, params, cfg)
    power_w = physics.apply_power_budget(requested_w, params.p_max_w)
    gamma = physics.sinr_from_gains(
        beta,
        association,
        power_w,
        physics.pilot_power(power_w, params.p_max_w, cfg.pilot_power),
        params.noise_w,
        params.num_antennas,
        params.pilot_length,
        cfg.mu_mode,
    )
    per_stream = physics.stream_reward(gamma, power_w, params.p_max_w)
    team = physics.unrolled_sum(physics.unrolled_sum(per_stream, axis=1), axis=0)
    if cfg.reward_mode == "team":
        agent = jnp.broadcast_to(team, (cfg.num_uavs,))
    else:
        serving = association[:, None] == jnp.arange(cfg.num_uavs)
        agent = jnp.sum(jnp.where(serving, jnp.sum(per_stream, axis=1, keepdims=True), 0.0), 0)
    return {
        "association": association,
        "power_w": power_w,
        "sinr": gamma,
        "stream_reward": per_stream,
        "team_reward": team,
        "agent_reward": agent,
    }


def step_env(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams, cfg: EnvConfig
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
    """One environment step without auto-reset.

    Args:
      key: unused by the deterministic dynamics; kept for the gymnax signature.
      state: current :class:`EnvState`.
      action: ``[num_uavs]`` int actions (see module docstring).
      params: physical constants.
      cfg: static configuration.

    Returns:
      ``(obs, state, reward [A], terminated [], info)``; ``info`` holds the
      :func:`network_reward` breakdown and ``uav_xy_m [A, 2]``.
    """
    del key
    state = apply_actions(state, action, params, cfg)
    state = state.replace(time=state.time + 1)
    out = network_reward(state, params, cfg)
    info = {k: v for k, v in out.items() if k != "agent_reward"}
    info["uav_xy_m"] = uav_xy_m(state, cfg)
    if state.user_xy_m is not None:
        info["user_xy_m"] = state.user_xy_m
    return observe(state, cfg, params), state, out["agent_reward"], jnp.zeros((), bool), info


def time_limit_reached(time, cfg: EnvConfig):
    """Whether an episode ``time`` steps old ends by truncation: the one rule of the
    environment and its adapters (docs/model.md §5). Works on JAX and numpy values."""
    return time >= cfg.episode_length


def reset(key: jax.Array, params: EnvParams, cfg: EnvConfig) -> tuple[jax.Array, EnvState]:
    """Public reset: ``(obs, state)``; see :func:`reset_env`."""
    return reset_env(key, params, cfg)


def step(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams, cfg: EnvConfig
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
    """Public step with auto-reset at the time limit.

    Returns:
      ``(obs, state, reward, terminated, truncated, info)``: ``reward`` is
      ``[num_uavs]``; ``terminated`` is always False; ``truncated`` is True on
      the last step of an episode, when ``obs``/``state`` already belong to the
      next episode and ``info["final_observation"]`` holds the last
      observation of the finished one. ``info`` also repeats ``terminated``
      and ``truncated``.
    """
    key_step, key_reset = jax.random.split(key)
    obs_step, state_step, reward, terminated, info = step_env(key_step, state, action, params, cfg)
    truncated = time_limit_reached(state_step.time, cfg)
    done = terminated | truncated
    obs_reset, state_reset = reset_env(key_reset, params, cfg)
    state = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), state_reset, state_step)
    obs = jax.lax.select(done, obs_reset, obs_step)
    info = dict(info, terminated=terminated, truncated=truncated, final_observation=obs_step)
    return obs, state, reward, terminated, truncated, info


@dataclasses.dataclass(frozen=True)
class UAVEnv:
    """The functions above bound to one static :class:`EnvConfig` (hashable, jit-static).

    This is the interface the trainer accepts from any environment:
    ``reset(key, params)``, ``step(key, state, action, params)``,
    ``num_agents``, ``num_actions`` and ``observation_space``.
    """

    cfg: EnvConfig

    @property
    def num_agents(self) -> int:
        return self.cfg.num_uavs

    @property
    def num_actions(self) -> int:
        return self.cfg.num_actions

    @property
    def observation_space(self) -> Discrete | Box:
        return observation_space(self.cfg)

    @property
    def action_space(self) -> Discrete:
        return action_space(self.cfg)

    @property
    def episode_length(self) -> int:
        return self.cfg.episode_length

    def default_params(self, key: jax.Array, **physical) -> EnvParams:
        return default_params(self.cfg, key, **physical)

    def reset(self, key: jax.Array, params: EnvParams):
        return reset(key, params, self.cfg)

    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        return step(key, state, action, params, self.cfg)


ENV_IDS = ("UAVMIMO-v0",)


def make(env_id: str = "UAVMIMO-v0", **config) -> UAVEnv:
    """``UAVEnv`` for a registered id; keyword arguments are :class:`EnvConfig` fields."""
    if env_id not in ENV_IDS:
        raise ValueError(f"{env_id} is not registered; registered ids: {ENV_IDS}")
    return UAVEnv(EnvConfig(**config))
