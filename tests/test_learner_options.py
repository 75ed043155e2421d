"""The learner options beyond the paper, each against a case computed by hand."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuav
from train.algos import replay
from train.algos.dqn import (
    continue_at,
    make_chunk,
    make_env,
    steady_chunk,
    td_loss_of_q,
    td_target,
)
from train.config import DQNConfig, preset


def memory_of(rewards, episode_end, capacity, terminated=None):
    """One agent's memory after adding ``rewards`` in order; obs = step, next_obs = 100 + step."""
    n = len(rewards)
    terminated = terminated or [False] * n
    example = replay.Transition(
        obs=jnp.zeros((1,), jnp.int32),
        action=jnp.zeros((1,), jnp.int32),
        reward=jnp.zeros((1,), jnp.float32),
        next_obs=jnp.zeros((1,), jnp.int32),
        terminated=jnp.zeros((1,), bool),
        episode_end=jnp.zeros((1,), bool),
    )
    memory = replay.init(example, capacity)
    for step in range(n):
        memory = replay.add(
            memory,
            replay.Transition(
                obs=jnp.array([step], jnp.int32),
                action=jnp.array([step % 3], jnp.int32),
                reward=jnp.array([rewards[step]], jnp.float32),
                next_obs=jnp.array([100 + step], jnp.int32),
                terminated=jnp.array([terminated[step]]),
                episode_end=jnp.array([episode_end[step]]),
            ),
        )
    return memory


def n_step_rows(memory, n_step, discount):
    """``{start step: (return, next_obs, terminated, bootstrap discount)}`` over many draws."""
    batch, boot = replay.sample_n_step(memory, jax.random.key(0), 256, n_step, discount)
    rows = {}
    for j in range(256):
        start = int(batch.obs[0, j])
        row = (
            float(batch.reward[0, j]),
            int(batch.next_obs[0, j]),
            bool(batch.terminated[0, j]),
            float(boot[0, j]),
        )
        assert rows.setdefault(start, row) == row
        assert int(batch.action[0, j]) == start % 3  # the action taken at the start
    return rows


def test_n_step_return_stops_at_truncation_and_at_the_newest_slot():
    # Steps 0..5, rewards 1..6; episode 0 is steps 0-2 (truncated after step 2).
    memory = memory_of([1, 2, 3, 4, 5, 6], [False, False, True, False, False, False], 8)
    rows = n_step_rows(memory, 3, 0.5)
    assert rows == {
        0: (1 + 0.5 * 2 + 0.25 * 3, 102, False, 0.125),
        1: (2 + 0.5 * 3, 102, False, 0.25),  # the truncation ends the sum
        2: (3.0, 102, False, 0.5),  # bootstraps from the final observation
        3: (4 + 0.5 * 5 + 0.25 * 6, 105, False, 0.125),
        4: (5 + 0.5 * 6, 105, False, 0.25),  # step 5 is the newest transition
        5: (6.0, 105, False, 0.5),
    }


def test_n_step_return_across_the_ring_wrap_and_a_termination():
    # Capacity 4 after 6 steps holds steps 2, 3, 4, 5 (slots 2, 3, 0, 1).
    memory = memory_of(
        [1, 2, 3, 4, 5, 6],
        [False] * 3 + [True, False, False],
        4,
        [False] * 3 + [True, False, False],
    )
    rows = n_step_rows(memory, 3, 0.5)
    assert rows == {
        2: (3 + 0.5 * 4, 103, True, 0.25),
        3: (4.0, 103, True, 0.5),
        4: (5 + 0.5 * 6, 105, False, 0.25),
        5: (6.0, 105, False, 0.5),
    }
    batch, boot = replay.sample_n_step(memory, jax.random.key(0), 8, 3, 0.5)
    target = td_target(jax.tree.map(lambda x: x[0], batch), jnp.full((8, 2), 10.0), boot[0], None)
    expected = np.where(batch.terminated[0], batch.reward[0], batch.reward[0] + boot[0] * 10.0)
    np.testing.assert_allclose(target, expected)


def test_n_step_one_is_the_one_step_sample():
    memory = memory_of([1, 2, 3], [False, False, True], 4)
    one, boot = replay.sample_n_step(memory, jax.random.key(7), 16, 1, 0.9)
    plain = replay.sample(memory, jax.random.key(7), 16)
    for name in ("obs", "action", "reward", "next_obs", "terminated"):
        np.testing.assert_array_equal(getattr(one, name), getattr(plain, name))
    np.testing.assert_allclose(boot, 0.9)


