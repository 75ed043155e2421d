"""The JaxMARL adapter: batched rollouts through JaxMARL's own wrappers, equal to the core."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")

from jaxmarl.wrappers.baselines import CTRolloutManager, LogWrapper  # noqa: E402

import jaxuav  # noqa: E402
from jaxuav.wrappers import JaxMARLEnv  # noqa: E402

NUM_ENVS = 64
LENGTH = 7
CFG = jaxuav.EnvConfig(episode_length=LENGTH)


def random_actions(env, key, batch=None):
    keys = jax.random.split(key, env.num_agents)
    space = env.action_space(env.agents[0])
    if batch is None:
        return {a: space.sample(k) for a, k in zip(env.agents, keys, strict=True)}
    return {
        a: jax.vmap(space.sample)(jax.random.split(k, batch))
        for a, k in zip(env.agents, keys, strict=True)
    }


@pytest.mark.parametrize("obs_mode", ["index", "features"])
def test_rewards_observations_and_reset_equal_the_core_on_the_same_keys(obs_mode):
    cfg = jaxuav.EnvConfig(episode_length=LENGTH, obs_mode=obs_mode)
    env = JaxMARLEnv(cfg, one_hot=False, final_observation=True)
    steps = 2 * LENGTH + 3

    def both(key):
        key_reset, key_run = jax.random.split(key)
        obs_m, state_m = env.reset(key_reset)
        obs_c, state_c = jaxuav.reset(key_reset, env.params, cfg)

        def body(carry, key):
            state_m, state_c = carry
            key_act, key_step = jax.random.split(key)
            actions = random_actions(env, key_act)
            stacked = jnp.stack([actions[a] for a in env.agents])
            obs_m, state_m, rew_m, done_m, info_m = env.step(key_step, state_m, actions)
            obs_c, state_c, rew_c, _, trunc_c, info_c = jaxuav.step(
                key_step, state_c, stacked, env.params, cfg
            )
            out = (
                jnp.stack([obs_m[a] for a in env.agents]),
                obs_c,
                jnp.stack([rew_m[a] for a in env.agents]),
                rew_c,
                done_m["__all__"],
                trunc_c,
                info_m["truncated"],
                info_m["final_observation"],
                info_c["final_observation"],
                info_m["team_reward"],
                info_c["team_reward"],
            )
            return (state_m, state_c), out

        first = (jnp.stack([obs_m[a] for a in env.agents]), obs_c)
        return first, jax.lax.scan(body, (state_m, state_c), jax.random.split(key_run, steps))[1]

    (first_m, first_c), out = jax.jit(jax.vmap(both))(jax.random.split(jax.random.key(0), 4))
    np.testing.assert_array_equal(first_m, first_c)
    obs_m, obs_c, rew_m, rew_c, done, trunc, info_trunc, fin_m, fin_c, team_m, team_c = out
    np.testing.assert_array_equal(obs_m, obs_c)
    np.testing.assert_array_equal(rew_m, rew_c)
    np.testing.assert_array_equal(fin_m, fin_c)
    np.testing.assert_array_equal(team_m, team_c)
    np.testing.assert_array_equal(done, trunc)
    np.testing.assert_array_equal(info_trunc[..., 0], trunc)
    # Auto-reset exactly at episode_length, every episode.
    expected = (np.arange(steps) + 1) % LENGTH == 0
    np.testing.assert_array_equal(done, np.broadcast_to(expected, done.shape))


def test_one_hot_observation_is_the_index():
    env = JaxMARLEnv(CFG)
    obs, state = env.reset(jax.random.key(1))
    index, _ = jaxuav.reset(jax.random.key(1), env.params, CFG)
    for a, agent in enumerate(env.agents):
        assert obs[agent].shape == (CFG.num_states,) and obs[agent].dtype == jnp.float32
        assert int(jnp.argmax(obs[agent])) == int(index[a]) and float(obs[agent].sum()) == 1.0
        assert env.observation_space(agent).shape == (CFG.num_states,)
    assert env.agents == ["uav_0", "uav_1"]


def test_log_wrapper_returns_are_the_summed_team_rewards():
    env = LogWrapper(JaxMARLEnv(CFG))
    steps = 3 * LENGTH

    def rollout(key):
        key_reset, key_run = jax.random.split(key)
        obs, state = env.reset(key_reset)

        def body(state, key):
            key_act, key_step = jax.random.split(key)
            _, state, reward, done, info = env.step(key_step, state, random_actions(env, key_act))
            return state, (reward["uav_0"], info["team_reward"], done["__all__"], info)

        return jax.lax.scan(body, state, jax.random.split(key_run, steps))[1]

    reward, team, done, info = jax.jit(jax.vmap(rollout))(
        jax.random.split(jax.random.key(2), NUM_ENVS)
    )
    np.testing.assert_allclose(reward, team, rtol=1e-6)  # reward_mode="team"
    ends = np.flatnonzero(np.asarray(done[0]))
    assert list(ends) == [LENGTH - 1, 2 * LENGTH - 1, 3 * LENGTH - 1]
    returned = np.asarray(info["returned_episode_returns"])  # [envs, steps, agents]
    for episode, end in enumerate(ends):
        summed = np.asarray(team)[:, episode * LENGTH : end + 1].sum(axis=1)
        np.testing.assert_allclose(returned[:, end, 0], summed, rtol=1e-5)
        np.testing.assert_allclose(returned[:, end, 1], summed, rtol=1e-5)
        assert np.all(np.asarray(info["returned_episode_lengths"])[:, end] == LENGTH)


def batch_rollout(env, key, steps: int):
    """``(first obs, [steps] of (obs, rewards, dones, infos))`` of random play, jitted."""

    def rollout(key):
        key_reset, key_run = jax.random.split(key)
        obs, state = env.batch_reset(key_reset)

        def body(state, key):
            key_act, key_step = jax.random.split(key)
            keys = jax.random.split(key_act, env.num_agents)
            actions = {a: env.batch_sample(k, a) for a, k in zip(env.agents, keys, strict=True)}
            obs, state, reward, done, info = env.batch_step(key_step, state, actions)
            return state, (obs, reward, done, info)

        return obs, jax.lax.scan(body, state, jax.random.split(key_run, steps))[1]

    return jax.jit(rollout)(key)


def test_ct_rollout_manager_batches_64_environments_under_jit():
    base = JaxMARLEnv(jaxuav.EnvConfig(episode_length=LENGTH, obs_mode="features"))
    env = CTRolloutManager(LogWrapper(base), batch_size=NUM_ENVS)
    first, (obs, rewards, dones, _) = batch_rollout(env, jax.random.key(3), 2 * LENGTH)
    global_reward, reward, done = rewards["__all__"], rewards["uav_0"], dones["__all__"]
    width = jaxuav.env.observation_size(base.cfg) + base.num_agents  # + agent id
    assert first["uav_0"].shape == (NUM_ENVS, width)
    assert obs["uav_1"].shape == (2 * LENGTH, NUM_ENVS, width)
    np.testing.assert_allclose(global_reward, 2 * reward, rtol=1e-6)  # sum of 2 team rewards
    assert np.all(np.asarray(done).sum(axis=0) == 2)
    assert np.all(np.isfinite(np.asarray(reward))) and np.all(np.asarray(reward) >= 0)


@pytest.mark.parametrize("reward_mode", ["team", "per_agent"])
def test_the_rollout_manager_gives_the_team_reward_as_the_global_one(reward_mode):
    """``rewards["__all__"]`` is the team reward once, as in JaxMARL's shared-reward envs."""
    from jaxuav.wrappers.jaxmarl_env import rollout_manager

    cfg = jaxuav.EnvConfig(episode_length=LENGTH, obs_mode="features", reward_mode=reward_mode)
    env = rollout_manager(LogWrapper(JaxMARLEnv(cfg)), batch_size=8)
    _, (_, rewards, _, infos) = batch_rollout(env, jax.random.key(5), LENGTH)
    team = infos["team_reward"]
    np.testing.assert_allclose(rewards["__all__"], team, rtol=1e-5)
    if reward_mode == "per_agent":
        summed = sum(rewards[a] for a in env.agents)
        np.testing.assert_allclose(summed, team, rtol=1e-5)
    assert float(np.asarray(team).max()) > 0
