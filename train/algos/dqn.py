"""Independent DQN learners, one per drone, trained inside ``lax.scan``.

``make_train(config) -> train(key)`` compiles a whole run into one program;
``jax.jit(jax.vmap(train))`` runs seeds in parallel. The chunked driver in
:mod:`train.run.driver` reuses the same episode function (``make_chunk``) so that a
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
exactly (:mod:`train.optim.lazy_adam`), and every place that hands the parameters out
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
import numpy as np
from flax import struct

import jaxuav
from train.algos import replay, shaping, team, threefry
from train.algos.network import QNetwork
from train.algos.td import TDLoss, td_loss_of_q, td_target  # noqa: F401  (public here too)
from train.config import DQNConfig, chunk_size
from train.optim import interface
from train.optim.schedule import LearnSchedule, Plan

# Same bits, fewer ops per draw inside the step (train/algos/threefry.py).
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


def make_env(config: DQNConfig, training: bool = False, **physical):
    """The jaxuav environment and params a config describes (users from ``users_seed``).

    ``training=True`` gives the environment the learner plays, which starts the drones
    at random points when ``config.exploring_starts``; evaluation uses the default.
    ``physical`` overrides :class:`jaxuav.EnvParams` fields (a sweep's axis).
    """
    env_config = config.env
    if training and config.exploring_starts:
        env_config = dataclasses.replace(env_config, start="random")
    env = jaxuav.UAVEnv(env_config)
    key = jax.random.key(config.users_seed)
    return env, env.default_params(key, **{**config.physical, **physical})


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
    return QNetwork(env.num_actions, config.hidden_size, num_states, config.dueling)


def make_optimizer(config: DQNConfig, env=None):
    """The optimiser a config names, unwrapped (:func:`train.optim.interface.make_optimizer`)."""
    return interface.make_optimizer(config, _one_hot(env))


def _one_hot(env) -> bool:
    return env is None or isinstance(env.observation_space, jaxuav.spaces.Discrete)


def learn_schedule(config: DQNConfig) -> LearnSchedule:
    """Which environment steps of a run take an Adam step (``batch_size``, ``train_every``)."""
    return LearnSchedule(config.batch_size, config.train_every)


@dataclasses.dataclass(frozen=True)
class Learner:
    """What a step needs besides the carry: the config, the env, the network, the optimiser.

    ``optimizer`` has the interface of :mod:`train.optim.interface` and ``team`` that of
    :mod:`train.algos.team`; the functions below never ask which one they hold.
    """

    config: DQNConfig
    env: Any
    env_params: Any
    network: Any
    optimizer: Any
    team: Any

    @property
    def num_agents(self) -> int:
        return self.env.num_agents

    @property
    def schedule(self) -> LearnSchedule:
        return learn_schedule(self.config)


def make_learner(config: DQNConfig, env=None, env_params=None, network=None) -> Learner:
    if env is None:
        env, env_params = make_env(config, training=True)
    network = network or make_network(config, env)
    loss = TDLoss(network, config.double_dqn, config.loss, config.huber_delta)
    optimizer = interface.for_loss(config, loss, _one_hot(env))
    return Learner(config, env, env_params, network, optimizer, team.make_team(config))


def init_carry(learner: Learner, key: jax.Array) -> Carry:
    """A seed's training state before its first step."""
    key_net, key_reset, key_run = jax.random.split(key, 3)
    obs, env_state = learner.env.reset(key_reset, learner.env_params)
    agents = learner.num_agents
    params = jax.vmap(learner.network.init)(jax.random.split(key_net, agents), obs)
    example = replay.Transition(
        obs=obs,
        action=jnp.zeros((agents,), jnp.int32),
        reward=jnp.zeros((agents,), jnp.float32),
        next_obs=obs,
        terminated=jnp.zeros((agents,), bool),
        episode_end=jnp.zeros((agents,), bool) if learner.config.n_step > 1 else None,
    )
    return Carry(
        params=params,
        target_params=params,
        opt_state=jax.vmap(learner.optimizer.init)(params),
        memory=replay.init(example, learner.config.buffer_size),
        env_state=env_state,
        obs=obs,
        key=jax.random.key_data(key_run),
        global_step=jnp.zeros((), jnp.int32),
        episode=jnp.zeros((), jnp.int32),
    )


def act(learner: Learner, carry: Carry, key_explore, key_random, opt) -> jax.Array:
    """Every agent's ε-greedy action ``[A]`` at its current observation.

    ``opt``: the optimiser at this step (:class:`train.optim.schedule.At`), which reads the
    current weights.
    """
    q = jax.vmap(opt.q_values)(carry.params, carry.opt_state, carry.obs)
    return epsilon_greedy(key_explore, key_random, q, epsilon(learner.config, carry.global_step))


def transition(learner: Learner, carry: Carry, action, reward, terminated, truncated, info):
    """Each agent's transition ``[A]`` of this step, ``s'`` the pre-reset observation."""
    agents = learner.num_agents
    stored = learner.team.stored_reward(reward.astype(jnp.float32), info)
    if learner.config.shaping_weight:
        stored = stored + shaped(learner, carry, info)
    return replay.Transition(
        obs=carry.obs,
        action=action,
        reward=stored,
        next_obs=info["final_observation"],
        terminated=jnp.broadcast_to(terminated, (agents,)),
        episode_end=(
            jnp.broadcast_to(terminated | truncated, (agents,))
            if learner.config.n_step > 1
            else None
        ),
    )


def shaped(learner: Learner, carry: Carry, info: dict) -> jax.Array:
    """This step's shaping term ``γ Φ(s') − Φ(s)`` (:mod:`train.algos.shaping`), float32 ``[]``."""
    cfg = learner.env.cfg
    term = shaping.shaping_term(
        jaxuav.env.uav_xy_m(carry.env_state, cfg),
        info["uav_xy_m"],  # after the move, before any reset
        jaxuav.env.users_xy_m(carry.env_state, learner.env_params),  # this episode's drop
        cfg.area_m,
        learner.config.shaping_weight,
        learner.config.discount,
        learner.config.shaping_potential,
    )
    return term.astype(jnp.float32)


def sample(learner: Learner, memory: replay.ReplayState, key: jax.Array):
    """A minibatch per agent and its bootstrap discounts ``[A]`` or ``[A, B]`` (n-step)."""
    config, joint = learner.config, learner.team.joint_sample
    if config.n_step == 1:
        batch = replay.sample(memory, key, config.batch_size, joint)
        return batch, jnp.full((learner.num_agents,), config.discount, jnp.float32)
    return replay.sample_n_step(
        memory, key, config.batch_size, config.n_step, config.discount, joint
    )


def learn(learner: Learner, carry: Carry, key: jax.Array, enabled, opt):
    """One optimiser step per agent on a fresh minibatch: ``(params, opt_state, loss [A])``."""
    batch, discount = sample(learner, carry.memory, key)
    batch = learner.team.batch(opt, carry, batch, discount)
    return jax.vmap(opt.learn, in_axes=(0, 0, 0, 0, 0, None))(
        carry.params, carry.target_params, carry.opt_state, batch, discount, enabled
    )


def up_to_date(learner: Learner, carry: Carry, opt) -> Carry:
    """The carry with every parameter current (a no-op but for the lazy optimiser)."""
    params, opt_state = jax.vmap(opt.up_to_date)(carry.params, carry.opt_state)
    return carry.replace(params=params, opt_state=opt_state)


def sync_if(learner: Learner, sync, carry: Carry, opt) -> Carry:
    """Where ``sync`` (unbatched), bring the online network up to date and copy it."""
    tau = learner.config.target_tau

    def synced():
        current = up_to_date(learner, carry, opt)
        if tau == 1.0:
            return current.params, current.opt_state, current.params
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


def env_step(learner: Learner, carry: Carry, step_number: jax.Array, code) -> tuple[Carry, dict]:
    """One environment step of every agent, its transition stored, one learning step.

    ``code``: the optimiser phase this step is compiled in (:class:`train.optim.schedule.Phase`).
    The target copy of ``target_update_unit="steps"`` is not here but in the loops over
    steps (:func:`play_steps`), between runs of ``target_update_every`` steps.
    """
    config = learner.config
    key, key_explore, key_random, key_env, key_sample = jax.random.split(
        jax.random.wrap_key_data(carry.key), 5
    )
    opt = code.at(step_number)
    action = act(learner, carry, key_explore, key_random, opt)
    obs, env_state, reward, terminated, truncated, info = learner.env.step(
        key_env, carry.env_state, action, learner.env_params
    )
    stored = transition(learner, carry, action, reward, terminated, truncated, info)
    # The slot as a value not batched over seeds (step_number is unbatched, see
    # run_episode): a write of one slot in place of a select over the whole memory.
    slot = step_number % config.buffer_size
    carry = carry.replace(memory=replay.add(carry.memory, stored, slot))
    # Once the memory holds a batch every step learns (learn gates the first steps).
    # In the steady phase the memory is long full: a static True compiles no gate.
    can_learn = True if code.steady else replay.can_sample(carry.memory, config.batch_size)
    if config.train_every == 1:
        params, opt_state, loss = learn(learner, carry, key_sample, can_learn, opt)
    else:
        can_learn, (params, opt_state, loss) = every_kth_learn(
            learner, carry, key_sample, can_learn, opt
        )
    carry = carry.replace(
        params=params,
        opt_state=opt_state,
        env_state=env_state,
        obs=obs,
        key=jax.random.key_data(key),
        global_step=carry.global_step + 1,
    )
    return carry, step_record(reward, loss, can_learn, info)


def every_kth_learn(learner: Learner, carry: Carry, key, can_learn, opt):
    """``(learned, (params, opt_state, loss))`` of a step under ``train_every = K > 1``.

    The Adam step runs only on the steps the schedule names (``opt.due``): the step
    number is unbatched under a vmap over seeds, so the ``lax.cond`` is a real branch and
    the other K - 1 steps cost no gradient.
    """
    due = opt.due

    def skipped():
        loss = jnp.zeros((learner.num_agents,), jnp.float32)
        return carry.params, carry.opt_state, loss

    stepped = lambda: learn(learner, carry, key, can_learn, opt)  # noqa: E731
    return due & can_learn, jax.lax.cond(due, stepped, skipped)


def step_record(reward, loss, can_learn, info) -> dict:
    """What one step adds to its episode's metrics."""
    record = {
        "episode_reward": reward,
        "loss": jnp.where(can_learn, loss, 0.0),
        "learned": jnp.asarray(can_learn, jnp.float32),
    }
    record.update({k: info[k] for k in INFO_SUMS if k in info})
    if "uav_xy_m" in info:
        record["final_uav_xy_m"] = info["uav_xy_m"]
    return record


def accumulate(learner: Learner, loop, step_number, code):
    # Running sums in the carry: a fixed, sequential order of additions, so a chunked
    # run reduces exactly like a single scan (a stacked jnp.sum may be reordered).
    carry, sums = loop
    carry, record = env_step(learner, carry, step_number, code)
    sums = {k: (v if k == "final_uav_xy_m" else sums[k] + v) for k, v in record.items()}
    return (carry, sums), None


def play_steps(learner: Learner, loop, lower, upper, code):
    """Steps ``[lower, upper)`` in ``code``'s optimiser phase, and the step-counted target copies.

    With ``target_update_unit="steps"`` and period ``P``, the target is copied after every
    step ``n`` with ``(n + 1) % P == 0``: the steps run in segments between those points
    and the copy's ``lax.cond`` runs once per segment. A cond on every step would copy the
    whole network and its moments on every step (about 4.5x the step's cost on the quick
    preset). The bounds are unbatched under a vmap over seeds, so the cond is a real branch.
    """
    step = functools.partial(_step_of_loop, learner, code)
    if learner.config.target_update_unit != "steps":
        return jax.lax.fori_loop(lower, upper, step, loop)
    config = learner.config
    period = config.target_update_every

    def segment(j, loop):
        start = jnp.maximum(lower, j * period)
        stop = jnp.minimum(upper, (j + 1) * period)
        carry, sums = jax.lax.fori_loop(start, stop, step, loop)
        synced = sync_if(learner, stop == (j + 1) * period, carry, code.at(stop))
        return synced, sums

    return jax.lax.fori_loop(lower // period, (upper + period - 1) // period, segment, loop)


def record_shape(learner: Learner, carry: Carry, code) -> dict:
    """Shapes and dtypes of what one step adds to its episode's metrics (nothing is run).

    The same in every optimiser phase; found by tracing one step, so a chunk finds it
    once rather than once per phase branch (tracing is most of a small run's start).
    """
    step = functools.partial(env_step, learner, code=code)
    return jax.eval_shape(step, carry, jnp.int32(0))[1]


def run_episode(learner: Learner, carry: Carry, episode_number: jax.Array, plan: Plan, record):
    """One episode: its steps, its metrics and, on a sync episode, the target copy.

    ``plan`` (static): the optimiser phases compiled (:func:`episode_plan`); every step
    of the episode must lie in one of them, and plays in that phase's code. ``record``:
    :func:`record_shape`, the shapes of the metric sums.
    """
    config = learner.config
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), record)
    length = config.steps_per_episode
    first_step = episode_number * length

    if not plan.segmented and config.target_update_unit == "steps":
        carry, sums = play_steps(
            learner, (carry, zeros), first_step, first_step + length, plan.first
        )
    elif not plan.segmented:  # one code for every step
        step_numbers = first_step + jnp.arange(length, dtype=jnp.int32)
        body = functools.partial(accumulate, learner, code=plan.first)
        (carry, sums), _ = jax.lax.scan(body, (carry, zeros), step_numbers)
    else:
        # The phases' loops are a branch of a cond that always takes it. Outside a branch
        # XLA compiles the network's dots for one seed (a vmapped axis of size 1, which it
        # drops) through another kernel than for several; inside one, a seed trained
        # alone (the driver's one seed per call) and a seed of a batch (make_train under
        # vmap) agree bit for bit in the dense phase (tests/test_train.py), though not in
        # the row-sparse ones.
        play = functools.partial(
            plan.play,
            first_step=first_step,
            end_step=first_step + length,
            play=functools.partial(_play_in, learner),
            settle=functools.partial(_settle, learner),
        )
        carry, sums = jax.lax.cond(episode_number >= 0, play, lambda loop: loop, (carry, zeros))
    learned = sums.pop("learned")
    sums["loss"] = sums["loss"] / jnp.maximum(learned, 1.0)
    sums["epsilon"] = epsilon(config, carry.global_step - 1)
    if config.target_update_unit == "episodes":
        # episode_number is the same for every seed (it is not part of the vmapped
        # carry), so this stays a real branch under vmap: the dense copy runs only on
        # sync episodes instead of a select over all weights every episode.
        sync = (episode_number + 1) % config.target_update_every == 0
        carry = sync_if(learner, sync, carry, plan.any.at((episode_number + 1) * length))
    return carry.replace(episode=carry.episode + 1), sums


