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
final observation, so time-limit truncation bootstraps (docs/model.md §5).

The optimiser is the paper's Adam: on the one-hot layer it is computed lazily and
exactly (:mod:`train.lazy_adam`), and every place that hands the parameters out
(target sync, the end of each chunk) first brings every row up to date.

``python -m train.dqn`` (:mod:`train.dqn`) is the command-line entry point on top of it.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

import jaxuav
from train import replay, threefry
from train.config import DQNConfig
from train.lazy_adam import PHASES, LazyAdam, LazyAdamState
from train.network import QNetwork, q_from_input_rows
from train.sparse_adam import SparseAdam

# Same bits, fewer ops per draw inside the step (train/threefry.py).
threefry.unroll_on_cpu()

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


def make_env(config: DQNConfig, training: bool = False):
    """The jaxuav environment and params a config describes (users from ``users_seed``).

    ``training=True`` gives the environment the learner plays, which starts the drones
    at random points when ``config.exploring_starts``; evaluation uses the default.
    """
    env_config = config.env
    if training and config.exploring_starts:
        env_config = dataclasses.replace(env_config, start="random")
    env = jaxuav.UAVEnv(env_config)
    params = env.default_params(jax.random.key(config.users_seed), num_antennas=config.num_antennas)
    return env, params


def epsilon(config: DQNConfig, step: jax.Array) -> jax.Array:
    """Exploration rate at global step ``step`` (seed eq. (2), or the linear switch)."""
    step = step.astype(jnp.float32)
    if config.eps_schedule == "exponential":
        decay = jnp.exp(-config.eps_decay * step)
        return config.eps_end + (config.eps_start - config.eps_end) * decay
    return jnp.maximum(config.eps_end, config.eps_start - config.eps_decay * step)


def epsilon_greedy(key_explore, key_random, q: jax.Array, eps) -> jax.Array:
    """Per agent, a uniformly random action with probability ``eps``, else ``argmax q``.

    ``q [A, actions]``; returns int32 actions ``[A]``.
    """
    greedy = jnp.argmax(q, axis=-1).astype(jnp.int32)
    random_action = jax.random.randint(key_random, greedy.shape, 0, q.shape[-1], jnp.int32)
    explore = jax.random.uniform(key_explore, greedy.shape) < eps
    return jnp.where(explore, random_action, greedy)


def make_network(config: DQNConfig, env) -> QNetwork:
    space = env.observation_space
    num_states = space.n if isinstance(space, jaxuav.spaces.Discrete) else None
    return QNetwork(env.num_actions, config.hidden_size, num_states)


def make_optimizer(config: DQNConfig, env=None):
    """The optimiser a config names, for the network of ``env``.

    ``"adam"`` is the paper's Adam: lazy and exact (:class:`train.lazy_adam.LazyAdam`)
    on a one-hot input layer, ``optax.adam`` on a feature input (every weight has a
    gradient there). ``"adam_dense"`` is ``optax.adam`` everywhere, the reference.
    """
    one_hot = env is None or isinstance(env.observation_space, jaxuav.spaces.Discrete)
    if config.optimizer == "sparse_adam":
        return SparseAdam(config.learning_rate)
    if config.optimizer == "adam" and one_hot:
        return LazyAdam(config.learning_rate)
    return optax.adam(config.learning_rate)


def learn_count(step_number, batch_size: int):
    """Adam steps taken before environment step ``step_number`` (0-based) of a run.

    Learning starts at the step whose transition fills the memory to one batch. The
    value is unbatched under a vmap over seeds, so the lazy optimiser's phase
    branches stay real branches.
    """
    return jnp.maximum(jnp.asarray(step_number, jnp.int32) - (batch_size - 1), 0)


def td_target(batch: replay.Transition, q_next_target, discount, q_next_online=None):
    """``r + γ (1 - terminated) V(s')`` per sample ``[B]``.

    ``V(s') = max_a' Q_target(s', a')``, or with ``q_next_online`` (Double DQN)
    ``Q_target(s', argmax_a' Q_online(s', a'))``. ``discount`` is γ, or ``[B]`` of
    ``γ^m`` for n-step returns (:func:`train.replay.sample_n_step`).
    """
    if q_next_online is None:
        next_value = jnp.max(q_next_target, axis=1)
    else:
        best = jnp.argmax(q_next_online, axis=1)
        next_value = jnp.take_along_axis(q_next_target, best[:, None], axis=1)[:, 0]
    not_terminal = 1.0 - batch.terminated.astype(q_next_target.dtype)
    return batch.reward + discount * not_terminal * next_value