def test_double_dqn_target_evaluates_the_online_argmax_with_the_target_network():
    batch = replay.Transition(
        obs=jnp.zeros(2, jnp.int32),
        action=jnp.array([0, 1], jnp.int32),
        reward=jnp.array([1.0, 1.0]),
        next_obs=jnp.zeros(2, jnp.int32),
        terminated=jnp.array([False, True]),
    )
    q_next_target = jnp.array([[1.0, 5.0, 3.0], [1.0, 5.0, 3.0]])
    q_next_online = jnp.array([[0.0, 1.0, 9.0], [0.0, 1.0, 9.0]])
    np.testing.assert_allclose(td_target(batch, q_next_target, 0.5), [1 + 0.5 * 5, 1])
    np.testing.assert_allclose(td_target(batch, q_next_target, 0.5, q_next_online), [2.5, 1])


def test_huber_loss_is_quadratic_inside_delta_and_linear_outside():
    batch = replay.Transition(
        obs=jnp.zeros(2, jnp.int32),
        action=jnp.array([0, 0], jnp.int32),
        reward=jnp.array([3.0, 0.5]),
        next_obs=jnp.zeros(2, jnp.int32),
        terminated=jnp.array([True, True]),
    )
    q = jnp.zeros((2, 2))
    huber = td_loss_of_q(q, q, batch, 0.9, loss="huber", huber_delta=1.0)
    np.testing.assert_allclose(huber, ((3.0 - 0.5) + 0.5 * 0.5**2) / 2, rtol=1e-6)
    squared = td_loss_of_q(q, q, batch, 0.9)
    np.testing.assert_allclose(squared, (9.0 + 0.25) / 2, rtol=1e-6)
    wide = td_loss_of_q(q, q, batch, 0.9, loss="huber", huber_delta=10.0)
    np.testing.assert_allclose(wide, squared / 2, rtol=1e-6)


@pytest.mark.parametrize("optimizer", ["adam", "adam_dense"])
def test_polyak_target_is_the_weighted_mean_of_online_and_old_target(optimizer):
    cfg = preset(
        "tiny", num_episodes=1, target_update_every=1, target_tau=0.25, optimizer=optimizer
    )
    init, run = make_chunk(cfg)
    carry = init(jax.random.key(0))
    after, _ = jax.jit(lambda c: run(c, 1))(carry)
    expected = jax.tree.map(
        lambda online, old: 0.25 * online + 0.75 * old, after.params, carry.target_params
    )
    for got, want in zip(
        jax.tree.leaves(after.target_params), jax.tree.leaves(expected), strict=True
    ):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    moved = jax.tree.leaves(
        jax.tree.map(lambda a, b: jnp.abs(a - b).max(), after.params, carry.params)
    )
    assert max(float(x) for x in moved) > 0  # the online network did learn


def test_exploring_starts_randomise_training_starts_only():
    cfg = preset("quick", exploring_starts=True)
    train_env, params = make_env(cfg, training=True)
    eval_env, _ = make_env(cfg)
    assert train_env.cfg.start == "random" and eval_env.cfg.start == "corners"
    starts = {
        tuple(np.asarray(train_env.reset(jax.random.key(k), params)[1].uav_cell).ravel())
        for k in range(8)
    }
    assert len(starts) > 1
    corner = {
        tuple(np.asarray(eval_env.reset(jax.random.key(k), params)[1].uav_cell).ravel())
        for k in range(8)
    }
    assert len(corner) == 1