def _play_in(learner: Learner, code, lower, upper, loop):
    return play_steps(learner, loop, lower, upper, code)


def _settle(learner: Learner, opt, carry: Carry) -> Carry:
    return up_to_date(learner, carry, opt)


def _step_of_loop(learner: Learner, code, step_number, loop):
    return accumulate(learner, loop, step_number, code)[0]


def episode_plan(learner: Learner, first_episode: int, end_episode: int) -> Plan:
    """The optimiser phases that episodes ``[first, end)`` reach (static, in order).

    A program that will only ever play these episodes compiles only their code: a short
    run inside the lazy optimiser's dense phase compiles one phase of three.
    """
    length = learner.config.steps_per_episode
    first = first_episode * length
    last = max(end_episode, first_episode + 1) * length - 1  # the last step number
    return Plan.reaching(learner.optimizer, learner.schedule, first, last)


def every_phase(learner: Learner) -> Plan:
    """Every phase of the optimiser compiled (a program for any episode)."""
    phases = tuple(phase for phase, _ in learner.optimizer.phase_starts())
    return Plan(learner.optimizer, learner.schedule, phases)


def run_chunk(
    learner: Learner,
    carry: Carry,
    num_episodes: int,
    first_episode=0,
    steady: bool = False,
    episodes: tuple[int, int] | None = None,
) -> tuple[Carry, dict]:
    """Play ``num_episodes`` episodes from ``carry``, whose episode count is ``first_episode``.

    Pass ``first_episode`` unbatched (``in_axes=None`` under a vmap over seeds). The
    returned carry has every parameter up to date (what a checkpoint stores), so a
    run is defined in chunks: :func:`make_train` scans over the same chunks.
    ``steady`` (static) compiles the optimiser's steady phase alone, for chunks where
    :func:`steady_chunk` holds. ``episodes`` (static ``(first, end)``) promises that
    this program only ever plays episodes in ``[first, end)`` and compiles only the
    phases they reach (:func:`episode_plan`); a step outside them would not be played.
    ``None`` compiles every phase.
    """
    config = learner.config
    first = jnp.asarray(first_episode, jnp.int32)
    numbers = first + jnp.arange(num_episodes, dtype=jnp.int32)
    if steady:
        plan = Plan(learner.optimizer, learner.schedule, ("steady",))
    elif episodes is None:
        plan = every_phase(learner)
    else:
        plan = episode_plan(learner, *episodes)
    record = record_shape(learner, carry, plan.first)
    body = functools.partial(run_episode, learner, plan=plan, record=record)

    carry, metrics = jax.lax.scan(body, carry, numbers)
    end = (first + num_episodes) * config.steps_per_episode
    return up_to_date(learner, carry, plan.any.at(end)), metrics


