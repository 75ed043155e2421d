"""User drops drawn inside the program, a new one per episode, and observations that see them."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuav
from jaxuav import drops
from jaxuav.env import observation_size, observation_space

CFG = jaxuav.EnvConfig(episode_length=3, users="per_episode", obs_mode="relative")


@pytest.mark.parametrize("drop", ["lattice", "uniform"])
def test_drops_are_pure_jittable_distinct_and_inside_the_area(drop):
    cfg = dataclasses.replace(CFG, num_users=6, drop=drop)
    key = jax.random.key(0)
    batch = np.asarray(jax.jit(lambda k: drops.sample_drops(k, cfg, 64))(key))
    assert batch.shape == (64, 6, 2)
    np.testing.assert_array_equal(batch, np.asarray(drops.sample_drops(key, cfg, 64)))
    assert (batch >= 0).all() and (batch <= cfg.area_m).all()
    for users in batch:  # no two users of a drop on one point
        assert len({tuple(u) for u in users.tolist()}) == 6
    if drop == "lattice":
        steps = batch / cfg.lattice_spacing_m
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-4)
    assert len({b.tobytes() for b in batch}) == 64  # different keys, different drops


def test_a_lattice_drop_is_the_host_draw_of_default_params():
    cfg = jaxuav.EnvConfig()
    for seed in range(5):
        key = jax.random.key(seed)
        np.testing.assert_allclose(
            drops.sample_drop(key, cfg), jaxuav.config.random_lattice_users(cfg, key)
        )


def test_each_reset_draws_a_drop_and_the_auto_reset_a_new_one():
    params = jaxuav.default_params(CFG, jax.random.key(0))
    step = jax.jit(jaxuav.step, static_argnames="cfg")
    _, state = jaxuav.reset(jax.random.key(1), params, CFG)
    _, again = jaxuav.reset(jax.random.key(1), params, CFG)
    np.testing.assert_array_equal(state.user_xy_m, again.user_xy_m)  # pure
    seen = [np.asarray(state.user_xy_m)]
    for t in range(3 * CFG.episode_length):
        _, state, _, _, truncated, info = step(
            jax.random.key(10 + t), state, jnp.array([0, 4]), params, CFG
        )
        if bool(truncated):
            seen.append(np.asarray(state.user_xy_m))
        else:  # within an episode the users stand still, and info reports where
            np.testing.assert_array_equal(info["user_xy_m"], seen[-1])
    assert len(seen) == 4 and len({s.tobytes() for s in seen}) == 4


def test_the_drop_in_the_state_drives_the_physics_as_params_do():
    fixed = dataclasses.replace(CFG, users="fixed")
    params = jaxuav.default_params(fixed, jax.random.key(2))
    obs_fixed, state_fixed = jaxuav.reset(jax.random.key(3), params, fixed)
    assert state_fixed.user_xy_m is None  # the paper's state is unchanged
    # The same drop held in the state instead of params: the same step.
    other = params.replace(user_xy_m=jnp.zeros_like(params.user_xy_m))
    state_held = state_fixed.replace(user_xy_m=params.user_xy_m)
    action = jnp.array([2, 5])
    a = jaxuav.step(jax.random.key(4), state_fixed, action, params, fixed)
    b = jaxuav.step(jax.random.key(4), state_held, action, other, CFG)
    np.testing.assert_array_equal(a[0], b[0])  # observations
    np.testing.assert_array_equal(a[2], b[2])  # rewards
    for name in ("sinr", "association", "team_reward"):
        np.testing.assert_array_equal(a[5][name], b[5][name])


def test_relative_observations_by_hand():
    cfg = dataclasses.replace(CFG, num_uavs=3, users="fixed")
    params = jaxuav.make_params(cfg, [[500.0, 250.0], [0.0, 100.0]])
    _, state = jaxuav.reset(jax.random.key(0), params, cfg)
    state = state.replace(uav_cell=jnp.array([[0, 0], [10, 10], [2, 4]], jnp.int32))
    obs = np.asarray(jaxuav.env.observe(state, cfg, params))
    assert obs.shape == (3, observation_size(cfg)) == (3, 2 + 2 + 2 + 4 + 4 + 4)
    assert bool(observation_space(cfg).contains(obs[0]))
    offsets = obs[:, 10:]
    # Drone 0 at (0, 0): users at (1, 0.5) and (0, 0.2), drones 1 and 2 at (1, 1), (0.2, 0.4).
    np.testing.assert_allclose(offsets[0], [1.0, 0.5, 0.0, 0.2, 1.0, 1.0, 0.2, 0.4], atol=1e-6)
    # Drone 1 at (500, 500): the others seen from it (drone 0, then drone 2).
    np.testing.assert_allclose(offsets[1, 4:], [-1.0, -1.0, -0.8, -0.6], atol=1e-6)
    with pytest.raises(ValueError, match="pass params"):
        jaxuav.env.observe(state, cfg)  # the fixed drop lives in params


def test_relative_observations_of_one_drone_hold_only_the_users():
    cfg = dataclasses.replace(CFG, num_uavs=1, users="fixed")
    params = jaxuav.make_params(cfg, [[500.0, 250.0], [0.0, 100.0]])
    obs, state = jaxuav.reset(jax.random.key(0), params, cfg)  # drone 0 at (0, 0)
    assert obs.shape == (1, observation_size(cfg)) == (1, 2 + 2 + 2 + 4 + 4)
    np.testing.assert_allclose(obs[0, -4:], [1.0, 0.5, 0.0, 0.2], atol=1e-6)
    obs, *_ = jaxuav.step(jax.random.key(1), state, jnp.array([0]), params, cfg)
    assert bool(observation_space(cfg).contains(obs[0]))


def test_bad_switches_name_the_field():
    with pytest.raises(ValueError, match=r"users='sometimes' is out of range"):
        jaxuav.EnvConfig(users="sometimes")
    with pytest.raises(ValueError, match=r"drop='grid' is out of range"):
        jaxuav.EnvConfig(drop="grid")
    with pytest.raises(ValueError, match=r"num_users=5 is out of range: allowed <= 4"):
        jaxuav.EnvConfig(
            num_users=5, lattice_spacing_m=500.0, users="per_episode", obs_mode="relative"
        )
