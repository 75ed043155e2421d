"""Team learners: VDN's shared-out targets by hand, and one step against a joint-loss reference."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxuav
from train.algos import dqn as L
from train.algos import replay, team
from train.config import DQNConfig
from train.optim.schedule import At, Phase


def _batch(reward, terminated):
    reward = jnp.asarray(reward, jnp.float32)
    return replay.Transition(
        obs=jnp.zeros(reward.shape, jnp.int32),
        action=jnp.zeros(reward.shape, jnp.int32),
        reward=reward,
        next_obs=jnp.zeros(reward.shape, jnp.int32),
        terminated=jnp.asarray(terminated),
    )


def test_shared_rewards_by_hand():
    # Two drones, two joint samples: Q = (2, 3) and (1, 1), V' = (4, 5) and (7, 7), r = 1.
    batch = _batch([[1.0, 1.0], [1.0, 1.0]], [[False, True], [False, True]])
    q_taken = jnp.array([[2.0, 1.0], [3.0, 1.0]])
    next_value = jnp.array([[4.0, 7.0], [5.0, 7.0]])
    rewards = team.shared_rewards(batch, jnp.full((2,), 0.9), q_taken, next_value)
    # Sample 0: y = 1 + 0.9·9 = 9.1; drone 0's share y - Q_1 = 6.1 = r_0 + 0.9·4.
    # Sample 1 is terminal: y = 1; drone 0's share 1 - Q_1 = 0 = r_0.
    np.testing.assert_allclose(rewards, [[1 + 0.9 * 5 - 3, 0.0], [1 + 0.9 * 4 - 2, 0.0]], rtol=1e-6)
    own_target = rewards + 0.9 * (1 - batch.terminated) * next_value
    team_target = 1 + 0.9 * (1 - batch.terminated[0]) * next_value.sum(0)
    np.testing.assert_allclose(
        own_target + q_taken.sum(0) - q_taken, jnp.broadcast_to(team_target, (2, 2)), rtol=1e-6
    )


def test_a_joint_sample_draws_the_same_slots_for_every_drone():
    example = replay.Transition(
        obs=jnp.zeros((3,), jnp.int32),
        action=jnp.zeros((3,), jnp.int32),
        reward=jnp.zeros((3,), jnp.float32),
        next_obs=jnp.zeros((3,), jnp.int32),
        terminated=jnp.zeros((3,), bool),
    )
    memory = replay.init(example, 50)
    for slot in range(50):
        memory = replay.add(memory, example.replace(obs=jnp.full((3,), slot, jnp.int32)))
    joint = replay.sample(memory, jax.random.key(0), 16, joint=True).obs
    assert (joint == joint[:1]).all()
    apart = replay.sample(memory, jax.random.key(0), 16).obs
    assert not (apart == apart[:1]).all()


def _config(optimizer, obs_mode, env=None, **options):
    env = env or jaxuav.EnvConfig(lattice_spacing_m=125.0, episode_length=30, obs_mode=obs_mode)
    return DQNConfig(
        env=env,
        hidden_size=16,
        batch_size=8,
        buffer_size=64,
        learning_rate=1e-2,
        num_episodes=2,
        chunk_episodes=1,
        optimizer=optimizer,
        learner="vdn",
        **options,
    )


def _phase(learner, first_count, end_count):
    """The static optimiser phase the trainer compiles for Adam steps [first, end)."""
    optimizer = learner.optimizer
    return optimizer.phases[int(optimizer.span_phase(first_count, end_count))]


def _code(learner, phase):
    return Phase(learner.optimizer, learner.schedule, phase)


def _filled(learner, key):
    """A carry whose memory holds 30 steps of the VDN learner (it learns from step 8 on)."""
    code = _code(learner, _phase(learner, 0, int(learner.schedule.count(30))))

    def steps(carry):
        step = lambda c, n: (L.env_step(learner, c, n, code)[0], None)  # noqa: E731
        return jax.lax.scan(step, carry, jnp.arange(30, dtype=jnp.int32))[0]

    return jax.jit(steps)(L.init_carry(learner, key))


def _reference_step(learner, carry, key, count):
    """VDN written out: Adam on the gradient of mean_b (Σ_i Q_i - y)², every weight dense."""
    config, net = learner.config, learner.network
    batch, discount = L.sample(learner, carry.memory, key)
    discount = jnp.broadcast_to(
        jnp.reshape(discount, discount.shape + (1,) * (2 - discount.ndim)), batch.reward.shape
    )[0]
    q_next = jax.vmap(net.apply)(carry.target_params, batch.next_obs)  # [A, B, actions]
    if config.double_dqn:
        best = jnp.argmax(jax.vmap(net.apply)(carry.params, batch.next_obs), axis=-1)
        next_value = jnp.take_along_axis(q_next, best[..., None], axis=-1)[..., 0]
    else:
        next_value = q_next.max(-1)
    y = batch.reward[0] + discount * (1 - batch.terminated[0]) * next_value.sum(0)

    def joint_loss(params):
        q = jax.vmap(net.apply)(params, batch.obs)
        q_tot = jnp.take_along_axis(q, batch.action[..., None], axis=-1)[..., 0].sum(0)
        if config.loss == "huber":
            return jnp.mean(optax.losses.huber_loss(q_tot, y, delta=config.huber_delta))
        return jnp.mean((q_tot - y) ** 2)

    loss, grads = jax.value_and_grad(joint_loss)(carry.params)
    tx = optax.adam(config.learning_rate)
    state = jax.vmap(tx.init)(carry.params)
    state = jax.tree.map(lambda s: jnp.full_like(s, count) if s.dtype == jnp.int32 else s, state)
    updates, _ = jax.vmap(tx.update)(grads, state, carry.params)
    return optax.apply_updates(carry.params, updates), loss


@pytest.mark.parametrize(
    "optimizer, obs_mode, count, options",
    [
        ("adam_dense", "features", 0, {}),
        ("adam_dense", "index", 0, dict(double_dqn=True, n_step=3, loss="huber")),
        ("adam", "index", 0, {}),  # the lazy optimiser's dense phase
        ("adam", "index", 30_000, dict(double_dqn=True, n_step=3)),  # its row path
    ],
)
def test_one_vdn_step_equals_adam_on_the_joint_loss(optimizer, obs_mode, count, options):
    learner = L.make_learner(_config(optimizer, obs_mode, **options))
    carry = _filled(learner, jax.random.key(3))
    # From zero moments at Adam step ``count``, as the reference starts.
    fresh = L.with_adam_count(
        carry.replace(opt_state=jax.vmap(learner.optimizer.init)(carry.params)), count
    )
    key = jax.random.key(7)

    phase = _phase(learner, count, count + 1)  # the code the trainer runs at this count

    @jax.jit  # one program each, not an eager dispatch (and compile) per operation
    def learned(carry, key):
        opt = At(learner.optimizer, jnp.int32(count), phase)
        params, opt_state, loss = L.learn(learner, carry, key, True, opt)
        stepped = carry.replace(params=params, opt_state=opt_state)
        after = At(learner.optimizer, jnp.int32(count + 1), phase)
        return L.up_to_date(learner, stepped, after).params, loss

    params, loss = learned(fresh, key)
    expected, expected_loss = jax.jit(lambda c, k: _reference_step(learner, c, k, count))(
        fresh, key
    )
    for got, want in zip(jax.tree.leaves(params), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-6)
    np.testing.assert_allclose(loss, jnp.full((2,), expected_loss), rtol=2e-5)


def test_vdn_stores_the_team_reward_and_trains_end_to_end():
    cfg = _config(
        "adam_dense",  # the lazy optimiser's VDN step is tested above, against Adam
        "index",
        env=jaxuav.EnvConfig(lattice_spacing_m=125.0, episode_length=30, reward_mode="per_agent"),
    )
    carry, metrics = jax.jit(L.make_train(cfg))(jax.random.key(0))
    assert np.isfinite(np.asarray(metrics["loss"])).all() and np.all(
        np.asarray(metrics["loss"]) > 0
    )
    stored = np.asarray(carry.memory.data.reward)  # [A, capacity]: the team's, not each drone's
    np.testing.assert_array_equal(stored[0], stored[1])
    own = np.asarray(metrics["episode_reward"])  # [episodes, A]: each drone's own users
    np.testing.assert_allclose(own.sum(-1), np.asarray(metrics["team_reward"]), rtol=1e-5)


def test_team_spirit_mixes_each_reward_with_the_team_share_by_hand():
    own = jnp.array([3.0, 1.0, 0.0])
    info = {"team_reward": jnp.float32(4.0)}  # the team's share: 4 / 3 drones
    mixed = team.Independent(0.25).stored_reward(own, info)
    np.testing.assert_allclose(mixed, 0.75 * np.array([3.0, 1.0, 0.0]) + 0.25 * 4.0 / 3)
    assert team.Independent(0.0).stored_reward(own, info) is own  # the paper's, untouched
    np.testing.assert_allclose(team.Independent(1.0).stored_reward(own, info), [4 / 3] * 3)


def test_team_spirit_reaches_the_stored_reward_and_is_refused_for_vdn():
    cfg = _config(
        "adam_dense",
        "index",
        env=jaxuav.EnvConfig(lattice_spacing_m=125.0, episode_length=30, reward_mode="per_agent"),
    )
    spirited = dataclasses.replace(cfg, learner="iql", team_spirit=0.5)
    carry, metrics = jax.jit(L.make_train(spirited))(jax.random.key(0))
    stored = np.asarray(carry.memory.data.reward)  # [A, capacity]
    # Each slot's two rewards are r_i / 2 + team / 4: not one team value (VDN's), and
    # not the run without the mix.
    assert not np.allclose(stored[0], stored[1])
    plain, _ = jax.jit(L.make_train(dataclasses.replace(cfg, learner="iql")))(jax.random.key(0))
    assert not np.allclose(stored, np.asarray(plain.memory.data.reward))
    assert np.isfinite(np.asarray(metrics["loss"])).all()
    with pytest.raises(ValueError, match="team_spirit=0.5 is out of range: allowed 0 with"):
        dataclasses.replace(cfg, learner="vdn", team_spirit=0.5)
    with pytest.raises(ValueError, match="team_spirit=2 is out of range: allowed a float"):
        dataclasses.replace(cfg, learner="iql", team_spirit=2)