def test_options_in_the_lazy_row_path_match_dense_adam():
    """Double DQN, 3-step returns and Huber through the lazy optimiser's row gradient."""
    losses, later = {}, 500
    for optimizer in ("adam", "adam_dense"):
        cfg = preset(
            "tiny",
            num_episodes=1,
            chunk_episodes=1,
            optimizer=optimizer,
            double_dqn=True,
            n_step=3,
            loss="huber",
            env_overrides=dict(episode_length=60),
        )
        init, run = make_chunk(cfg)
        # Episode 0 fills the memory (the lazy optimiser's dense phase); the measured
        # episode runs at Adam step 29 991, where the lazy optimiser takes its row path.
        carry, _ = jax.jit(lambda k, init=init, run=run: run(init(k), 1, 0, episodes=(0, 1)))(
            jax.random.key(1)
        )
        carry = continue_at(cfg, carry, later)
        steady = bool(steady_chunk(cfg, later))
        assert steady == (optimizer == "adam")
        measured = jax.jit(lambda c, run=run, steady=steady: run(c, 1, later, steady))
        losses[optimizer] = np.asarray(measured(carry)[1]["loss"])
    assert np.all(losses["adam"] > 0)
    np.testing.assert_allclose(losses["adam"], losses["adam_dense"], rtol=1e-5)


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("n_step", 0, "[1, buffer_size=1000]"),
        ("n_step", 1001, "[1, buffer_size=1000]"),
        ("target_tau", 0.0, "(0, 1]"),
        ("target_tau", 1.5, "(0, 1]"),
        ("loss", "l1", "'squared', 'huber'"),
        ("huber_delta", 0.0, "a float in (0, 3.4e+38]"),
        ("huber_delta", 1e300, "a float in (0, 3.4e+38]"),  # finite in float64 only
        ("learning_rate", 1e300, "a float in (0, 3.4e+38]"),
        ("shaping_weight", 1e300, "a float in [0, 3.4e+38]"),
        ("double_dqn", 1, "True or False"),
        ("exploring_starts", "yes", "True or False"),
    ],
)
def test_bad_option_names_the_field_and_range(field, value, allowed):
    with pytest.raises(ValueError, match=rf"{field}=.* out of range: allowed .*{_esc(allowed)}"):
        DQNConfig(**{field: value})


def _esc(text: str) -> str:
    import re

    return re.escape(text)


def _other_value(field, default):
    """A valid value of ``field`` other than the quick preset's ``default``."""
    from train.flags import CHOICES

    if isinstance(default, bool):
        return not default
    if field in CHOICES:
        return next(c for c in CHOICES[field] if c != default)
    if isinstance(default, int):
        return default + 1
    return default / 2


def test_every_config_field_has_a_generated_flag():
    """The list comes from the dataclasses: a new field without a flag fails here."""
    import dataclasses

    from train.dqn import build_parser, config_from_args
    from train.flags import config_fields, flag_name

    base = preset("quick")
    for cls, source in ((jaxuav.EnvConfig, base.env), (type(base), base)):
        for field in config_fields(cls):
            default = getattr(source, field.name)
            value = _other_value(field.name, default)
            flag = flag_name(field.name)
            if isinstance(value, bool):
                argv = [flag if value else "--no-" + flag[2:]]
            else:
                argv = [flag, str(value)]
            # A dueling head needs float observations: quick's one-hot state refuses it.
            needs_features = field.name == "dueling"
            features = ["--obs-mode", "features"] if needs_features else []
            cfg = config_from_args(
                build_parser().parse_args(["--preset", "quick", *features, *argv])
            )
            got = getattr(cfg.env if cls is jaxuav.EnvConfig else cfg, field.name)
            assert got == value, (flag, got, value)
            if field.name != "num_episodes":  # it also picks a chunk that divides it
                also = {}
                if needs_features:
                    also["env"] = dataclasses.replace(source.env, obs_mode="features")
                changed = dataclasses.replace(source, **{field.name: value}, **also)
                assert (cfg.env if cls is jaxuav.EnvConfig else cfg) == changed, flag


def test_every_option_has_a_flag():
    from train.dqn import build_parser, config_from_args

    argv = ["--preset", "quick", "--double-dqn", "--n-step", "4", "--loss", "huber"]
    argv += ["--huber-delta", "2.5", "--target-tau", "0.3", "--exploring-starts"]
    argv += ["--buffer-size", "5000", "--hidden-size", "64", "--batch-size", "32"]
    argv += ["--target-update-every", "7", "--target-update-unit", "steps"]
    argv += ["--obs-mode", "features", "--reward-mode", "per_agent"]
    argv += ["--power-action-scope", "own_users"]
    cfg = config_from_args(build_parser().parse_args(argv))
    assert (cfg.double_dqn, cfg.n_step, cfg.loss, cfg.huber_delta) == (True, 4, "huber", 2.5)
    assert (cfg.target_tau, cfg.exploring_starts, cfg.buffer_size) == (0.3, True, 5000)
    assert (cfg.hidden_size, cfg.batch_size) == (64, 32)
    assert (cfg.target_update_every, cfg.target_update_unit) == (7, "steps")
    assert (cfg.env.obs_mode, cfg.env.reward_mode) == ("features", "per_agent")
    assert cfg.env.power_action_scope == "own_users"
    plain = config_from_args(build_parser().parse_args(["--preset", "quick"]))
    assert plain == preset("quick")  # no flag, no change


