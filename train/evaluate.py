"""``python -m train.evaluate runs/<run>``: greedy rollouts of a run's saved policies.

Loads ``params.msgpack`` (or, for an unfinished run, the last checkpoint) and
plays ``--episodes`` episodes per seed with ε = 0, printing JSON with the mean
team reward per step per seed and the final drone positions and power levels.
``--drops N --drops-seed S`` plays each seed on ``N`` user drops drawn from ``S`` instead,
each against its own optimum (:mod:`train.drop_eval`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from train import driver, io
from train.errors import fail, file_errors_as_one_line
from train.learner import epsilon as dqn_epsilon
from train.learner import epsilon_greedy, make_env, make_network

#: Seed of the key every evaluation plays with (``train.evaluate``, ``train.sweep``).
EVALUATION_SEED = 12345


#: What :func:`trajectory` records of every step.
TRACE = ("team_reward", "uav_xy_m", "power_w", "association")


def trajectory(config, env, env_params, params, key, num_episodes: int = 1, epsilon=0.0):
    """One seed's play, step by step: ``{name: [episodes * length, ...]}`` of :data:`TRACE`.

    Greedy by default; ``epsilon > 0`` plays ε-greedy with a fixed ε (the training
    schedule's value at some episode), which is how a policy's moving average at that
    episode is projected without training further.
    """
    network = make_network(config, env)
    obs, state = env.reset(key, env_params)

    def body(carry, key_t):
        obs, state = carry
        key_step, key_explore, key_random = jax.random.split(key_t, 3)
        q = jax.vmap(network.apply)(params, obs)
        action = epsilon_greedy(key_explore, key_random, q, epsilon)
        obs, state, reward, _, _, info = env.step(key_step, state, action, env_params)
        return (obs, state), {name: info[name] for name in TRACE}

    steps = num_episodes * config.steps_per_episode
    return jax.lax.scan(body, (obs, state), jax.random.split(key, steps))[1]


def rollout(config, env, env_params, params, key, num_episodes: int = 1, epsilon=0.0):
    """One seed's play: per-step team reward ``[episodes * length]``, final positions, powers."""
    trace = trajectory(config, env, env_params, params, key, num_episodes, epsilon)
    return trace["team_reward"], trace["uav_xy_m"][-1], trace["power_w"][-1]


def greedy_episode(run_dir: Path, seed: int = 0) -> tuple[dict, object, object]:
    """``(trace, config, env_params)``: one greedy episode of seed ``seed`` of a saved run.

    The episode is the one :func:`evaluate` plays for that seed (same key), from the
    configuration's own start points; ``trace`` holds numpy arrays (:func:`trajectory`).
    """
    config, manifest, params = load_params(run_dir)
    if not 0 <= seed < manifest["num_seeds"]:
        raise ValueError(
            f"--seed {seed} is out of range: allowed [0, {manifest['num_seeds'] - 1}] "
            f"(the run has {manifest['num_seeds']} seeds)"
        )
    key = jax.random.split(jax.random.key(EVALUATION_SEED), manifest["num_seeds"])[seed]
    env, env_params = make_env(config)
    seed_params = jax.tree.map(lambda x: x[seed], params)
    play = jax.jit(lambda p, k: trajectory(config, env, env_params, p, k))
    trace = jax.tree.map(np.asarray, play(seed_params, key))
    return trace, config, env_params


def load_params(run_dir: Path):
    """``(config, manifest, params)`` of a run: its final parameters, else its checkpoint's.

    :class:`train.io.RunFileError` names the file that is missing or damaged.
    """
    run_dir = Path(run_dir)
    config, manifest = driver.load_run(run_dir)
    template = driver.carry_template(config, manifest["num_seeds"])
    final, checkpoint = run_dir / "params.msgpack", run_dir / "checkpoint.npz"
    if final.exists():
        params_template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template.params)
        try:
            params = flax.serialization.from_bytes(params_template, final.read_bytes())
        except (ValueError, TypeError, KeyError) as err:
            raise io.RunFileError(f"{final} is damaged ({type(err).__name__}: {err})") from None
    elif checkpoint.exists():
        params = io.arrays_to_tree(template, io.load_npz(checkpoint), str(checkpoint)).params
    else:
        raise io.RunFileError(
            f"{run_dir} has neither params.msgpack nor checkpoint.npz: no trained network yet"
        )
    return config, manifest, params