def make_chunk(
    config: DQNConfig, env=None, env_params=None, network=None
) -> tuple[Callable[[jax.Array], Carry], Callable[..., tuple[Carry, dict]]]:
    """``(init(key) -> carry, run(carry, num_episodes, first, steady) -> (carry, metrics))``.

    For one seed. ``metrics`` leaves have a leading ``[num_episodes]`` axis:
    ``episode_reward [A]`` (each agent's summed reward), ``team_reward`` and
    ``stream_reward [G, W]`` (if the env reports them), ``epsilon`` (at the
    episode's end), ``loss [A]`` (mean over the episode's updates) and
    ``final_uav_xy_m [A, 2]`` (when the env reports ``uav_xy_m``). ``network``
    replaces the paper's Q-network (any flax module mapping one observation to
    ``[num_actions]``; the benchmark passes a dense one-hot reference).
    """
    learner = make_learner(config, env, env_params, network)
    return functools.partial(init_carry, learner), functools.partial(run_chunk, learner)


def steady_chunk(config: DQNConfig, first_episode) -> bool:
    """Whether a chunk from ``first_episode`` on may be compiled with ``steady=True``.

    True only for the lazy optimiser once its Adam step count has passed the
    bias-corrected phases (:meth:`train.optim.lazy_adam.LazyAdam.is_steady`); works on
    Python ints and on traced values.
    """
    optimizer = interface.for_loss(config, None, one_hot=config.env.obs_mode == "index")
    step_number = jnp.asarray(first_episode) * config.steps_per_episode
    return optimizer.is_steady(learn_schedule(config).count(step_number))


