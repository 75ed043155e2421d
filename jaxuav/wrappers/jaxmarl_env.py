"""jaxuav as a JaxMARL ``MultiAgentEnv`` (extra ``[jaxmarl]``), still pure JAX.

Agents are ``"uav_0" .. "uav_{A-1}"``. Everything jits and vmaps: there is no host
callback, and one object serves any number of environments under ``jax.vmap``.

* **Observations** follow ``cfg.obs_mode``. In ``"features"`` mode each agent sees
  its float vector, ``Box(0, 1, (F,))``. In ``"index"`` mode (the paper's one-hot
  state) the default is the one-hot float vector, ``Box(0, 1, (num_states,))``: JaxMARL's
  ``CTRolloutManager`` flattens, pads and concatenates observations as vectors, so
  that is what its IQL / VDN / QMIX baselines can consume. ``one_hot=False`` gives the
  int32 index with a ``Discrete(num_states)`` space instead, for learners that gather a
  weight row (as :mod:`train.algos.dqn` does); it does not go through ``CTRolloutManager``.
* **Rewards** are the agents' entries of :func:`jaxuav.step`'s reward, so they follow
  ``cfg.reward_mode`` (the team sum for every agent, or each drone's own users). Build
  JaxMARL's ``CTRolloutManager`` with :func:`rollout_manager`: the plain one sums the
  agents' rewards into ``rewards["__all__"]``, ``A`` times the team reward under
  ``reward_mode="team"``.
* **Dones.** Episodes never terminate; every agent and ``"__all__"`` are done on the
  step that reaches ``episode_length`` (a time-limit truncation). JaxMARL has no
  truncation flag, so ``infos["truncated"]`` and ``infos["terminated"]`` (``[A]``
  bool) tell them apart: a learner should bootstrap where ``truncated`` and stop
  only where ``terminated``. With ``final_observation=True`` the pre-reset
  observations are in ``infos["final_observation"]`` (``[A, ...]``), as in
  :func:`jaxuav.step`; it is off by default because one-hot observations are large.
* **Infos** also hold :func:`jaxuav.env.network_reward`'s physics entries
  (``association``, ``power_w``, ``sinr``, ``stream_reward``, ``team_reward``) and
  ``uav_xy_m``.
* **Auto-reset** is the base class's: ``step`` calls :meth:`step_env` and, when
  ``dones["__all__"]``, :meth:`reset` with the second half of the key. That is the same
  key split as :func:`jaxuav.step`, so the two give the same numbers on the same keys.

JaxMARL's ``make`` knows only its own environments, so build this one directly::

    env = JaxMARLEnv(EnvConfig(), users_seed=0)
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxmarl.environments.multi_agent_env import MultiAgentEnv
from jaxmarl.environments.spaces import Box, Discrete

from jaxuav.config import EnvConfig, EnvParams, default_params
from jaxuav.env import (
    EnvState,
    as_action_index,
    observation_size,
    observation_space,
    observe,
    reset_env,
    time_limit_reached,
)
from jaxuav.env import step_env as core_step_env


class JaxMARLEnv(MultiAgentEnv):
    """A JaxMARL multi-agent environment over :func:`jaxuav.reset` / :func:`jaxuav.step`.

    Args:
      cfg: static configuration (default :class:`jaxuav.EnvConfig`).
      params: physical constants; default ``default_params(cfg, key(users_seed), **physical)``.
      users_seed: seed of the user drop when ``params`` is not given.
      one_hot: in ``"index"`` mode, observe one-hot float vectors (default) or int32 indices.
      final_observation: also return the pre-reset observations in ``infos``.
      **physical: :class:`jaxuav.EnvParams` overrides when ``params`` is not given.
    """

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        params: EnvParams | None = None,
        users_seed: int = 0,
        one_hot: bool = True,
        final_observation: bool = False,
        **physical,
    ):
        cfg = cfg or EnvConfig()
        super().__init__(num_agents=cfg.num_uavs)
        self.cfg = cfg
        self.params = (
            params
            if params is not None
            else default_params(cfg, jax.random.key(users_seed), **physical)
        )
        self.one_hot = one_hot and cfg.obs_mode == "index"
        self.final_observation = final_observation
        self.agents = [f"uav_{a}" for a in range(cfg.num_uavs)]
        if cfg.obs_mode != "index":
            low = observation_space(cfg).low
            observation = Box(low, 1.0, (observation_size(cfg),), jnp.float32)
        elif self.one_hot:
            observation = Box(0.0, 1.0, (cfg.num_states,), jnp.float32)
        else:
            observation = Discrete(cfg.num_states)
        self.observation_spaces = {a: observation for a in self.agents}
        self.action_spaces = {a: Discrete(cfg.num_actions) for a in self.agents}

    @property
    def name(self) -> str:
        return "jaxuav_UAVMIMO"

    @property
    def agent_classes(self) -> dict:
        return {"uav": list(self.agents)}

    def _per_agent_obs(self, obs: jax.Array) -> jax.Array:
        if self.one_hot:
            return jax.nn.one_hot(obs, self.cfg.num_states, dtype=jnp.float32)
        return obs

    def _as_dict(self, stacked: jax.Array) -> dict:
        return {agent: stacked[a] for a, agent in enumerate(self.agents)}

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: jax.Array) -> tuple[dict, EnvState]:
        obs, state = reset_env(key, self.params, self.cfg)
        return self._as_dict(self._per_agent_obs(obs)), state

    def get_obs(self, state: EnvState) -> dict:
        return self._as_dict(self._per_agent_obs(observe(state, self.cfg, self.params)))

    def step_env(self, key: jax.Array, state: EnvState, actions: dict):
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise KeyError(
                f"actions has no entry for agent {missing[0]!r}: expected one action for "
                f"each of {self.agents}"
            )
        # Each agent's action is checked on its own: no dtype or wrap-around slips through.
        action = jnp.stack([as_action_index(actions[agent], self.cfg) for agent in self.agents])
        obs, state, reward, terminated, info = core_step_env(
            key, state, action, self.params, self.cfg
        )
        truncated = time_limit_reached(state.time, self.cfg)
        done = terminated | truncated
        per_agent = self._per_agent_obs(obs)
        infos = dict(info)
        infos["terminated"] = jnp.broadcast_to(terminated, (self.num_agents,))
        infos["truncated"] = jnp.broadcast_to(truncated, (self.num_agents,))
        if self.final_observation:
            infos["final_observation"] = per_agent
        dones = {agent: done for agent in self.agents}
        dones["__all__"] = done
        return self._as_dict(per_agent), state, self._as_dict(reward), dones, infos

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state: EnvState) -> dict:
        del state
        return {agent: jnp.ones((self.cfg.num_actions,), bool) for agent in self.agents}


def rollout_manager(env, batch_size: int, **kwargs):
    """JaxMARL's ``CTRolloutManager`` over ``env`` with ``rewards["__all__"]`` the team's.

    ``CTRolloutManager`` sets ``rewards["__all__"]`` to the sum of the agents' rewards, and
    JaxMARL's VDN and QMIX baselines train on it. With ``reward_mode="team"`` every drone's
    reward is already the team reward, so that sum is ``A`` times it; JaxMARL's own
    shared-reward environments (SMAX, Overcooked, Hanabi) take one agent's reward there
    instead, and so does this manager. With ``reward_mode="per_agent"`` the drones' rewards
    sum to the team reward and the default stays. ``env`` is a :class:`JaxMARLEnv`, or one
    wrapped (``LogWrapper``); ``kwargs`` go to ``CTRolloutManager``.
    """
    from jaxmarl.wrappers.baselines import CTRolloutManager

    manager = CTRolloutManager(env, batch_size=batch_size, **kwargs)
    base = env
    while not isinstance(base, JaxMARLEnv) and hasattr(base, "_env"):
        base = base._env
    if not isinstance(base, JaxMARLEnv):
        raise TypeError(f"env is {type(env).__name__}: allowed a JaxMARLEnv, or one wrapped")
    if base.cfg.reward_mode == "team":
        first = manager.training_agents[0]
        manager.global_reward = lambda rewards: rewards[first]
    return manager