def test_coverage_potential_by_hand():
    from train.algos.shaping import coverage_potential, shaping_term

    drones = jnp.array([[0.0, 0.0], [100.0, 0.0]])
    users = jnp.array([[0.0, 0.0], [100.0, 100.0]])  # nearest drone: 0 m and 100 m away
    np.testing.assert_allclose(coverage_potential(drones, users, 500.0, 2.0), -2.0 * 50 / 500)
    moved = jnp.array([[0.0, 0.0], [100.0, 50.0]])  # the second drone halves its distance
    term = shaping_term(drones, moved, users, 500.0, 2.0, 0.9)
    np.testing.assert_allclose(term, 0.9 * (-2.0 * 25 / 500) + 2.0 * 50 / 500, rtol=1e-6)


def test_shaping_adds_the_potential_difference_to_the_stored_reward_only():
    import jaxuav
    from train.algos import dqn as L

    cfg = preset("tiny", shaping_weight=3.0)
    learner = L.make_learner(cfg)
    carry = L.init_carry(learner, jax.random.key(0))
    for a in range(learner.env.num_actions):  # the first action that moves the drone
        action = jnp.array([a], jnp.int32)
        obs, state, reward, terminated, truncated, info = learner.env.step(
            jax.random.key(1), carry.env_state, action, learner.env_params
        )
        if not np.array_equal(state.uav_cell, carry.env_state.uav_cell):
            break
    stored = L.transition(learner, carry, action, reward, terminated, truncated, info).reward
    users = learner.env_params.user_xy_m
    before = jaxuav.env.uav_xy_m(carry.env_state, learner.env.cfg)
    after = info["uav_xy_m"]
    assert not np.array_equal(np.asarray(before), np.asarray(after))  # the drone moved

    def potential(xy):
        distance = np.linalg.norm(np.asarray(xy)[:, None] - np.asarray(users)[None], axis=-1)
        return -3.0 * distance.min(axis=0).mean() / learner.env.cfg.area_m

    expected = np.asarray(reward) + cfg.discount * potential(after) - potential(before)
    np.testing.assert_allclose(stored, expected, rtol=1e-5, atol=1e-6)
    plain = L.make_learner(preset("tiny"))
    unshaped = L.transition(plain, carry, action, reward, terminated, truncated, info).reward
    np.testing.assert_array_equal(unshaped, reward)  # weight 0: the environment's reward


def test_dueling_head_is_value_plus_centred_advantages():
    from train.algos.network import QNetwork

    net = QNetwork(num_actions=5, hidden_size=7, dueling=True)
    obs = jax.random.uniform(jax.random.key(0), (3, 4))
    params = net.init(jax.random.key(1), obs)
    p = params["params"]
    assert set(p) == {"input", "output", "value"}
    hidden = np.maximum(np.asarray(obs) @ p["input"]["kernel"] + p["input"]["bias"], 0.0)
    advantage = hidden @ p["output"]["kernel"] + p["output"]["bias"]
    value = hidden @ p["value"]["kernel"] + p["value"]["bias"]
    expected = value + advantage - advantage.mean(axis=-1, keepdims=True)
    np.testing.assert_allclose(net.apply(params, obs), expected, rtol=1e-5, atol=1e-6)
    plain = QNetwork(num_actions=5, hidden_size=7)
    assert set(plain.init(jax.random.key(1), obs)["params"]) == {"input", "output"}


def test_dueling_refuses_the_one_hot_state_by_name():
    with pytest.raises(ValueError, match="dueling=True is out of range.*obs_mode='index'"):
        preset("tiny", dueling=True)  # the tiny preset observes the one-hot index


def test_dueling_trains_on_features_and_changes_the_run():
    from train.algos import dqn as L

    env = {"env_overrides": {"obs_mode": "features"}, "num_episodes": 4}
    cfg = preset("tiny", dueling=True, **env)
    carry, metrics = jax.jit(L.make_train(cfg))(jax.random.key(0))
    start = L.init_carry(L.make_learner(cfg), jax.random.key(0))  # the run's first carry
    value = carry.params["params"]["value"]["kernel"]
    assert value.shape == (1, cfg.hidden_size, 1)
    assert not np.allclose(value, start.params["params"]["value"]["kernel"])  # it learned
    assert np.all(np.isfinite(np.asarray(metrics["loss"])))


