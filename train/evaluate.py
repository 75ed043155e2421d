"""``python -m train.evaluate runs/<run>``: greedy rollouts of a run's saved policies.

Loads ``params.msgpack`` (or, for an unfinished run, the last checkpoint) and
plays ``--episodes`` episodes per seed with ε = 0, printing JSON with the mean
team reward per step per seed and the final drone positions and power levels.
``--drops N --drops-seed S`` plays each seed on ``N`` user drops drawn from ``S`` instead,
each against its own optimum (:func:`evaluate_on_drops`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

import jaxuav
from jaxuav import optimum
from jaxuav.drops import sample_drops
from train.algos.dqn import epsilon as dqn_epsilon
from train.algos.dqn import epsilon_greedy, make_env, make_network
from train.references import EXACT_LIMIT
from train.run import driver, io
from train.run.errors import fail, file_errors_as_one_line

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

    :class:`train.run.io.RunFileError` names the file that is missing or damaged.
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
        from train.references import benchmarks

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


# --------------------------------------------------------------- held-out user drops
# ``--drops N --drops-seed S``: every seed's greedy policy for one episode on each of N
# drops drawn from ``jax.random.key(S)`` (:func:`jaxuav.drops.sample_drops`, the config's
# ``drop`` mode), each drop held fixed for its episode, from the configuration's own start
# points, and each against its own reference: the exact lattice optimum where it can be
# enumerated (:func:`jaxuav.optimum.exact_lattice_optima`, vmapped over the drops), else
# best response (one search per drop). A key is held out when no training run drew from
# it; on a small lattice a drawn drop can still coincide with one a run trained on (two
# users on 121 points make 7 260 drops), which ``drop="uniform"`` rules out.

MAX_DROPS = 4096


def drop_references(env_cfg, env_params, drops: np.ndarray) -> tuple[str, np.ndarray, np.ndarray]:
    """``(name, per-step value [D], drone positions [D, A, 2] m)`` of each drop's best
    known value."""
    if optimum.lattice_candidates(env_cfg) <= EXACT_LIMIT:
        exact = optimum.exact_lattice_optima(env_params, env_cfg, drops)
        return "exact_lattice", np.asarray(exact["team_reward"]), np.asarray(exact["uav_xy_m"])
    found = [
        optimum.best_response(env_params.replace(user_xy_m=users), env_cfg, jax.random.key(0))
        for users in np.asarray(drops)
    ]
    values = np.asarray([f["team_reward"] for f in found])
    return "best_response", values, np.asarray([f["uav_xy_m"] for f in found])


def evaluate_on_drops(run_dir, num_drops: int, drops_seed: int) -> dict:
    """Every seed's settled greedy value on every drop, against each drop's reference."""
    config, manifest, params = load_params(run_dir)
    env_cfg = dataclasses.replace(config.env, users="fixed")  # one drop per episode, held
    env = jaxuav.UAVEnv(env_cfg)
    _, env_params = make_env(config)
    drops = np.asarray(sample_drops(jax.random.key(drops_seed), env_cfg, num_drops))
    num_seeds = manifest["num_seeds"]
    keys = jax.random.split(jax.random.key(EVALUATION_SEED), num_seeds)

    def settled(policy, key, users):
        team, xy, _ = rollout(config, env, env_params.replace(user_xy_m=users), policy, key)
        return team[-1], xy

    per_drop = jax.vmap(settled, in_axes=(None, None, 0))
    final, final_xy = jax.jit(jax.vmap(per_drop, in_axes=(0, 0, None)))(params, keys, drops)
    final, final_xy = np.asarray(final), np.asarray(final_xy)
    reference, values, reference_xy = drop_references(env_cfg, env_params, drops)
    fraction = final / values[None, :]
    return {
        "run_dir": str(run_dir),
        "num_drops": num_drops,
        "drops_seed": drops_seed,
        "drop": env_cfg.drop,
        "area_m": env_cfg.area_m,
        "reference": reference,
        "reference_per_step_per_drop": values.tolist(),
        "greedy_final_per_step_per_drop": final.tolist(),
        "greedy_final_fraction_per_drop": fraction.tolist(),
        "greedy_final_fraction_min_per_seed": fraction.min(axis=1).tolist(),
        "greedy_final_fraction_mean_per_seed": fraction.mean(axis=1).tolist(),
        "user_xy_m_per_drop": drops.tolist(),
        "greedy_final_uav_xy_m_per_drop": final_xy.tolist(),
        "reference_uav_xy_m_per_drop": reference_xy.tolist(),
    }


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
        help="play one greedy episode on each of this many user drops instead",
    )
    p.add_argument("--drops-seed", type=int, default=0, help="the key the drops are drawn from")
    p.add_argument("--out", type=Path, help="also write the JSON to this new file (atomically)")
    args = p.parse_args(argv)
    if not 1 <= args.episodes <= 10_000:
        fail(f"--episodes {args.episodes} is out of range: allowed an integer in [1, 10000]")
    if args.out is not None and (args.out.exists() or not args.out.parent.is_dir()):
        fail(f"--out {args.out}: allowed a new file in an existing directory")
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
    return _report(result, args.out)


def _report(result: dict, out: Path | None) -> dict:
    print(json.dumps(result))
    if out is not None:
        io.atomic_write_json(out, result)
    return result


def _main_drops(args) -> dict:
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
    return _report(result, args.out)


if __name__ == "__main__":
    main()