def td_loss_of_q(
    q,
    q_next_target,
    batch: replay.Transition,
    discount,
    q_next_online=None,
    loss: str = "squared",
    huber_delta: float = 1.0,
) -> jax.Array:
    """Mean TD loss of ``q [B, actions]`` against :func:`td_target`.

    ``loss="squared"``: ``mean (Q(s, a) - y)^2`` (the paper's); ``"huber"``:
    ``mean optax.huber_loss(Q(s, a), y, huber_delta)``.
    """
    q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=1)[:, 0]
    target = jax.lax.stop_gradient(td_target(batch, q_next_target, discount, q_next_online))
    if loss == "huber":
        return jnp.mean(optax.losses.huber_loss(q_taken, target, delta=huber_delta))
    return jnp.mean((q_taken - target) ** 2)


def td_loss(network: QNetwork, config: DQNConfig):
    """``loss(params, target_params, batch, discount)``: the config's TD loss over a minibatch."""

    def loss(params, target_params, batch: replay.Transition, discount) -> jax.Array:
        q_next = network.apply(target_params, batch.next_obs)
        q_next_online = network.apply(params, batch.next_obs) if config.double_dqn else None
        return td_loss_of_q(
            network.apply(params, batch.obs),
            q_next,
            batch,
            discount,
            q_next_online,
            config.loss,
            config.huber_delta,
        )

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
        env, env_params = make_env(config, training=True)
    network = network or make_network(config, env)
    optimizer = make_optimizer(config, env)
    lazy = isinstance(optimizer, LazyAdam)
    loss_fn = td_loss(network, config)
    n_step = config.n_step
    num_agents = env.num_agents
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
            episode_end=jnp.zeros((num_agents,), bool) if n_step > 1 else None,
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

    def learn(carry: Carry, key: jax.Array, enabled: jax.Array, count: jax.Array, phase):
        """One Adam step per agent on a fresh minibatch; a no-op where ``enabled`` is False."""
        if n_step == 1:
            batch = replay.sample(carry.memory, key, batch_size)
            discount = jnp.full((num_agents,), config.discount, jnp.float32)
        else:
            batch, discount = replay.sample_n_step(
                carry.memory, key, batch_size, n_step, config.discount
            )
        if config.optimizer == "sparse_adam" or lazy:
            step = functools.partial(row_step, phase=phase)
            return jax.vmap(step, in_axes=(0, 0, 0, 0, 0, None, None))(
                carry.params, carry.target_params, carry.opt_state, batch, discount, enabled, count
            )
        loss, grads = jax.vmap(jax.value_and_grad(loss_fn))(
            carry.params, carry.target_params, batch, discount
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

    def row_step(params, target_params, opt_state, batch, discount, enabled, count, phase):
        if lazy and phase == "dense":
            # The dense phase is optax's Adam on the dense gradient, as adam_dense.
            loss, grads = jax.value_and_grad(loss_fn)(params, target_params, batch, discount)
            kernel_grad = grads["params"]["input"]["kernel"]
            params, opt_state = optimizer.apply(
                params, opt_state, batch.obs, None, None, grads, enabled, count, phase, kernel_grad
            )
            return params, opt_state, loss
        # Differentiate with respect to the gathered rows, never the dense one-hot layer.
        if lazy:
            current = optimizer.read(params, opt_state, batch.obs, count, phase)
            rows = current.kernel
        else:
            rows = params["params"]["input"]["kernel"][batch.obs]
        q_next = network.apply(target_params, batch.next_obs)
        q_next_online = None
        if config.double_dqn:
            if lazy:
                next_rows = optimizer.read(params, opt_state, batch.next_obs, count, phase).kernel
            else:
                next_rows = params["params"]["input"]["kernel"][batch.next_obs]
            q_next_online = q_from_input_rows(params, next_rows)

        def loss_of_rows(rows, params):
            q = q_from_input_rows(params, rows)
            return td_loss_of_q(
                q, q_next, batch, discount, q_next_online, config.loss, config.huber_delta
            )

        # loss_of_rows never reads the dense kernel, so its (zero) gradient is dead code.
        loss, (row_grads, head_grads) = jax.value_and_grad(loss_of_rows, argnums=(0, 1))(
            rows, params
        )
        if lazy:
            params, opt_state = optimizer.apply(
                params,
                opt_state,
                batch.obs,
                current,
                row_grads,
                head_grads,
                enabled,
                count,
                phase,
            )
        else:
            params, opt_state = optimizer.apply(
                params, opt_state, batch.obs, row_grads, head_grads, enabled
            )
        return params, opt_state, loss

    def q_values(params, opt_state, obs, count, phase):
        """Every agent's Q-values ``[A, actions]`` at its observation, rows brought up to date."""
        if not lazy:
            return jax.vmap(network.apply)(params, obs)

        def one(params, opt_state, obs):
            rows = optimizer.read(params, opt_state, obs[None], count, phase).kernel
            return q_from_input_rows(params, rows)[0]

        return jax.vmap(one)(params, opt_state, obs)

    def up_to_date(carry: Carry, count, phase=None) -> Carry:
        """The carry with every row of the lazy layer current (a no-op for other optimisers)."""
        if not lazy:
            return carry
        params, opt_state = jax.vmap(lambda p, s: optimizer.materialize(p, s, count, phase))(
            carry.params, carry.opt_state
        )
        return carry.replace(params=params, opt_state=opt_state)

    def sync_if(sync, carry: Carry, count, phase) -> Carry:
        """Where ``sync`` (unbatched), bring the online network up to date and copy it."""

        def synced():
            current = up_to_date(carry, count, phase)
            if config.target_tau == 1.0:
                return current.params, current.opt_state, current.params
            tau = config.target_tau
            target = jax.tree.map(
                lambda online, old: tau * online + (1.0 - tau) * old,
                current.params,
                carry.target_params,
            )
            return current.params, current.opt_state, target

        params, opt_state, target = jax.lax.cond(
            sync, synced, lambda: (carry.params, carry.opt_state, carry.target_params)
        )
        return carry.replace(params=params, opt_state=opt_state, target_params=target)

    def env_step(carry: Carry, step_number: jax.Array, phase) -> tuple[Carry, dict]:
        key, key_explore, key_random, key_env, key_sample = jax.random.split(
            jax.random.wrap_key_data(carry.key), 5
        )
        count = learn_count(step_number, batch_size)
        q = q_values(carry.params, carry.opt_state, carry.obs, count, phase)
        action = epsilon_greedy(key_explore, key_random, q, epsilon(config, carry.global_step))
        obs, env_state, reward, terminated, truncated, info = env.step(
            key_env, carry.env_state, action, env_params
        )
        transition = replay.Transition(
            obs=carry.obs,
            action=action,
            reward=reward.astype(jnp.float32),
            next_obs=info["final_observation"],
            terminated=jnp.broadcast_to(terminated, (num_agents,)),
            episode_end=(
                jnp.broadcast_to(terminated | truncated, (num_agents,)) if n_step > 1 else None
            ),
        )
        carry = carry.replace(memory=replay.add(carry.memory, transition))
        # Once the memory holds a batch every step learns (learn gates the first steps).
        # In the steady phase the memory is long full: a static True compiles no gate.
        can_learn = True if phase == "steady" else replay.can_sample(carry.memory, batch_size)
        params, opt_state, loss = learn(carry, key_sample, can_learn, count, phase)
        carry = carry.replace(
            params=params,
            opt_state=opt_state,
            env_state=env_state,
            obs=obs,
            key=jax.random.key_data(key),
            global_step=carry.global_step + 1,
        )
        if config.target_update_unit == "steps":
            # step_number is unbatched under a vmap over seeds (see episode), so this is a
            # real branch, not a select over every weight on every step.
            sync = (step_number + 1) % config.target_update_every == 0
            count_after = learn_count(step_number + 1, batch_size)
            carry = sync_if(sync, carry, count_after, phase)
        record = {
            "episode_reward": reward,
            "loss": jnp.where(can_learn, loss, 0.0),
            "learned": jnp.asarray(can_learn, jnp.float32),
        }
        record.update({k: info[k] for k in INFO_SUMS if k in info})
        if "uav_xy_m" in info:
            record["final_uav_xy_m"] = info["uav_xy_m"]
        return carry, record

    def accumulate(loop, step_number, phase):
        # Running sums in the carry: a fixed, sequential order of additions, so a chunked
        # run reduces exactly like a single scan (a stacked jnp.sum may be reordered).
        carry, sums = loop
        carry, record = env_step(carry, step_number, phase)
        sums = {k: (v if k == "final_uav_xy_m" else sums[k] + v) for k, v in record.items()}
        return (carry, sums), None

    def episode(carry: Carry, episode_number: jax.Array, phase):
        _, record_shape = jax.eval_shape(
            functools.partial(env_step, phase=phase), carry, episode_number
        )
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), record_shape)
        length = config.steps_per_episode
        step_numbers = episode_number * length + jnp.arange(length, dtype=jnp.int32)
        step = functools.partial(accumulate, phase=phase)
        (carry, sums), _ = jax.lax.scan(step, (carry, zeros), step_numbers)
        learned = sums.pop("learned")
        sums["loss"] = sums["loss"] / jnp.maximum(learned, 1.0)
        sums["epsilon"] = epsilon(config, carry.global_step - 1)
        if config.target_update_unit == "episodes":
            # episode_number is the same for every seed (it is not part of the vmapped
            # carry), so this stays a real branch under vmap: the dense copy runs only on
            # sync episodes instead of a select over all weights every episode.
            sync = (episode_number + 1) % config.target_update_every == 0
            count_after = learn_count((episode_number + 1) * length, batch_size)
            carry = sync_if(sync, carry, count_after, phase)
        return carry.replace(episode=carry.episode + 1), sums

    def run(
        carry: Carry, num_episodes: int, first_episode=0, steady: bool = False
    ) -> tuple[Carry, dict]:
        """Play ``num_episodes`` episodes from ``carry``, whose episode count is ``first_episode``.

        Pass ``first_episode`` unbatched (``in_axes=None`` under a vmap over seeds). The
        returned carry has every parameter up to date (what a checkpoint stores), so a
        run is defined in chunks: :func:`make_train` scans over the same chunks.
        ``steady`` (static) compiles the lazy optimiser's steady phase alone; pass
        :func:`steady_chunk` of the chunk (the result is the same, the code faster).
        """
        first = jnp.asarray(first_episode, jnp.int32)
        numbers = first + jnp.arange(num_episodes, dtype=jnp.int32)
        if steady or not lazy:
            body = functools.partial(episode, phase="steady" if steady else None)
        else:
            # Each episode runs the code of its optimiser phase: one carry-sized branch
            # per episode instead of branches over the whole kernel on every step.
            def body(carry, number):
                length = config.steps_per_episode
                span = optimizer.span_phase(
                    learn_count(number * length, batch_size),
                    learn_count((number + 1) * length, batch_size),
                )
                phases = [functools.partial(episode, phase=p) for p in PHASES]
                return jax.lax.switch(span, phases, carry, number)

        carry, metrics = jax.lax.scan(body, carry, numbers)
        end = (first + num_episodes) * config.steps_per_episode
        final_phase = "steady" if steady else None
        return up_to_date(carry, learn_count(end, batch_size), final_phase), metrics

    return init, run


