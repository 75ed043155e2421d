"""The jitted environment driven one step at a time from Python, with numpy in and out.

Both adapters (:mod:`jaxuav.wrappers.gymnasium_env`, :mod:`jaxuav.wrappers.pettingzoo_env`)
sit on this class, so they share one compiled ``reset``, one compiled ``step`` and one
action check. Episodes end by truncation after ``cfg.episode_length`` steps; there is
no auto-reset here (Gymnasium and PettingZoo callers reset themselves).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from jaxuav.config import EnvConfig, EnvParams, default_params, validate_params
from jaxuav.env import (
    network_reward,
    reset_env,
    step_env,
    time_limit_reached,
    uav_xy_m,
    users_xy_m,
)
from jaxuav.render import render_rgb

#: ``info`` entries passed on to the adapters' callers, as numpy arrays.
INFO_KEYS = ("team_reward", "stream_reward", "sinr", "power_w", "association", "uav_xy_m")


RENDER_MODES = ("rgb_array",)


def check_render_mode(render_mode: str | None) -> str | None:
    if render_mode not in (None, *RENDER_MODES):
        raise ValueError(
            f"render_mode={render_mode!r} is out of range: allowed None or {RENDER_MODES}"
        )
    return render_mode


class HostEnv:
    """One environment instance whose state lives on the host between jitted calls.

    Args:
      cfg: static configuration.
      params: physical constants; default: :func:`jaxuav.default_params` with users
        drawn from ``users_seed`` and ``physical`` overrides (e.g. ``num_antennas``).
    """

    def __init__(
        self, cfg: EnvConfig, params: EnvParams | None = None, users_seed: int = 0, **physical
    ):
        if params is None:
            params = default_params(cfg, jax.random.key(users_seed), **physical)
        elif physical:
            raise ValueError(f"physical overrides {sorted(physical)} need params=None")
        validate_params(params, cfg)
        self.cfg, self.params = cfg, params
        self._reset = jax.jit(functools.partial(reset_env, cfg=cfg))

        def advance(key, state, actions, params):
            # One compiled call and one host transfer per step: the key split, the
            # step, and only the info entries the adapters hand on.
            key, key_step = jax.random.split(key)
            obs, state, reward, _, info = step_env(key_step, state, actions, params, cfg)
            return key, state, (obs, reward, state.time, {k: info[k] for k in INFO_KEYS})

        self._advance = jax.jit(advance)
        self._association = jax.jit(
            lambda state, params: network_reward(state, params, cfg)["association"]
        )
        self._uav_xy_m = jax.jit(functools.partial(uav_xy_m, cfg=cfg))
        self.state = None
        self._key = None

    def reset(self, seed: int) -> np.ndarray:
        """Start an episode from ``seed``; returns per-drone observations ``[A]`` or ``[A, F]``."""
        self._key, key = jax.random.split(jax.random.key(seed))
        obs, self.state = self._reset(key, self.params)
        return np.asarray(obs)

    def check_actions(self, actions) -> np.ndarray:
        """``[num_uavs]`` int actions, or ValueError naming the allowed range."""
        arr = np.asarray(actions)
        allowed = f"{self.cfg.num_uavs} integers in [0, {self.cfg.num_actions - 1}]"
        if (
            arr.shape != (self.cfg.num_uavs,)
            or not np.issubdtype(arr.dtype, np.integer)
            or np.any(arr < 0)
            or np.any(arr >= self.cfg.num_actions)
        ):
            raise ValueError(f"action {actions!r} is out of range: allowed {allowed}")
        return arr.astype(np.int32)

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, bool, dict]:
        """``(obs, agent_reward [A], truncated, info)``; call :meth:`reset` first."""
        if self.state is None:
            raise RuntimeError("step() called before reset()")
        actions = self.check_actions(actions)
        self._key, self.state, out = self._advance(self._key, self.state, actions, self.params)
        obs, reward, time, info = jax.device_get(out)
        return obs, reward, bool(time_limit_reached(int(time), self.cfg)), info

    def render(self, size: int = 400) -> np.ndarray:
        """``[size, size, 3]`` uint8 picture of the current state (see :mod:`jaxuav.render`)."""
        if self.state is None:
            raise RuntimeError("render() called before reset()")
        return render_rgb(
            np.asarray(self._uav_xy_m(self.state)),
            np.asarray(users_xy_m(self.state, self.params)),  # this episode's drop
            np.asarray(self._association(self.state, self.params)),
            self.cfg,
            size,
        )