def _benchmarks(run_dir: Path, config) -> dict | None:
    """The run's ``benchmarks.json``; recomputed (not written) if it is damaged."""
    path = run_dir / "benchmarks.json"
    if not path.exists():
        return None
    try:
        return io.load_json(path)
    except io.RunFileError as err:
        from train.dqn import benchmarks

        print(f"{err}: recomputing it", file=sys.stderr)
        return benchmarks(config)


def evaluate(run_dir: Path, num_episodes: int = 1, epsilon: float = 0.0) -> dict:
    run_dir = Path(run_dir)
    config, manifest, params = load_params(run_dir)
    keys = jax.random.split(jax.random.key(EVALUATION_SEED), manifest["num_seeds"])
    env, env_params = make_env(config)
    play = jax.jit(
        jax.vmap(lambda p, k: rollout(config, env, env_params, p, k, num_episodes, epsilon))
    )
    team, xy, power = play(params, keys)
    out = {
        "run_dir": str(run_dir),
        "episodes": num_episodes,
        "epsilon": epsilon,
        "mean_reward_per_step_per_seed": np.asarray(team.mean(axis=1)).tolist(),
        "final_reward_per_step_per_seed": np.asarray(team[:, -1]).tolist(),
        "final_uav_xy_m": np.asarray(xy).tolist(),
        "final_power_w": np.asarray(power).tolist(),
    }
    if epsilon == 0.0:
        # The state a greedy policy settles in, against benchmarks.json's values.
        out["greedy_final_reward_per_step_per_seed"] = out["final_reward_per_step_per_seed"]
        bench = _benchmarks(run_dir, config)
        if bench is not None:
            for name in ("exact_lattice_per_step", "best_known_feasible_per_step"):
                if bench.get(name):
                    out[f"greedy_final_fraction_of_{name.removesuffix('_per_step')}"] = (
                        np.asarray(team[:, -1]) / bench[name]
                    ).tolist()
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument(
        "--epsilon",
        type=float,
        default=0.0,
        help="play ε-greedy with this fixed ε (0: greedy); --epsilon-at-episode sets it",
    )
    p.add_argument(
        "--epsilon-at-episode",
        type=int,
        help="use the run's own ε schedule at this episode (e.g. 50000 for a projection)",
    )
    p.add_argument(
        "--drops",
        type=int,
        help="play one greedy episode on each of this many user drops instead (train.drop_eval)",
    )
    p.add_argument("--drops-seed", type=int, default=0, help="the key the drops are drawn from")
    args = p.parse_args(argv)
    if not 1 <= args.episodes <= 10_000:
        fail(f"--episodes {args.episodes} is out of range: allowed an integer in [1, 10000]")
    if args.drops is not None:
        return _main_drops(args)
    try:
        load_params(args.run_dir)  # every run file is checked before the rollout compiles
        epsilon = args.epsilon
        if args.epsilon_at_episode is not None:
            if args.epsilon_at_episode < 0:
                raise ValueError(f"--epsilon-at-episode {args.epsilon_at_episode}: allowed >= 0")
            config, _ = driver.load_run(args.run_dir)
            step = args.epsilon_at_episode * config.steps_per_episode
            epsilon = float(dqn_epsilon(config, jnp.asarray(step, jnp.float32)))
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon={epsilon} is out of range: allowed [0, 1]")
    except ValueError as err:
        fail(str(err))
    with file_errors_as_one_line():
        result = evaluate(args.run_dir, args.episodes, epsilon)
    print(json.dumps(result))
    return result


def _main_drops(args) -> dict:
    from train.drop_eval import MAX_DROPS, evaluate_on_drops

    if not 1 <= args.drops <= MAX_DROPS:
        fail(f"--drops {args.drops} is out of range: allowed an integer in [1, {MAX_DROPS}]")
    if not 0 <= args.drops_seed <= 2**32 - 1:
        fail(f"--drops-seed {args.drops_seed} is out of range: allowed [0, {2**32 - 1}]")
    try:
        load_params(args.run_dir)
    except ValueError as err:
        fail(str(err))
    with file_errors_as_one_line():
        result = evaluate_on_drops(args.run_dir, args.drops, args.drops_seed)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
