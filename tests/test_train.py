"""The DQN trainer: replay memory, network, schedule, determinism, chunking, resume, learning."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuav
from tests.options import DENSE_ADAM
from train import dqn as cli
from train.algos import replay
from train.algos.dqn import epsilon, make_chunk, make_train, seed_keys
from train.algos.network import OneHotDense
from train.config import DQNConfig, preset
from train.evaluate import evaluate
from train.evaluate import main as evaluate_main
from train.run import driver

ROOT = Path(__file__).resolve().parents[1]


def tiny(**kw):
    return preset("tiny", **kw)


def example(num_agents=2):
    return replay.Transition(
        obs=jnp.zeros((num_agents,), jnp.int32),
        action=jnp.zeros((num_agents,), jnp.int32),
        reward=jnp.zeros((num_agents,), jnp.float32),
        next_obs=jnp.zeros((num_agents,), jnp.int32),
        terminated=jnp.zeros((num_agents,), bool),
    )


def test_replay_wraps_around_and_keeps_the_newest():
    memory = replay.init(example(), capacity=3)
    for t in range(5):
        tr = example().replace(obs=jnp.array([t, 10 + t], jnp.int32))
        memory = replay.add(memory, tr)
    assert int(memory.size) == 3 and int(memory.position) == 5 % 3
    np.testing.assert_array_equal(np.sort(memory.data.obs[0]), [2, 3, 4])
    np.testing.assert_array_equal(np.sort(memory.data.obs[1]), [12, 13, 14])


def test_replay_writes_the_same_with_an_unbatched_slot_under_a_vmap():
    def fill(slot_given):
        def run(offset):
            memory = replay.init(example(), capacity=3)
            for t in range(5):
                tr = example().replace(obs=jnp.array([t, 10 + t], jnp.int32) + offset)
                memory = replay.add(memory, tr, t % 3 if slot_given else None)
            return memory

        return jax.vmap(run)(jnp.arange(2) * 100)  # two "seeds", the slot unbatched

    by_slot, by_mask = fill(True), fill(False)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool((a == b).all()), by_slot, by_mask))
    np.testing.assert_array_equal(by_slot.data.obs[1, 0], [103, 104, 102])


@pytest.mark.parametrize("first_slot", [0, 5, 47])
def test_a_memory_started_at_any_slot_samples_what_was_written(first_slot):
    # A chunk may start on an empty memory at any step number, so the trainer's first
    # slot is step_number % capacity; the sampler must read those slots, not 0 … size−1.
    memory = replay.init(example(), capacity=50)
    for t in range(12):
        tr = example().replace(obs=jnp.array([t, 100 + t], jnp.int32))
        memory = replay.add(memory, tr, (first_slot + t) % 50)
    assert int(memory.size) == 12 and int(memory.position) == (first_slot + 12) % 50
    batch = replay.sample(memory, jax.random.key(0), 2000)
    assert set(np.unique(batch.obs[0])) == set(range(12))
    assert set(np.unique(batch.obs[1])) == set(range(100, 112))
    joint = replay.sample(memory, jax.random.key(1), 2000, joint=True)
    np.testing.assert_array_equal(joint.obs[1], joint.obs[0] + 100)


def test_a_memory_from_slot_0_samples_the_same_with_or_without_the_slot():
    # Bit-identity of every run from its first step: same draws, same transitions.
    def filled(slot_given):
        memory = replay.init(example(), capacity=50)
        for t in range(70):
            tr = example().replace(obs=jnp.array([t, 100 + t], jnp.int32))
            memory = replay.add(memory, tr, t % 50 if slot_given else None)
            if t in (11, 69):
                yield replay.sample(memory, jax.random.key(t), 64).obs

    for by_slot, by_mask in zip(filled(True), filled(False), strict=True):
        np.testing.assert_array_equal(by_slot, by_mask)


@pytest.mark.parametrize("capacity, written", [(50, 12), (50, 70)])
def test_a_memory_moved_to_another_slot_keeps_its_transitions_in_order(capacity, written):
    memory = replay.init(example(), capacity)
    for t in range(written):
        memory = replay.add(memory, example().replace(obs=jnp.array([t, 100 + t], jnp.int32)))
    moved = replay.moved_to(memory, 31)
    assert int(moved.position) == 31 and int(moved.size) == int(memory.size)
    newest = [(int(p) - 1 - i) % capacity for p in (memory.position, 31) for i in range(5)]
    np.testing.assert_array_equal(moved.data.obs[:, newest[5:]], memory.data.obs[:, newest[:5]])
    if written < capacity:  # what the sampler reads before a full memory is unchanged
        key = jax.random.key(3)
        np.testing.assert_array_equal(
            replay.sample(moved, key, 64).obs, replay.sample(memory, key, 64).obs
        )


def test_the_trainer_writes_at_the_memory_position():
    # One write per environment step from step 0: the ring's position after a run that
    # wrapped it is the step count modulo the capacity.
    cfg = tiny(buffer_size=13)
    carry, _ = jax.jit(make_train(cfg))(jax.random.key(0))
    steps = cfg.num_episodes * cfg.steps_per_episode
    assert steps > 13 and int(carry.memory.position) == steps % 13 == int(carry.global_step) % 13


def test_replay_samples_only_valid_slots_per_agent():
    memory = replay.init(example(), capacity=50)
    assert not bool(replay.can_sample(memory, 10))
    for t in range(12):
        memory = replay.add(memory, example().replace(obs=jnp.array([t, 100 + t], jnp.int32)))
    assert bool(replay.can_sample(memory, 10))
    batch = replay.sample(memory, jax.random.key(0), 2000)
    assert batch.obs.shape == (2, 2000)
    assert set(np.unique(batch.obs[0])) == set(range(12))
    assert set(np.unique(batch.obs[1])) == set(range(100, 112))


def test_replay_rejects_bad_capacity_and_dtype():
    with pytest.raises(ValueError, match="capacity"):
        replay.init(example(), 0)
    memory = replay.init(example(), 4)
    with pytest.raises(AssertionError):
        replay.add(memory, example().replace(reward=jnp.zeros((2,), jnp.int32)))


def test_one_hot_gather_equals_dense_on_one_hot():
    gather = OneHotDense(num_inputs=37, features=5)
    dense = nn.Dense(5)
    idx = jnp.array([0, 3, 36, 3])
    params = gather.init(jax.random.key(0), idx)
    out_dense = dense.apply(params, jax.nn.one_hot(idx, 37))
    np.testing.assert_allclose(gather.apply(params, idx), out_dense, rtol=1e-6, atol=1e-6)
    assert jax.tree.map(jnp.shape, params) == jax.tree.map(
        jnp.shape, dense.init(jax.random.key(0), jnp.zeros((1, 37)))
    )


def test_epsilon_schedule_matches_model_values():
    cfg = DQNConfig()
    for episode, value in [(0, 0.9), (1000, 0.831), (5000, 0.604), (20_000, 0.1825)]:
        assert float(epsilon(cfg, jnp.int32(episode * 2000))) == pytest.approx(value, abs=6e-4)
    linear = DQNConfig(eps_schedule="linear")
    assert float(epsilon(linear, jnp.int32(22_475_000))) == pytest.approx(0.001, abs=1e-6)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"batch_size": 0}, "batch_size"),
        ({"batch_size": 2000}, "batch_size"),
        ({"learning_rate": -1.0}, "learning_rate"),
        ({"discount": 1.5}, "discount"),
        ({"eps_start": 2.0}, "eps_start"),
        ({"optimizer": "sgd"}, "optimizer"),
        ({"target_update_unit": "hours"}, "target_update_unit"),
        ({"physics": {"num_antennas": 2.0}}, "num_antennas"),
        ({"physics": {"num_antennas": 1e10}}, "num_antennas"),
        ({"physics": {"noise_w": -1.0}}, "noise_w"),
        ({"physics": {"noise": 1.0}}, "noise"),
        ({"physics": {"noise_w": "x"}}, "noise_w"),
        ({"physics": 3}, "physics"),
    ],
)
def test_bad_dqn_config_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DQNConfig(**kwargs)


def test_physics_is_canonical_and_old_manifests_load():
    """Equal physics compare equal; a manifest's top-level num_antennas becomes physics."""
    assert DQNConfig(physics={"num_antennas": 100}) == DQNConfig()
    cfg = DQNConfig(physics={"noise_w": 1e-9, "num_antennas": 64})
    assert cfg.physics == (("noise_w", 1e-9), ("num_antennas", 64.0))
    assert DQNConfig.from_dict(cfg.to_dict()) == cfg
    old = DQNConfig().to_dict()
    del old["physics"]
    old["num_antennas"] = 50.0
    assert DQNConfig.from_dict(old).physical == {"num_antennas": 50.0}
    assert preset("tiny", physics={"noise_w": 1e-9}).physical == {"noise_w": 1e-9}