def make_train(config: DQNConfig, env=None, env_params=None) -> Callable[[jax.Array], tuple]:
    """``train(key) -> (carry, metrics)``: the whole run as one ``lax.scan`` over episodes.

    Use ``jax.jit(jax.vmap(make_train(cfg)))(jax.random.split(key, num_seeds))``
    for several seeds. The key passed in is the only source of randomness.
    """
    init, run = make_chunk(config, env, env_params)
    chunk = chunk_size(config)
    chunk_firsts = np.arange(0, config.num_episodes, chunk)
    # One program for every chunk, as the driver compiles it (train.run.driver.compiled_chunk).
    play = functools.partial(run, num_episodes=chunk, episodes=(0, config.num_episodes))

    def train(key: jax.Array):
        def one_chunk(carry, first):
            return play(carry, first_episode=first)

        firsts = jnp.asarray(chunk_firsts, jnp.int32)
        carry, metrics = jax.lax.scan(one_chunk, init(key), firsts)
        # [chunks, chunk, ...] -> [episodes, ...]
        return carry, jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), metrics)

    return train


def with_adam_count(carry: Carry, count: int) -> Carry:
    """``carry`` with every Adam step count set to ``count``, moments and weights kept.

    To play on at a later episode use :func:`continue_at`, which also turns the replay
    ring to that episode's write slot; this alone is for a learning step at ``count``.
    """
    return carry.replace(opt_state=interface.with_adam_count(carry.opt_state, count))


def continue_at(config: DQNConfig, carry: Carry, episode: int) -> Carry:
    """``carry`` made ready to play on at ``episode`` instead of where it stopped.

    For benchmarks and tests of a later phase of the lazy optimiser without the steps
    before it: every Adam step count jumps to the one ``episode`` has in a real run
    (:func:`with_adam_count`; call it on a carry returned by a chunk, whose lazy rows are
    all current), and the replay ring turns so that its next write is the slot the
    trainer writes at that episode's first step (its step number modulo the capacity).
    """
    step_number = episode * config.steps_per_episode
    carry = with_adam_count(carry, int(learn_schedule(config).count(step_number)))
    move = replay.moved_to
    for _ in range(carry.memory.position.ndim):  # a carry of one seed or of a batch of them
        move = jax.vmap(move, (0, None))
    return carry.replace(memory=move(carry.memory, step_number % config.buffer_size))


def seed_keys(base_seed: int, num_seeds: int) -> jax.Array:
    """Independent per-seed keys ``[num_seeds]`` from one base seed."""
    return jax.random.split(jax.random.key(base_seed), num_seeds)