def steady_chunk(config: DQNConfig, first_episode) -> bool:
    """Whether a chunk from ``first_episode`` on may be compiled with ``steady=True``.

    True only for the lazy optimiser once its Adam step count has passed the
    bias-corrected phases (:meth:`train.lazy_adam.LazyAdam.is_steady`); works on
    Python ints and on traced values.
    """
    if config.optimizer != "adam" or config.env.obs_mode != "index":
        return False
    count = learn_count(jnp.asarray(first_episode) * config.steps_per_episode, config.batch_size)
    return LazyAdam(config.learning_rate).is_steady(count)


def make_train(config: DQNConfig, env=None, env_params=None) -> Callable[[jax.Array], tuple]:
    """``train(key) -> (carry, metrics)``: the whole run as one ``lax.scan`` over episodes.

    Use ``jax.jit(jax.vmap(make_train(cfg)))(jax.random.split(key, num_seeds))``
    for several seeds. The key passed in is the only source of randomness.
    """
    init, run = make_chunk(config, env, env_params)
    chunk = min(config.chunk_episodes, config.num_episodes)
    if config.num_episodes % chunk:
        raise ValueError(
            f"chunk_episodes={config.chunk_episodes} is out of range: allowed a divisor of "
            f"num_episodes={config.num_episodes}"
        )

    def train(key: jax.Array):
        def one_chunk(carry, first):
            steady = steady_chunk(config, first)
            if isinstance(steady, bool):
                return run(carry, chunk, first)
            return jax.lax.cond(
                steady,
                lambda c: run(c, chunk, first, steady=True),
                lambda c: run(c, chunk, first),
                carry,
            )

        firsts = jnp.arange(0, config.num_episodes, chunk, dtype=jnp.int32)
        carry, metrics = jax.lax.scan(one_chunk, init(key), firsts)
        # [chunks, chunk, ...] -> [episodes, ...]
        return carry, jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), metrics)

    return train


def with_adam_count(carry: Carry, count: int) -> Carry:
    """``carry`` with every Adam step count set to ``count``, moments and weights kept.

    For benchmarks and tests that measure a later phase of the lazy optimiser without
    running the steps before it: call it on a carry returned by a chunk (every lazy row
    is current then), and continue at an episode whose :func:`learn_count` is ``count``.
    """
    is_adam = lambda s: isinstance(s, optax.ScaleByAdamState)  # noqa: E731

    def set_count(state):
        if is_adam(state):
            return state._replace(count=jnp.full_like(state.count, count))
        return state

    state = carry.opt_state
    if isinstance(state, LazyAdamState):
        head = jax.tree.map(set_count, state.head, is_leaf=is_adam)
        rows = state.rows._replace(last=jnp.full_like(state.rows.last, count))
        state = LazyAdamState(jnp.full_like(state.count, count), rows, head)
    else:
        state = jax.tree.map(set_count, state, is_leaf=is_adam)
    return carry.replace(opt_state=state)


def seed_keys(base_seed: int, num_seeds: int) -> jax.Array:
    """Independent per-seed keys ``[num_seeds]`` from one base seed."""
    return jax.random.split(jax.random.key(base_seed), num_seeds)
