"""Independent DQN learners, one per drone, trained inside ``lax.scan``.

``make_train(config) -> train(key)`` compiles a whole run into one program;
``jax.jit(jax.vmap(train))`` runs seeds in parallel. The chunked driver in
:mod:`train.driver` reuses the same episode function (``make_chunk``) so that a
run checkpointed every chunk is bit-identical to a single scan.

The learner is generic: any environment object with ``reset(key, params)``,
``step(key, state, action, params)`` returning the six-tuple of
:func:`jaxuav.step` with a leading agent axis and ``info["final_observation"]``,
``num_agents``, ``num_actions`` and ``observation_space`` (``Discrete`` for
integer states, else float features) can be trained.

Per step: ε-greedy actions for every agent, one environment step, one
transition into each agent's replay memory, then one Adam step per agent on a
minibatch of 10 once the memory holds a batch. The TD target is
``r + γ (1 - terminated) max_a' Q_target(s', a')`` with ``s'`` the pre-reset
final observation, so time-limit truncation bootstraps (MODEL.md §5).

``python -m train.dqn --help`` is the command-line entry point.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

import jaxuav
from train import replay
from train.config import DQNConfig
from train.network import QNetwork, q_from_input_rows
from train.sparse_adam import sparse_adam

# Per-episode sums of these info entries are recorded when the environment provides them.
INFO_SUMS = ("team_reward", "stream_reward")


@struct.dataclass
class Carry:
    """Everything a run needs to continue: checkpointing this is checkpointing the run."""

    params: Any  # online Q-network params, leaves [num_agents, ...]
    target_params: Any
    opt_state: Any
    memory: replay.ReplayState
    env_state: Any
    obs: jax.Array  # [num_agents, ...] current observation
    key: jax.Array  # raw uint32 key data (typed keys do not serialise)
    global_step: jax.Array  # [] int32 environment steps so far
    episode: jax.Array  # [] int32 episodes so far


def make_env(config: DQNConfig):
    """The jaxuav environment and params a config describes (users from ``users_seed``)."""
    env = jaxuav.UAVEnv(config.env)
    params = env.default_params(jax.random.key(config.users_seed), num_antennas=config.num_antennas)
    return env, params


def epsilon(config: DQNConfig, step: jax.Array) -> jax.Array:
    """Exploration rate at global step ``step`` (seed eq. (2), or the linear switch)."""
    step = step.astype(jnp.float32)
    if config.eps_schedule == "exponential":
        decay = jnp.exp(-config.eps_decay * step)
        return config.eps_end + (config.eps_start - config.eps_end) * decay
    return jnp.maximum(config.eps_end, config.eps_start - config.eps_decay * step)


def make_network(config: DQNConfig, env) -> QNetwork:
    space = env.observation_space
    num_states = space.n if isinstance(space, jaxuav.spaces.Discrete) else None
    return QNetwork(env.num_actions, config.hidden_size, num_states)


def make_optimizer(config: DQNConfig) -> optax.GradientTransformation:
    if config.optimizer == "sparse_adam":
        return sparse_adam(config.learning_rate)
    return optax.adam(config.learning_rate)


def td_loss(network: QNetwork, discount: float):
    """``loss(params, target_params, batch)``: mean squared TD error over a minibatch."""

    def loss(params, target_params, batch: replay.Transition) -> jax.Array:
        q = network.apply(params, batch.obs)
        q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=1)[:, 0]
        q_next = jnp.max(network.apply(target_params, batch.next_obs), axis=1)
        not_terminal = 1.0 - batch.terminated.astype(q.dtype)
        target = batch.reward + discount * not_terminal * q_next
        return jnp.mean((q_taken - jax.lax.stop_gradient(target)) ** 2)

    return loss


def make_chunk(
    config: DQNConfig, env=None, env_params=None, network=None
) -> tuple[Callable[[jax.Array], Carry], Callable[[Carry, int], tuple[Carry, dict]]]:
    """``(init(key) -> carry, run(carry, num_episodes) -> (carry, metrics))`` for one seed.

    ``metrics`` leaves have a leading ``[num_episodes]`` axis:
    ``episode_reward [A]`` (each agent's summed reward), ``team_reward`` and
    ``stream_reward [G, W]`` (if the env reports them), ``epsilon`` (at the
    episode's end), ``loss [A]`` (mean over the episode's updates) and
    ``final_uav_xy_m [A, 2]`` (when the env reports ``uav_xy_m``). ``network``
    replaces the paper's Q-network (any flax module mapping one observation to
    ``[num_actions]``; the benchmark passes a dense one-hot reference).
    """
    if env is None:
        env, env_params = make_env(config)
    network = network or make_network(config, env)
    optimizer = make_optimizer(config)
    loss_fn = td_loss(network, config.discount)
    num_agents, num_actions = env.num_agents, env.num_actions
    batch_size = config.batch_size

    def init(key: jax.Array) -> Carry:
        key_net, key_reset, key_run = jax.random.split(key, 3)
        obs, env_state = env.reset(key_reset, env_params)
        agent_keys = jax.random.split(key_net, num_agents)
        params = jax.vmap(network.init)(agent_keys, obs)
        opt_state = jax.vmap(optimizer.init)(params)
        example = replay.Transition(
            obs=obs,
            action=jnp.zeros((num_agents,), jnp.int32),
            reward=jnp.zeros((num_agents,), jnp.float32),
            next_obs=obs,
            terminated=jnp.zeros((num_agents,), bool),
        )
        return Carry(
            params=params,
            target_params=params,
            opt_state=opt_state,
            memory=replay.init(example, config.buffer_size),
            env_state=env_state,
            obs=obs,
            key=jax.random.key_data(key_run),
            global_step=jnp.zeros((), jnp.int32),
            episode=jnp.zeros((), jnp.int32),
        )

    def learn(carry: Carry, key: jax.Array, enabled: jax.Array):
        """One Adam step per agent on a fresh minibatch; a no-op where ``enabled`` is False."""
        batch = replay.sample(carry.memory, key, batch_size)
        if config.optimizer == "sparse_adam":
            return jax.vmap(sparse_step, in_axes=(0, 0, 0, 0, None))(
                carry.params, carry.target_params, carry.opt_state, batch, enabled
            )
        loss, grads = jax.vmap(jax.value_and_grad(loss_fn))(
            carry.params, carry.target_params, batch
        )
        updates, opt_state = jax.vmap(optimizer.update)(grads, carry.opt_state, carry.params)
        # Before the memory holds a batch the step is computed and discarded: under vmap
        # over seeds a cond would become this select anyway.
        params = jax.tree.map(
            lambda n, o: jnp.where(enabled, n, o),
            optax.apply_updates(carry.params, updates),
            carry.params,
        )
        opt_state = jax.tree.map(lambda n, o: jnp.where(enabled, n, o), opt_state, carry.opt_state)
        return params, opt_state, loss

    def sparse_step(params, target_params, opt_state, batch, enabled):
        # Differentiate with respect to the gathered rows, never the dense one-hot layer.
        rows = params["params"]["input"]["kernel"][batch.obs]

        def loss_of_rows(rows, params):
            q = q_from_input_rows(params, rows)
            q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=1)[:, 0]
            q_next = jnp.max(network.apply(target_params, batch.next_obs), axis=1)
            not_terminal = 1.0 - batch.terminated.astype(q.dtype)
            target = batch.reward + config.discount * not_terminal * q_next
            return jnp.mean((q_taken - jax.lax.stop_gradient(target)) ** 2)

        # loss_of_rows never reads the dense kernel, so its (zero) gradient is dead code.
        loss, (row_grads, head_grads) = jax.value_and_grad(loss_of_rows, argnums=(0, 1))(
            rows, params
        )
        params, opt_state = optimizer.apply(
            params, opt_state, batch.obs, row_grads, head_grads, enabled
        )
        return params, opt_state, loss

    def env_step(carry: Carry, step_number: jax.Array) -> tuple[Carry, dict]:
        key, key_explore, key_random, key_env, key_sample = jax.random.split(
            jax.random.wrap_key_data(carry.key), 5
        )
        q = jax.vmap(network.apply)(carry.params, carry.obs)
        greedy = jnp.argmax(q, axis=-1).astype(jnp.int32)
        random_action = jax.random.randint(key_random, (num_agents,), 0, num_actions, jnp.int32)
        explore = jax.random.uniform(key_explore, (num_agents,)) < epsilon(
            config, carry.global_step
        )
        action = jnp.where(explore, random_action, greedy)
        obs, env_state, reward, terminated, _, info = env.step(
            key_env, carry.env_state, action, env_params
        )
        transition = replay.Transition(
            obs=carry.obs,
            action=action,
            reward=reward.astype(jnp.float32),
            next_obs=info["final_observation"],
            terminated=jnp.broadcast_to(terminated, (num_agents,)),
        )
        carry = carry.replace(memory=replay.add(carry.memory, transition))
        # Once the memory holds a batch every step learns (learn gates the first steps).
        can_learn = replay.can_sample(carry.memory, batch_size)
        params, opt_state, loss = learn(carry, key_sample, can_learn)
        target_params = carry.target_params
        global_step = carry.global_step + 1
        if config.target_update_unit == "steps":
            # step_number is unbatched under a vmap over seeds (see episode), so this is a
            # real branch, not a select over every weight on every step.
            sync = (step_number + 1) % config.target_update_every == 0
            target_params = jax.lax.cond(sync, lambda: params, lambda: target_params)
        carry = carry.replace(
            params=params,
            target_params=target_params,
            opt_state=opt_state,
            env_state=env_state,
            obs=obs,
            key=jax.random.key_data(key),
            global_step=global_step,
        )
        record = {
            "episode_reward": reward,
            "loss": jnp.where(can_learn, loss, 0.0),
            "learned": can_learn.astype(jnp.float32),
        }
        record.update({k: info[k] for k in INFO_SUMS if k in info})
        if "uav_xy_m" in info:
            record["final_uav_xy_m"] = info["uav_xy_m"]
        return carry, record

    def accumulate(loop, step_number):
        # Running sums in the carry: a fixed, sequential order of additions, so a chunked
        # run reduces exactly like a single scan (a stacked jnp.sum may be reordered).
        carry, sums = loop
        carry, record = env_step(carry, step_number)
        sums = {k: (v if k == "final_uav_xy_m" else sums[k] + v) for k, v in record.items()}
        return (carry, sums), None

    def episode(carry: Carry, episode_number: jax.Array):
        _, record_shape = jax.eval_shape(env_step, carry, episode_number)
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), record_shape)
        length = config.steps_per_episode
        step_numbers = episode_number * length + jnp.arange(length, dtype=jnp.int32)
        (carry, sums), _ = jax.lax.scan(accumulate, (carry, zeros), step_numbers)
        learned = sums.pop("learned")
        sums["loss"] = sums["loss"] / jnp.maximum(learned, 1.0)
        sums["epsilon"] = epsilon(config, carry.global_step - 1)
        if config.target_update_unit == "episodes":
            # episode_number is the same for every seed (it is not part of the vmapped
            # carry), so this stays a real branch under vmap: the dense copy runs only on
            # sync episodes instead of a select over all weights every episode.
            sync = (episode_number + 1) % config.target_update_every == 0
            carry = carry.replace(
                target_params=jax.lax.cond(sync, lambda: carry.params, lambda: carry.target_params)
            )
        return carry.replace(episode=carry.episode + 1), sums

    def run(carry: Carry, num_episodes: int, first_episode=0) -> tuple[Carry, dict]:
        """Play ``num_episodes`` episodes from ``carry``, whose episode count is ``first_episode``.

        Pass ``first_episode`` unbatched (``in_axes=None`` under a vmap over seeds).
        """
        numbers = jnp.asarray(first_episode, jnp.int32) + jnp.arange(num_episodes, dtype=jnp.int32)
        return jax.lax.scan(episode, carry, numbers)

    return init, run


def make_train(config: DQNConfig, env=None, env_params=None) -> Callable[[jax.Array], tuple]:
    """``train(key) -> (carry, metrics)``: the whole run as one ``lax.scan`` over episodes.

    Use ``jax.jit(jax.vmap(make_train(cfg)))(jax.random.split(key, num_seeds))``
    for several seeds. The key passed in is the only source of randomness.
    """
    init, run = make_chunk(config, env, env_params)

    def train(key: jax.Array):
        return run(init(key), config.num_episodes)

    return train


def seed_keys(base_seed: int, num_seeds: int) -> jax.Array:
    """Independent per-seed keys ``[num_seeds]`` from one base seed."""
    return jax.random.split(jax.random.key(base_seed), num_seeds)


if __name__ == "__main__":
    from train.cli import main

    main()