@pytest.fixture(scope="module")
def tiny_runs():
    cfg = tiny(num_episodes=8, chunk_episodes=4, env_overrides={"episode_length": 50})
    train = jax.jit(jax.vmap(make_train(cfg)))
    keys = seed_keys(0, 3)
    return cfg, train(keys), train(keys), train(seed_keys(1, 3))


def test_same_seed_is_bit_identical(tiny_runs):
    _, a, b, _ = tiny_runs
    chex.assert_trees_all_equal(a, b)


def test_different_seeds_give_different_inits_and_curves(tiny_runs):
    cfg, (carry, metrics), _, _ = tiny_runs
    init, _ = make_chunk(cfg)
    inits = jax.vmap(init)(seed_keys(0, 3))
    kernels = inits.params["params"]["input"]["kernel"]
    assert not np.array_equal(kernels[0], kernels[1]) and not np.array_equal(kernels[1], kernels[2])
    curves = np.asarray(metrics["episode_reward"][..., 0])
    assert not np.array_equal(curves[0], curves[1]) and not np.array_equal(curves[1], curves[2])


def test_chunked_run_equals_single_scan(tiny_runs):
    cfg, (carry, metrics), _, _ = tiny_runs
    init_seeds, chunk = driver.compiled_chunk(cfg)  # the driver's own (donating) programs
    state = init_seeds(seed_keys(0, 3))
    parts = []
    for i in range(cfg.num_episodes // cfg.chunk_episodes):
        state, m = chunk(state, jnp.int32(i * cfg.chunk_episodes))
        parts.append(m)
    chunked = jax.tree.map(lambda *x: jnp.concatenate(x, axis=1), *parts)
    metrics = dict(metrics)
    chex.assert_trees_all_equal(state, carry)  # the whole training state, bit for bit
    # The mean-TD-loss diagnostic is a reduction that two differently compiled programs
    # may round differently in the last bit; it does not feed back into training.
    loss, chunked_loss = metrics.pop("loss"), chunked.pop("loss")
    chex.assert_trees_all_equal(chunked, metrics)
    np.testing.assert_allclose(chunked_loss, loss, rtol=1e-6)


def test_metrics_shapes(tiny_runs):
    cfg, (_, metrics), _, _ = tiny_runs
    assert metrics["episode_reward"].shape == (3, 8, 1)
    assert metrics["stream_reward"].shape == (3, 8, 1, 1)
    assert metrics["final_uav_xy_m"].shape == (3, 8, 1, 2)
    np.testing.assert_allclose(metrics["team_reward"], metrics["episode_reward"][..., 0], rtol=1e-5)
    assert np.all(np.diff(np.asarray(metrics["epsilon"]), axis=1) < 0)


def test_cli_end_to_end_and_no_silent_overwrite(tmp_path, capsys):
    argv = ["--preset", "tiny", "--seeds", "2", "--episodes", "4", "--episode-length", "30"]
    # The run files do not depend on the optimiser; the SIGKILL test runs the default one.
    argv += ["--out", str(tmp_path), "--name", "run", "--no-progress", *DENSE_ADAM]
    summary = cli.main(argv)
    run_dir = tmp_path / "run"
    files = ("manifest.json", "metrics.npz", "checkpoint.npz", "params.msgpack", "figure1.png")
    for name in (*files, "benchmarks.json"):
        assert (run_dir / name).exists(), name
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["finished"] and manifest["episodes_done"] == 4 and manifest["num_seeds"] == 2
    assert manifest["config"]["env"]["episode_length"] == 30
    environment = manifest["environment"]
    assert {"jax", "jaxlib", "flax", "optax", "backend", "device_kind", "git_revision"} <= set(
        environment
    )
    assert environment["git_dirty"] in (True, False, None)
    assert len(summary["final_mean_reward_per_step_per_seed"]) == 2
    bench = json.loads((run_dir / "benchmarks.json").read_text())
    # tiny: one drone, one user on the lattice -> both optima are R1's 18.7795 per step
    assert bench["relaxed_interference_free_per_step"] == pytest.approx(18.779542, rel=2e-5)
    assert bench["exact_lattice_per_step"] == pytest.approx(18.779542, rel=2e-5)
    np.testing.assert_allclose(
        summary["fraction_of_relaxed_per_seed"],
        np.asarray(summary["final_mean_reward_per_step_per_seed"]) / 18.779542,
        rtol=2e-5,
    )
    before = (run_dir / "metrics.npz").read_bytes()
    with pytest.raises(SystemExit):
        cli.main(argv)
    assert "already exists" in capsys.readouterr().err
    assert (run_dir / "metrics.npz").read_bytes() == before
    summary = cli.main(argv + ["--overwrite", "--no-plot"])
    result = evaluate(run_dir)
    assert len(result["mean_reward_per_step_per_seed"]) == 2
    # The summary's greedy settled fraction is train.evaluate's, and its line says it.
    assert summary[cli.GREEDY_KEY] == result[cli.GREEDY_KEY]
    assert "greedy policy settles at" in capsys.readouterr().out
    np.testing.assert_allclose(
        result["greedy_final_fraction_of_exact_lattice"],
        np.asarray(result["greedy_final_reward_per_step_per_seed"])
        / bench["exact_lattice_per_step"],
        rtol=1e-6,
    )
    # ε-greedy play: ε = 0 is the greedy result, ε = 1 a random walk (another result).
    same = evaluate(run_dir, epsilon=0.0)["mean_reward_per_step_per_seed"]
    assert same == result["mean_reward_per_step_per_seed"]
    random_walk = evaluate(run_dir, epsilon=1.0)["mean_reward_per_step_per_seed"]
    assert random_walk != result["mean_reward_per_step_per_seed"]
    projected = evaluate_main([str(run_dir), "--epsilon-at-episode", "50000"])
    config = DQNConfig.from_dict(json.loads((run_dir / "manifest.json").read_text())["config"])
    expected = config.eps_end + (config.eps_start - config.eps_end) * np.exp(
        -config.eps_decay * 50000 * config.steps_per_episode
    )
    assert projected["epsilon"] == pytest.approx(expected, rel=1e-5)
    with pytest.raises(SystemExit):
        evaluate_main([str(run_dir), "--epsilon", "2"])
    assert "epsilon=2.0 is out of range" in capsys.readouterr().err


def test_sigkill_then_resume_is_bit_identical(tmp_path):
    # The fewest steps that still kill mid-run: chunks of 2 x 150 steps (long enough for
    # the 20 ms poll below to see each one), killed after the fourth of seven, at step
    # 1200, inside the lazy optimiser's row-sparse phase (from Adam step 1000 on). One
    # process (--devices 1), so that SIGKILL leaves no worker behind.
    argv = ["--preset", "tiny", "--seeds", "2", "--episodes", "14", "--chunk-episodes", "2"]
    argv += ["--episode-length", "150", "--no-plot", "--no-reference", "--devices", "1"]
    argv += ["--out", str(tmp_path)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "train.dqn", *argv, "--name", "killed"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    manifest = tmp_path / "killed" / "manifest.json"
    deadline = time.time() + 240
    done = 0
    while time.time() < deadline:
        if manifest.exists():
            try:
                done = json.loads(manifest.read_text()).get("episodes_done", 0)
            except json.JSONDecodeError:
                done = 0
            if done >= 8:
                break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 8 <= done < 14, f"the run was not killed mid-way (episodes_done={done})"
    # --devices 1 as the killed process had it: the same program, which the cache then holds.
    cli.main(["--resume", str(tmp_path / "killed"), "--no-plot", "--no-progress", "--devices", "1"])
    cli.main([*argv, "--name", "straight", "--no-progress"])
    killed = np.load(tmp_path / "killed" / "metrics.npz")
    straight = np.load(tmp_path / "straight" / "metrics.npz")
    assert set(killed.files) == set(straight.files)
    for k in straight.files:
        np.testing.assert_array_equal(killed[k], straight[k], err_msg=k)
    assert (tmp_path / "killed" / "params.msgpack").read_bytes() == (
        tmp_path / "straight" / "params.msgpack"
    ).read_bytes()


def test_a_checkpoint_written_while_the_next_chunk_runs_holds_its_own_chunk(tmp_path):
    # The driver writes chunk k's files while chunk k + 1 runs (its carry donated): the
    # previous checkpoint of a 3-chunk run must be the state a run stopped after 2 holds.
    cfg = preset(
        "tiny",
        num_episodes=6,
        chunk_episodes=2,
        optimizer="adam_dense",
        env_overrides={"episode_length": 20},
    )
    driver.run(cfg, tmp_path / "three", 2, progress=False)
    driver.run(cfg, tmp_path / "two", 2, progress=False, stop_after_chunks=2)
    written_during = np.load(tmp_path / "three" / "checkpoint.prev.npz")
    written_after = np.load(tmp_path / "two" / "checkpoint.npz")
    assert written_during.files == written_after.files
    for k in written_after.files:
        np.testing.assert_array_equal(written_during[k], written_after[k], err_msg=k)
    final = np.load(tmp_path / "three" / "checkpoint.npz")
    assert final[".episode"].tolist() == [6, 6] and written_after[".episode"].tolist() == [4, 4]


def test_greedy_policy_learns_the_tiny_config(tmp_path):
    """1 drone, 1 user, 1 pilot: best achievable is the drone above the user at 0.5 W."""
    cfg = tiny()
    metrics = driver.run(cfg, tmp_path / "learn", num_seeds=2, progress=False)[1]
    assert metrics["team_reward"].shape == (2, cfg.num_episodes)
    best_per_step = 18.779542  # docs/model.md §7.1 R1: drone above the user at 0.5 W
    result = evaluate(tmp_path / "learn")
    final = np.asarray(result["final_reward_per_step_per_seed"])
    mean = np.asarray(result["mean_reward_per_step_per_seed"])
    assert np.all(final >= 0.9 * best_per_step), final
    assert np.all(mean >= 0.85 * best_per_step), mean


def test_sparse_adam_updates_only_the_batch_rows():
    from train.optim.sparse_adam import sparse_adam

    params = {
        "params": {
            "input": {"kernel": jnp.ones((6, 3)), "bias": jnp.zeros(3)},
            "output": {"kernel": jnp.ones((3, 2)), "bias": jnp.zeros(2)},
        }
    }
    head_grads = jax.tree.map(jnp.ones_like, params)
    rows = jnp.array([1, 4, 1])
    row_grads = jnp.array([[2.0, 2.0, 2.0], [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    opt = sparse_adam(0.1)
    new, state = opt.apply(params, opt.init(params), rows, row_grads, head_grads, jnp.bool_(True))
    kernel = np.asarray(new["params"]["input"]["kernel"])
    np.testing.assert_array_equal(kernel[[0, 2, 3, 5]], 1.0)  # untouched rows stay
    np.testing.assert_allclose(kernel[1], 0.9, rtol=1e-4)  # Adam's first step: -lr·sign
    np.testing.assert_allclose(kernel[4], 1.1, rtol=1e-4)
    mu = np.asarray(state.mu["params"]["input"]["kernel"])
    np.testing.assert_allclose(mu[1], 0.1 * 3.0, rtol=1e-6)  # duplicates summed: 2 + 1
    np.testing.assert_array_equal(mu[[0, 2, 3, 5]], 0.0)
    np.testing.assert_allclose(new["params"]["output"]["bias"], -0.1, rtol=1e-4)
    assert int(state.count) == 1
    same, same_state = opt.apply(params, state, rows, row_grads, head_grads, jnp.bool_(False))
    chex.assert_trees_all_equal(same, params)
    chex.assert_trees_all_equal(same_state, state)


def test_q_from_input_rows_is_the_network():
    from train.algos.network import QNetwork, q_from_input_rows

    net = QNetwork(num_actions=5, hidden_size=7, num_states=11)
    idx = jnp.array([0, 3, 10])
    params = net.init(jax.random.key(0), idx)
    rows = params["params"]["input"]["kernel"][idx]
    np.testing.assert_allclose(q_from_input_rows(params, rows), net.apply(params, idx), rtol=1e-6)


def test_sparse_adam_needs_index_observations():
    with pytest.raises(ValueError, match="optimizer"):
        DQNConfig(optimizer="sparse_adam", env=jaxuav.EnvConfig(obs_mode="features"))


def test_sparse_adam_trains_end_to_end():
    cfg = tiny(
        num_episodes=4,
        chunk_episodes=4,
        optimizer="sparse_adam",
        env_overrides={"episode_length": 30},
    )
    carry, metrics = jax.jit(jax.vmap(make_train(cfg)))(seed_keys(0, 2))
    chex.assert_tree_all_finite(metrics)
    assert np.all(np.asarray(metrics["loss"])[:, 1:] > 0)


@pytest.mark.parametrize("unit, every", [("episodes", 2), ("steps", 45)])
def test_target_network_syncs_on_schedule(unit, every):
    """Hard copy every N episodes (or steps): the target changes only at a sync."""
    cfg = tiny(
        num_episodes=3,
        chunk_episodes=3,
        target_update_unit=unit,
        target_update_every=every,
        optimizer="adam_dense",  # the sync is the trainer's, whichever optimiser it holds
        env_overrides={"episode_length": 30},
    )
    init, run = make_chunk(cfg)
    carry = jax.jit(init)(jax.random.key(0))
    first = carry.target_params
    one_episode = jax.jit(lambda c, number: run(c, 1, number))  # one program for both
    carry, _ = one_episode(carry, jnp.int32(0))  # 30 steps, no sync yet
    chex.assert_trees_all_equal(carry.target_params, first)
    carry, _ = one_episode(carry, jnp.int32(1))  # episode 2 / step 45 syncs
    if unit == "episodes":
        chex.assert_trees_all_equal(carry.target_params, carry.params)
    else:
        assert not np.array_equal(
            carry.target_params["params"]["output"]["bias"], first["params"]["output"]["bias"]
        )
        assert not np.array_equal(
            carry.target_params["params"]["output"]["bias"],
            carry.params["params"]["output"]["bias"],
        )


def test_step_counted_copies_between_segments_are_the_per_step_copies():
    """``play_steps`` copies the target between runs of P steps: the same as a check per step."""
    from train.algos import dqn as L
    from train.optim.schedule import Phase

    period = 7  # 30-step episodes: copies after steps 6, 13, 20, 27, then 34, 41, ...
    cfg = tiny(
        num_episodes=2,
        chunk_episodes=2,
        target_update_unit="steps",
        target_update_every=period,
        optimizer="adam_dense",
        env_overrides={"episode_length": 30},
    )
    learner = L.make_learner(cfg)
    carry = jax.jit(lambda key: L.init_carry(learner, key))(jax.random.key(0))
    code = Phase(learner.optimizer, learner.schedule)  # the one phase of adam_dense

    def per_step(c, n):
        c, _ = L.env_step(learner, c, n, code)
        return L.sync_if(learner, (n + 1) % period == 0, c, code.at(n + 1)), None

    reference = jax.jit(lambda c: jax.lax.scan(per_step, c, jnp.arange(60, dtype=jnp.int32))[0])
    segmented = jax.jit(lambda c: L.run_chunk(learner, c, 2, 0)[0])
    expected, got = reference(carry), segmented(carry)
    for name in ("params", "target_params", "opt_state", "memory", "key"):
        chex.assert_trees_all_equal(getattr(got, name), getattr(expected, name))
    assert not np.array_equal(
        got.target_params["params"]["output"]["bias"], got.params["params"]["output"]["bias"]
    )  # the last copy was after step 55: the online network moved on


@pytest.mark.slow
def test_quick_preset_reaches_a_stated_fraction_of_the_exact_optimum(tmp_path):
    """2 drones x 2 users x 2 pilots, quick preset (about 1 min): what docs/study.md reports.

    Most seeds of the paper's learner settle at 92-94 % of the exact optimum (one drone
    serving both users); some settle with one user served, about 45 % (1 of 8 in the
    study; here seed 1 of 2). So the best seed reaches 85 % and every seed 40 %.
    """
    from jaxuav import optimum
    from train.algos.dqn import make_env

    cfg = preset("quick")
    driver.run(cfg, tmp_path / "quick", num_seeds=2, progress=False)
    _, env_params = make_env(cfg)
    exact = optimum.exact_lattice_optimum(env_params, cfg.env)["team_reward"]
    greedy = np.asarray(evaluate(tmp_path / "quick")["mean_reward_per_step_per_seed"])
    assert greedy.max() >= 0.85 * exact and np.all(greedy >= 0.40 * exact), greedy / exact


def test_cli_flags_reach_the_config():
    args = cli.build_parser().parse_args(
        ["--preset", "quick", "--eps-decay", "1e-6", "--start", "random", "--episodes", "60"]
    )
    config = cli.config_from_args(args)
    assert config.eps_decay == 1e-6 and config.env.start == "random"
    assert config.num_episodes == 60 and 60 % config.chunk_episodes == 0
    with pytest.raises(ValueError, match="eps_decay"):
        cli.config_from_args(cli.build_parser().parse_args(["--eps-decay", "-1"]))


def test_the_manifest_says_whether_the_tree_was_dirty(tmp_path, monkeypatch):
    from train.run import io

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "a.txt").write_text("one")
    git = ["git", "-C", str(tmp_path), "-c", "user.email=a@b", "-c", "user.name=a"]
    subprocess.run([*git, "add", "a.txt"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "a"], check=True)
    monkeypatch.setattr(
        io,
        "_git",
        lambda *args: (
            subprocess.run(
                ["git", "-C", str(tmp_path), *args], capture_output=True, text=True, check=True
            ).stdout
        ),
    )
    assert io.git_dirty() is False
    (tmp_path / "a.txt").write_text("two")
    assert io.git_dirty() is True
