"""What a decision costs: a trained policy's step against the searches that solve a drop.

    PJRT_NPROC=1 python bench/decision_cost.py runs/<any-drop run> --drops 8 \\
        --out results/bench/decision_cost.json

A policy trained over drops serves a new drop with one forward pass of each drone's
Q-network per step (plus the environment's step); a search solves each drop from scratch.
Measured on one XLA thread, in one process, on the run's configuration:

* ``policy_step_us``: one jitted greedy step (every drone's forward pass and argmax, and
  the environment's step), one seed, median over repeats;
* ``policy_episode_s``: a whole greedy episode (``episode_length`` steps) on one drop;
* ``best_response_s_per_drop``: :func:`jaxuav.optimum.best_response` on each drop
  (its default starts and rounds), compile excluded (the first drop is run twice);
* ``exact_lattice_s_per_drop``: :func:`jaxuav.optimum.exact_lattice_optima` on the drops
  in one vmapped call, per drop, where the lattice can be enumerated.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jaxuav  # noqa: E402
from jaxuav import optimum  # noqa: E402
from jaxuav.drops import sample_drops  # noqa: E402
from train.algos.dqn import epsilon_greedy, make_env, make_network  # noqa: E402
from train.evaluate import load_params, rollout  # noqa: E402
from train.references import EXACT_LIMIT  # noqa: E402
from train.run import io  # noqa: E402


def _timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return times


def measure(run_dir: Path, num_drops: int, drops_seed: int, repeats: int) -> dict:
    config, _, params = load_params(run_dir)
    env_cfg = dataclasses.replace(config.env, users="fixed")
    env = jaxuav.UAVEnv(env_cfg)
    _, env_params = make_env(config)
    seed_params = jax.tree.map(lambda x: x[0], params)
    drops = np.asarray(sample_drops(jax.random.key(drops_seed), env_cfg, num_drops))
    first = env_params.replace(user_xy_m=drops[0])
    network = make_network(config, env)
    key = jax.random.key(0)

    @jax.jit
    def policy_step(obs, state):
        q = jax.vmap(network.apply)(seed_params, obs)
        action = epsilon_greedy(key, key, q, 0.0)
        return env.step(key, state, action, first)[:2]

    obs, state = env.reset(key, first)
    jax.block_until_ready(policy_step(obs, state))
    step_s = _timed(lambda: policy_step(obs, state), repeats)
    episode = jax.jit(lambda p: rollout(config, env, p, seed_params, key)[0])
    jax.block_until_ready(episode(first))
    episode_s = _timed(lambda: episode(first), max(3, repeats // 100))
    optimum.best_response(first, env_cfg, jax.random.key(0))  # compiles its evaluator
    best_response_s = []
    for users in drops:
        drop_params = env_params.replace(user_xy_m=users)
        best_response_s += _timed(
            lambda p=drop_params: optimum.best_response(p, env_cfg, jax.random.key(0))[
                "team_reward"
            ],
            1,
        )
    out = {
        "run_dir": str(run_dir),
        "config": env_cfg.__dict__,
        "num_drops": num_drops,
        "drops_seed": drops_seed,
        "policy_step_us": 1e6 * statistics.median(step_s),
        "policy_episode_s": statistics.median(episode_s),
        "best_response_s_per_drop": best_response_s,
        "best_response_s_median": statistics.median(best_response_s),
        "environment": io.environment_manifest(),
    }
    if optimum.lattice_candidates(env_cfg) <= EXACT_LIMIT:
        optimum.exact_lattice_optima(env_params, env_cfg, drops[:1])  # compile
        total = _timed(lambda: optimum.exact_lattice_optima(env_params, env_cfg, drops), 1)[0]
        out["exact_lattice_s_per_drop"] = total / num_drops
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--drops", type=int, default=8)
    p.add_argument("--drops-seed", type=int, default=2026)
    p.add_argument("--repeats", type=int, default=1000)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    result = measure(args.run_dir, args.drops, args.drops_seed, args.repeats)
    print(json.dumps({k: v for k, v in result.items() if k != "environment"}, default=str))
    if args.out is not None:
        io.atomic_write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
