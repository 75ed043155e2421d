"""A ``gymnasium.Env`` over the jitted jaxuav core (extra ``[gymnasium]``).

One drone acts through ``Discrete(num_actions)``; several drones act jointly
through ``MultiDiscrete([num_actions] * num_uavs)``. The observation is the
configured ``obs_mode``: ``"index"`` gives ``Discrete(num_states)`` (one drone) or
``MultiDiscrete`` (several), ``"features"`` gives ``Box(0, 1, (F,))`` or
``(num_uavs · F,)`` float32 (the drones' feature vectors concatenated, flat as
Stable-Baselines3's MLP policies expect). The reward is the team sum spectral efficiency of
seed eq. (5) (every drone's reward in the default ``reward_mode="team"``).
Episodes are truncated after ``episode_length`` steps, never terminated.

``reset(seed=s)`` seeds Gymnasium's ``np_random`` and draws the JAX key from it,
so the same seed replays the same episode. ``render()`` (``render_mode="rgb_array"``)
returns drones, users and their association as an RGB array.

``import jaxuav`` registers ``"jaxuav/UAVMIMO-v0"`` with ``gymnasium.make`` (with
``max_episode_steps`` the default ``episode_length``, 2000; pass ``max_episode_steps`` to
``gymnasium.make`` beside a ``cfg`` of another length).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from jaxuav.config import EnvConfig, EnvParams
from jaxuav.env import observation_size, observation_space
from jaxuav.wrappers.host import RENDER_MODES, HostEnv, check_render_mode

ENV_ID = "jaxuav/UAVMIMO-v0"


class GymnasiumEnv(gymnasium.Env):
    """jaxuav as a single-agent Gymnasium environment.

    Args:
      cfg: static configuration (default: the paper's 2 drones, 2 users, 2 pilots).
      params: physical constants; default from ``users_seed`` and ``physical``.
      render_mode: ``None`` or ``"rgb_array"``.
      users_seed: seed of the user drop when ``params`` is None.
      **physical: :func:`jaxuav.default_params` overrides, e.g. ``num_antennas=50``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4}

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        params: EnvParams | None = None,
        render_mode: str | None = None,
        users_seed: int = 0,
        **physical,
    ):
        cfg = cfg or EnvConfig()
        self.render_mode = check_render_mode(render_mode)
        self.core = HostEnv(cfg, params, users_seed, **physical)
        self.cfg = cfg
        many = cfg.num_uavs > 1
        if many:
            self.action_space = spaces.MultiDiscrete([cfg.num_actions] * cfg.num_uavs)
        else:
            self.action_space = spaces.Discrete(cfg.num_actions)
        if cfg.obs_mode == "index":
            self.observation_space = (
                spaces.MultiDiscrete([cfg.num_states] * cfg.num_uavs)
                if many
                else spaces.Discrete(cfg.num_states)
            )
        else:
            width, low = observation_size(cfg), observation_space(cfg).low
            self.observation_space = spaces.Box(low, 1.0, (cfg.num_uavs * width,), np.float32)

    def _observation(self, obs: np.ndarray):
        if self.cfg.obs_mode == "index":
            return obs.astype(np.int64) if self.cfg.num_uavs > 1 else np.int64(obs[0])
        return obs.astype(np.float32).reshape(-1)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs = self.core.reset(int(self.np_random.integers(0, 2**31 - 1)))
        return self._observation(obs), {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is out of range: allowed {self.action_space}")
        obs, _, truncated, info = self.core.step(np.reshape(np.asarray(action), (-1,)))
        reward = float(info["team_reward"])
        return self._observation(obs), reward, False, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self.core.render()
        return None


if ENV_ID not in gymnasium.registry:  # ``import jaxuav`` registers it by name already
    gymnasium.register(
        ENV_ID, entry_point=GymnasiumEnv, max_episode_steps=EnvConfig().episode_length
    )
