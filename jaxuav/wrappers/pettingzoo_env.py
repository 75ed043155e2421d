"""A PettingZoo ``ParallelEnv`` with one agent per drone (extra ``[pettingzoo]``).

Agents are ``"uav_0" .. "uav_{A-1}"``; each acts through ``Discrete(num_actions)``
and observes its own ``obs_mode`` observation (``Discrete(num_states)`` or
``Box(0, 1, (F,), float32)``). Each agent's reward is its entry of the
environment's agent reward (the team sum in ``reward_mode="team"``, the own
users' streams in ``"per_agent"``). All agents are truncated together after
``episode_length`` steps and then leave ``agents``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from jaxuav.config import EnvConfig, EnvParams
from jaxuav.env import observation_size, observation_space
from jaxuav.wrappers.host import RENDER_MODES, HostEnv, check_render_mode


class UAVParallelEnv(ParallelEnv):
    """jaxuav as a PettingZoo parallel environment (arguments as :class:`GymnasiumEnv`)."""

    metadata = {"name": "jaxuav_uavmimo_v0", "render_modes": list(RENDER_MODES), "render_fps": 4}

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
        self.cfg = cfg
        self.core = HostEnv(cfg, params, users_seed, **physical)
        self.possible_agents = [f"uav_{a}" for a in range(cfg.num_uavs)]
        self.agents: list[str] = []
        self._rng = np.random.default_rng()
        # One space object per agent, built once: the API asks for the same object each call.
        if cfg.obs_mode == "index":
            observation = spaces.Discrete(cfg.num_states)
        else:
            width, low = observation_size(cfg), observation_space(cfg).low
            observation = spaces.Box(low, 1.0, (width,), np.float32)
        self._observation_spaces = {a: observation for a in self.possible_agents}
        self._action_spaces = {a: spaces.Discrete(cfg.num_actions) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def _observations(self, obs: np.ndarray) -> dict[str, Any]:
        if self.cfg.obs_mode == "index":
            return {a: np.int64(obs[i]) for i, a in enumerate(self.possible_agents)}
        return {a: obs[i].astype(np.float32) for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        obs = self.core.reset(int(self._rng.integers(0, 2**31 - 1)))
        self.agents = list(self.possible_agents)
        return self._observations(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        if set(actions) != set(self.agents):
            raise ValueError(
                f"actions for {sorted(actions)} are out of range: allowed exactly one action "
                f"for each live agent {self.agents}"
            )
        joint = []
        for agent in self.possible_agents:
            if not self.action_space(agent).contains(actions[agent]):
                raise ValueError(
                    f"action {actions[agent]!r} of {agent} is out of range: allowed "
                    f"{self.action_space(agent)}"
                )
            joint.append(int(actions[agent]))
        obs, reward, truncated, info = self.core.step(np.asarray(joint, np.int64))
        agents = self.agents
        rewards = {a: float(reward[i]) for i, a in enumerate(agents)}
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        infos = {a: dict(info) for a in agents}
        if truncated:
            self.agents = []
        return self._observations(obs), rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode == "rgb_array":
            return self.core.render()
        return None