def test_matching_potential_by_hand():
    from train.algos.shaping import assignments, coverage_potential, matching_potential

    drones = jnp.array([[0.0, 0.0], [100.0, 0.0]])
    users = jnp.array([[100.0, 0.0], [0.0, 100.0]])
    # drone 0 -> user 1 (100 m) and drone 1 -> user 0 (0 m) beats the other pairing.
    np.testing.assert_allclose(matching_potential(drones, users, 500.0, 2.0), -2.0 * 50 / 500)
    # Both users nearer drone 0 than drone 1: coverage ignores drone 1, matching does not.
    far = jnp.array([[50.0, 50.0], [500.0, 500.0]])
    moved = jnp.array([[50.0, 50.0], [400.0, 400.0]])
    np.testing.assert_allclose(
        coverage_potential(far, users, 500.0, 1.0), coverage_potential(moved, users, 500.0, 1.0)
    )
    assert matching_potential(moved, users, 500.0, 1.0) > matching_potential(far, users, 500.0, 1.0)
    # More drones than users: each user gets a drone of its own (here the nearest two).
    three = jnp.array([[100.0, 0.0], [0.0, 90.0], [400.0, 400.0]])
    expected = -(0.0 + 10.0) / 2 / 500  # user 0 <- drone 0 (0 m), user 1 <- drone 1 (10 m)
    np.testing.assert_allclose(matching_potential(three, users, 500.0, 1.0), expected, rtol=1e-6)
    assert assignments(3, 2).shape == (6, 2, 2) and assignments(2, 3).shape == (6, 2, 2)


def test_matching_shapes_the_stored_reward_and_refuses_too_many_assignments():
    import types

    from train.algos import dqn as L
    from train.algos.shaping import matching_potential

    cfg = preset("quick", shaping_weight=3.0, shaping_potential="matching")  # 2 drones, 2 users
    learner = L.make_learner(cfg)
    # What a transition reads of the carry (compiled: op by op this takes seconds).
    obs, env_state = jax.jit(learner.env.reset)(jax.random.key(0), learner.env_params)
    carry = types.SimpleNamespace(obs=obs, env_state=env_state)
    action = jnp.zeros((learner.num_agents,), jnp.int32)
    step = jax.jit(learner.env.step)(jax.random.key(1), env_state, action, learner.env_params)
    reward, info = step[2], step[5]
    stored = L.transition(learner, carry, action, reward, step[3], step[4], info).reward
    users = learner.env_params.user_xy_m
    before = jaxuav.env.uav_xy_m(carry.env_state, learner.env.cfg)
    area = learner.env.cfg.area_m
    expected = (
        np.asarray(reward)
        + cfg.discount * matching_potential(info["uav_xy_m"], users, area, 3.0)
        - matching_potential(before, users, area, 3.0)
    )
    np.testing.assert_allclose(stored, expected, rtol=1e-5, atol=1e-6)
    coverage = L.make_learner(preset("quick", shaping_weight=3.0))  # the drop: drone 0's cell
    by_coverage = L.transition(coverage, carry, action, reward, step[3], step[4], info).reward
    assert not np.allclose(by_coverage, stored)
    with pytest.raises(ValueError, match="shaping_potential='matching' is out of range"):
        overrides = {"num_uavs": 6, "num_users": 12}  # 12! / 6! = 665 280 assignments
        preset("quick", shaping_potential="matching", env_overrides=overrides)


@pytest.mark.parametrize("every", [1, 2, 3, 7])
@pytest.mark.parametrize("batch_size", [1, 10])
def test_train_every_counts_the_steps_that_learn(every, batch_size):
    """``learn_count`` counts the steps ``learns_at`` names; ``first_step_of_count`` inverts it."""
    from train.optim.schedule import first_step_of_count, learn_count, learns_at

    steps = np.arange(120)
    due = np.asarray([bool(learns_at(n, batch_size, every)) for n in steps])
    counts = np.asarray([int(learn_count(n, batch_size, every)) for n in steps])
    np.testing.assert_array_equal(counts, np.concatenate([[0], np.cumsum(due)[:-1]]))
    assert due[batch_size - 1] and not due[: batch_size - 1].any()
    assert np.all(np.diff(np.flatnonzero(due)) == every)
    for count in range(1, counts[-1] + 1):
        assert first_step_of_count(count, batch_size, every) == np.flatnonzero(counts == count)[0]
