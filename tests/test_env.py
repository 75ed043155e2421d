"""The RL environment of docs/model.md §5: dynamics, auto-reset, purity, jit/vmap, §7.3 values."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxuav
from jaxuav.env import network_reward
from tests.conftest import tree_index, x64

R2_USERS = [[100.0, 100.0], [400.0, 350.0]]


def r2_env(**kw):
    cfg = jaxuav.EnvConfig(**kw)
    return cfg, jaxuav.make_params(cfg, R2_USERS)


@functools.partial(jax.jit, static_argnames=("cfg", "num_steps"))
def rollout(key, params, cfg, num_steps):
    """Random-action rollout; returns per-step (obs, reward, truncated, info)."""
    obs, state = jaxuav.reset(key, params, cfg)

    def body(carry, key_t):
        state = carry
        key_a, key_s = jax.random.split(key_t)
        action = jaxuav.action_space(cfg).sample(key_a)
        obs, state, reward, terminated, truncated, info = jaxuav.step(
            key_s, state, action, params, cfg
        )
        return state, (obs, reward, terminated, truncated, info, state)

    _, out = jax.lax.scan(body, state, jax.random.split(key, num_steps))
    return out


def set_levels(state, levels, cells):
    return state.replace(
        power_level=jnp.asarray(levels, jnp.int32), uav_cell=jnp.asarray(cells, jnp.int32)
    )


ABOVE_USERS = [[2, 2], [8, 7]]


@pytest.mark.parametrize(
    "levels, team_ref",
    [
        ([[3, 0], [0, 3]], 37.308101),  # §7.3 exhaustive optimum (error_all)
        ([[3, 0], [0, 0]], 18.779542),  # u1 alone at 0.5 W
        ([[2, 0], [0, 2]], 17.845106),  # both at 0.2525 W
        ([[1, 0], [0, 1]], 0.240234),  # both at 5 mW
        ([[3, 3], [0, 0]], 17.639347),  # u1 on both pilots, budget-scaled to 0.25 W each
    ],
)
def test_r3_reward_values(precision, levels, team_ref):
    cfg, params = r2_env()
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    out = network_reward(set_levels(state, levels, ABOVE_USERS), params, cfg)
    assert float(out["team_reward"]) == pytest.approx(team_ref, rel=max(precision, 4e-6))
    np.testing.assert_allclose(out["agent_reward"], out["team_reward"])
    assert float(jnp.sum(out["stream_reward"])) == pytest.approx(float(out["team_reward"]))


def test_r3_strict_single_cell_value(precision):
    """Strict ZF optimum of §7.3: serving drone above u1, the other parked at (0, 0)."""
    cfg, params = r2_env(mu_mode="strict")
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    state = set_levels(state, [[3, 0], [0, 3]], [[2, 2], [0, 0]])
    best = max(
        float(
            network_reward(set_levels(state, [[3, 0], [0, 3]], cells), params, cfg)["team_reward"]
        )
        for cells in ([[2, 2], [0, 0]], [[0, 0], [2, 2]])
    )
    assert best == pytest.approx(33.256054, rel=max(precision, 4e-6))


def test_per_agent_rewards_sum_to_team_reward():
    cfg, params = r2_env(reward_mode="per_agent")
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    out = network_reward(set_levels(state, [[3, 0], [0, 3]], ABOVE_USERS), params, cfg)
    np.testing.assert_allclose(out["agent_reward"], [18.654051, 18.654051], rtol=1e-5)
    assert float(out["agent_reward"].sum()) == pytest.approx(float(out["team_reward"]), rel=1e-6)


def test_moves_and_walls():
    cfg, params = r2_env()
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)  # drones at (0,0) and (500,500)
    key = jax.random.key(1)
    _, s1, *_ = jaxuav.step(key, state, jnp.array([0, 1]), params, cfg)  # N, S
    np.testing.assert_array_equal(s1.uav_cell, [[0, 1], [10, 9]])
    _, s2, *_ = jaxuav.step(key, state, jnp.array([1, 0]), params, cfg)  # S, N: both walls
    np.testing.assert_array_equal(s2.uav_cell, state.uav_cell)
    _, s3, *_ = jaxuav.step(key, state, jnp.array([2, 3]), params, cfg)  # E, W
    np.testing.assert_array_equal(s3.uav_cell, [[1, 0], [9, 10]])


def test_power_actions_clip_set_cursor_and_act_in_drone_order():
    cfg, params = r2_env()
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    key = jax.random.key(1)
    inc = lambda g, w: 4 + 2 * (g * cfg.num_pilots + w)  # noqa: E731
    dec = lambda g, w: inc(g, w) + 1  # noqa: E731
    _, s, *_ = jaxuav.step(key, state, jnp.array([dec(0, 0), inc(1, 1)]), params, cfg)
    np.testing.assert_array_equal(s.power_level, [[0, 0], [0, 1]])  # dec clips at off
    np.testing.assert_array_equal(s.cursor, [[0, 0], [1, 1]])
    full = state.replace(power_level=jnp.full((2, 2), 3, jnp.int32))
    # drone 0 raises (clipped at n = 3), then drone 1 lowers: 2. The other order: 3.
    _, s, *_ = jaxuav.step(key, full, jnp.array([inc(0, 1), dec(0, 1)]), params, cfg)
    assert int(s.power_level[0, 1]) == 2
    _, s, *_ = jaxuav.step(key, full, jnp.array([dec(0, 1), inc(0, 1)]), params, cfg)
    assert int(s.power_level[0, 1]) == 3


@pytest.mark.parametrize("bad", [-1, -100, 12, 10_000])
def test_out_of_range_actions_are_noops_under_jit(bad):
    cfg, params = r2_env()
    step = jax.jit(jaxuav.step, static_argnames="cfg")
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    state = state.replace(power_level=jnp.array([[1, 2], [3, 0]], jnp.int32))
    _, after, *_ = step(jax.random.key(1), state, jnp.array([bad, bad]), params, cfg)
    chex.assert_trees_all_equal(after.replace(time=state.time), state)
    assert int(after.time) == 1


def test_own_users_scope_blocks_power_on_foreign_users():
    cfg, params = r2_env(power_action_scope="own_users")
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    state = state.replace(uav_cell=jnp.array(ABOVE_USERS, jnp.int32))
    # drone 0 serves u0 and drone 1 serves u1: raising each other's users is a no-op
    _, s, *_ = jaxuav.step(jax.random.key(1), state, jnp.array([8, 4]), params, cfg)
    np.testing.assert_array_equal(s.power_level, 0)
    _, s, *_ = jaxuav.step(jax.random.key(1), state, jnp.array([4, 10]), params, cfg)
    np.testing.assert_array_equal(s.power_level, [[1, 0], [0, 1]])


def test_index_observation_formula_and_range():
    cfg, params = r2_env()
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    state = state.replace(
        uav_cell=jnp.array([[3, 4], [10, 10]], jnp.int32),
        cursor=jnp.array([[1, 0], [1, 1]], jnp.int32),
        power_level=jnp.array([[0, 0], [2, 3]], jnp.int32),
    )
    obs = jaxuav.env.observe(state, cfg)
    cell0, cell1 = 4 * 11 + 3, 120
    expected = [((cell0 * 2 + 1) * 2 + 0) * 4 + 2, ((cell1 * 2 + 1) * 2 + 1) * 4 + 3]
    np.testing.assert_array_equal(obs, expected)
    assert obs.dtype == jnp.int32 and int(obs.max()) == cfg.num_states - 1


def test_features_observation_shape_and_range():
    cfg, params = r2_env(obs_mode="features")
    out = rollout(jax.random.key(0), params, cfg, 50)
    obs = out[0]
    assert obs.shape == (50, 2, jaxuav.observation_size(cfg))
    assert float(obs.min()) >= 0.0 and float(obs.max()) <= 1.0
    assert all(bool(jaxuav.observation_space(cfg).contains(o)) for o in obs[:, 0])


@pytest.mark.parametrize("obs_mode", ["index", "features"])
def test_truncation_auto_reset_and_final_observation(obs_mode):
    cfg, params = r2_env(episode_length=7, obs_mode=obs_mode)
    obs, reward, terminated, truncated, info, state = rollout(jax.random.key(3), params, cfg, 21)
    np.testing.assert_array_equal(np.flatnonzero(truncated), [6, 13, 20])
    assert not bool(terminated.any())
    obs0, state0 = jaxuav.reset(jax.random.key(0), params, cfg)
    for t in (6, 13):
        np.testing.assert_array_equal(obs[t], obs0)  # already the next episode
        chex.assert_trees_all_equal(tree_index(state, t), state0)
    not_done = ~np.asarray(truncated)
    np.testing.assert_array_equal(info["final_observation"][not_done], obs[not_done])
    np.testing.assert_array_equal(state.time[:7], [1, 2, 3, 4, 5, 6, 0])


def test_final_observation_is_the_pre_reset_observation():
    cfg, params = r2_env(episode_length=2)
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    key = jax.random.key(1)
    obs1, state1, *_ = jaxuav.step(key, state, jnp.array([0, 4]), params, cfg)
    expected_final, *_ = jaxuav.env.step_env(key, state1, jnp.array([0, 4]), params, cfg)
    obs2, _, _, _, truncated, info = jaxuav.step(key, state1, jnp.array([0, 4]), params, cfg)
    assert bool(truncated)
    np.testing.assert_array_equal(info["final_observation"], expected_final)
    np.testing.assert_array_equal(obs2, jaxuav.reset(key, params, cfg)[0])


@pytest.mark.parametrize("enable_x64", [False, True])
@pytest.mark.parametrize("start", ["corners", "random"])
def test_reset_and_step_trees_have_identical_structure_and_dtypes(enable_x64, start):
    with x64(enable_x64):
        cfg, params = r2_env(start=start)
        obs0, state0 = jaxuav.reset(jax.random.key(0), params, cfg)
        obs1, state1, reward, terminated, truncated, info = jax.jit(
            jaxuav.step, static_argnames="cfg"
        )(jax.random.key(1), state0, jnp.array([0, 4]), params, cfg)
        chex.assert_trees_all_equal_shapes_and_dtypes(state0, state1)
        chex.assert_trees_all_equal_shapes_and_dtypes(obs0, obs1, info["final_observation"])
        assert reward.shape == (2,) and reward.dtype == jaxuav.config.float_dtype()
        assert terminated.dtype == truncated.dtype == jnp.bool_
        assert state1.uav_cell.dtype == state1.time.dtype == jnp.int32


def test_jit_equals_no_jit():
    cfg, params = r2_env(episode_length=5)
    key = jax.random.key(0)
    _, state = jaxuav.reset(key, params, cfg)
    jitted = jax.jit(jaxuav.step, static_argnames="cfg")
    state_j = state
    for t in range(12):
        k = jax.random.fold_in(key, t)
        action = jaxuav.action_space(cfg).sample(k)
        out = jaxuav.step(k, state, action, params, cfg)
        out_j = jitted(k, state_j, action, params, cfg)
        chex.assert_trees_all_close(out, out_j, rtol=1e-6)
        state, state_j = out[1], out_j[1]


def test_vmap_over_keys_equals_python_loop():
    cfg, params = r2_env(start="random")
    keys = jax.random.split(jax.random.key(0), 5)
    batched = jax.vmap(lambda k: rollout(k, params, cfg, 30))(keys)
    for i, k in enumerate(keys):
        chex.assert_trees_all_close(tree_index(batched, i), rollout(k, params, cfg, 30))


def test_param_sweep_under_vmap_without_retrace():
    cfg, _ = r2_env()
    antennas = [10, 20, 30, 40, 50, 100]
    sweep = jaxuav.stack_params(
        [jaxuav.make_params(cfg, R2_USERS, num_antennas=m) for m in antennas]
    )
    _, state = jaxuav.reset(jax.random.key(0), tree_index(sweep, 0), cfg)
    state = set_levels(state, [[3, 0], [0, 3]], ABOVE_USERS)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def team_reward(params):
        return network_reward(state, params, cfg)["team_reward"]

    swept = jax.vmap(team_reward)(sweep)
    loop = [float(team_reward(tree_index(sweep, i))) for i in range(6)]
    np.testing.assert_allclose(swept, loop, rtol=1e-6)
    assert np.all(np.diff(np.asarray(swept)) > 0)  # more antennas, more rate
    # new params *values* of the same structure: still no retrace
    team_reward(jaxuav.make_params(cfg, R2_USERS, num_antennas=77, noise_w=2e-8))


def test_step_does_not_retrace_for_new_params_values():
    cfg, params = r2_env()
    step = jax.jit(chex.assert_max_traces(jaxuav.step, n=1), static_argnames="cfg")
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    for m, noise in [(100.0, 1e-8), (10.0, 1e-9), (40.0, 3e-8)]:
        p = jaxuav.make_params(cfg, R2_USERS, num_antennas=m, noise_w=noise)
        step(jax.random.key(1), state, jnp.array([0, 4]), p, cfg)


def test_same_key_same_trajectory_different_key_different():
    cfg, params = r2_env(episode_length=20)
    a = rollout(jax.random.key(7), params, cfg, 60)
    b = rollout(jax.random.key(7), params, cfg, 60)
    c = rollout(jax.random.key(8), params, cfg, 60)
    chex.assert_trees_all_equal(a, b)
    assert not np.array_equal(a[1], c[1])


# Every example compiles a new size: half the profile's examples (6 by default, 50 slow).
@settings(max_examples=max(4, settings.default.max_examples // 2))
@given(
    st.integers(1, 4),
    st.integers(1, 5),
    st.integers(1, 4),
    st.integers(2, 5),
    st.sampled_from(["error_all", "strict"]),
    st.integers(0, 2**31 - 1),
)
def test_random_episodes_have_finite_rewards_for_any_size(uavs, users, pilots, levels, mu, seed):
    cfg = jaxuav.EnvConfig(
        num_uavs=uavs,
        num_users=users,
        num_pilots=pilots,
        num_power_levels=levels,
        mu_mode=mu,
        episode_length=40,
    )
    params = jaxuav.default_params(cfg, jax.random.key(seed))
    obs, reward, terminated, truncated, info, state = rollout(
        jax.random.key(seed), params, cfg, 100
    )
    chex.assert_tree_all_finite((reward, info["sinr"], info["stream_reward"]))
    assert reward.shape == (100, uavs) and obs.shape == (100, uavs)
    assert np.all(np.asarray(reward) >= 0)
    assert np.all((np.asarray(obs) >= 0) & (np.asarray(obs) < cfg.num_states))
    np.testing.assert_array_less(
        np.asarray(info["power_w"]).sum(-1), float(params.p_max_w) * (1 + 1e-6)
    )
