"""Gymnasium and PettingZoo adapters: the ecosystems' own checkers, seeding, errors, render."""

import warnings

import jax
import numpy as np
import pytest

import jaxuav
from jaxuav.env import network_reward
from jaxuav.render import UAV_COLOURS

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from jaxuav.wrappers import GymnasiumEnv  # noqa: E402
from jaxuav.wrappers.gymnasium_env import ENV_ID  # noqa: E402

R2_USERS = [[100.0, 100.0], [400.0, 350.0]]

CONFIGS = {
    "one-drone-index": jaxuav.EnvConfig(
        num_uavs=1, num_users=1, num_pilots=1, lattice_spacing_m=250.0, episode_length=12
    ),
    "paper-index": jaxuav.EnvConfig(episode_length=12),
    "paper-features": jaxuav.EnvConfig(episode_length=12, obs_mode="features"),
    "any-drop-relative": jaxuav.EnvConfig(
        episode_length=12, obs_mode="relative", users="per_episode"
    ),
}


def made(cfg, **kw):
    """Through ``gymnasium.make``, so the env has a spec (check_env tests render modes then)."""
    return gymnasium.make(ENV_ID, cfg=cfg, render_mode="rgb_array", **kw).unwrapped


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_gymnasium_check_env_passes_without_warnings(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(made(CONFIGS[name]))


def test_spaces_follow_the_number_of_drones():
    one = made(CONFIGS["one-drone-index"])
    assert one.action_space == gymnasium.spaces.Discrete(one.cfg.num_actions)
    assert one.observation_space == gymnasium.spaces.Discrete(one.cfg.num_states)
    two = made(CONFIGS["paper-features"])
    assert two.action_space == gymnasium.spaces.MultiDiscrete([12, 12])
    assert two.observation_space.shape == (2 * jaxuav.observation_size(two.cfg),)


def _trajectory(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [np.asarray(obs)]
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        out += [np.asarray(obs), reward, terminated, truncated]
    return out


def test_reset_seed_replays_and_different_seeds_differ():
    cfg = jaxuav.EnvConfig(episode_length=12, start="random")
    env = made(cfg)
    actions = [env.action_space.sample() for _ in range(8)]
    first, again = _trajectory(env, 3, actions), _trajectory(env, 3, actions)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    starts = {tuple(np.asarray(env.reset(seed=s)[0]).tolist()) for s in range(6)}
    assert len(starts) > 1  # random start points depend on the seed


def test_rewards_equal_the_functional_core():
    cfg = jaxuav.EnvConfig(episode_length=12)
    params = jaxuav.make_params(cfg, R2_USERS)
    env = GymnasiumEnv(cfg, params)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(10):
        action = rng.integers(0, cfg.num_actions, size=2)
        _, reward, _, _, info = env.step(action)
        expected = network_reward(env.core.state, params, cfg)["team_reward"]
        np.testing.assert_allclose(reward, float(expected), rtol=1e-6)
        np.testing.assert_allclose(info["team_reward"], reward, rtol=1e-6)


def test_episode_truncates_at_its_length_and_never_terminates():
    env = made(CONFIGS["paper-index"])
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(12)]
    assert [t for t, _ in flags] == [False] * 12
    assert [t for _, t in flags] == [False] * 11 + [True]


@pytest.mark.parametrize("action", [12, -1, [0, 12], [0], [0.5, 1.0], "N"])
def test_invalid_actions_raise_a_clear_error(action):
    env = made(CONFIGS["paper-index"])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="out of range: allowed"):
        env.step(np.asarray(action) if not isinstance(action, str) else action)


def test_bad_constructor_arguments_are_refused():
    with pytest.raises(ValueError, match="render_mode"):
        GymnasiumEnv(render_mode="human")
    with pytest.raises(ValueError, match="num_antennas"):
        GymnasiumEnv(num_antennas=1.0)


def test_render_draws_drones_where_they_are():
    cfg = jaxuav.EnvConfig(episode_length=12)
    env = GymnasiumEnv(cfg, jaxuav.make_params(cfg, R2_USERS), render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (400, 400, 3) and image.dtype == np.uint8
    # Default starts are opposite corners: drone 0 bottom-left, drone 1 top-right.
    for colour, (row, col) in zip(UAV_COLOURS[:2], [(390, 9), (9, 390)], strict=True):
        np.testing.assert_array_equal(image[row, col], colour)
    assert GymnasiumEnv(cfg).render() is None  # no render_mode, no picture


def test_stable_baselines3_checker_and_dqn_train_through_the_adapter():
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = made(CONFIGS["one-drone-index"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env)
    model = sb3.DQN("MlpPolicy", env, learning_starts=50, buffer_size=500, seed=0, verbose=0)
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))


# --- PettingZoo -------------------------------------------------------------------------


def _parallel(cfg):
    pytest.importorskip("pettingzoo")
    from jaxuav.wrappers import UAVParallelEnv

    return UAVParallelEnv(cfg, render_mode="rgb_array")


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_pettingzoo_parallel_api_test_passes(name):
    from pettingzoo.test import parallel_api_test

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(_parallel(CONFIGS[name]), num_cycles=30)


def test_pettingzoo_agents_leave_at_truncation_and_rewards_are_per_agent():
    cfg = jaxuav.EnvConfig(episode_length=5, reward_mode="per_agent")
    env = _parallel(cfg)
    obs, infos = env.reset(seed=1)
    assert sorted(obs) == ["uav_0", "uav_1"] == sorted(infos)
    for t in range(5):
        assert env.agents == ["uav_0", "uav_1"]
        _, rewards, _, truncations, infos = env.step({"uav_0": 4, "uav_1": 6})
        assert all(truncations.values()) == (t == 4)
    assert env.agents == []
    team = float(infos["uav_0"]["team_reward"])
    np.testing.assert_allclose(sum(rewards.values()), team, rtol=1e-5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"uav_0": 0, "uav_1": 0})


@pytest.mark.parametrize(
    "actions", [{"uav_0": 0}, {"uav_0": 0, "uav_1": 99}, {"uav_0": 0, "uav_1": 0, "uav_7": 0}]
)
def test_pettingzoo_invalid_actions_raise_a_clear_error(actions):
    env = _parallel(CONFIGS["paper-index"])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="out of range: allowed"):
        env.step(actions)


def test_pettingzoo_and_gymnasium_see_the_same_episode():
    cfg = CONFIGS["paper-index"]
    par, gym_env = _parallel(cfg), made(cfg)
    par.reset(seed=0)
    gym_env.reset(seed=0)
    for action in jax.random.randint(jax.random.key(0), (6, 2), 0, 12).tolist():
        obs, rewards, *_ = par.step({"uav_0": action[0], "uav_1": action[1]})
        gym_obs, reward, *_ = gym_env.step(np.asarray(action))
        np.testing.assert_array_equal([obs["uav_0"], obs["uav_1"]], gym_obs)
        np.testing.assert_allclose(rewards["uav_0"], reward, rtol=1e-6)


def test_import_jaxuav_registers_the_gymnasium_id():
    """A fresh interpreter: ``import jaxuav`` alone makes the id known, with its time limit."""
    import subprocess
    import sys

    code = (
        "import gymnasium, jaxuav; env = gymnasium.make('jaxuav/UAVMIMO-v0'); "
        "print(env.spec.max_episode_steps, type(env.unwrapped).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["2000", "GymnasiumEnv"]
