"""Cost against problem size: environment steps/s, training steps/s, reference-value times.

For each size (drones × users × pilots, n = 5 power levels unless the size is the
paper's 2 × 2 × 2 with n = 3), in its own subprocess:

* env steps/s: one environment, random actions, ``jit(scan(step))``;
* training steps/s of the default optimiser (the exact lazy Adam), 1 and 8 seeds, timed
  in the steady state (``bench/chunk_timing.py``), or the memory guard's refusal;
* seconds for each reference value: relaxed optimum (DP over user subsets), exact
  lattice optimum (where enumerable), best response.

    python bench/scale.py --episode-length 200 --repeats 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

SIZES = ((2, 2, 2, 3), (2, 4, 4, 5), (2, 8, 6, 5), (4, 8, 6, 5))


def measure(size, seeds_list, episode_length, repeats) -> dict:
    import jax
    import jax.numpy as jnp
    from chunk_timing import chunk_times

    import jaxuav
    from train.algos.dqn import make_env
    from train.config import preset
    from train.references import reference_values
    from train.run import driver

    uavs, users, pilots, levels = size
    cfg = preset(
        "quick",
        num_episodes=1,
        chunk_episodes=1,
        env_overrides=dict(
            num_uavs=uavs,
            num_users=users,
            num_pilots=pilots,
            num_power_levels=levels,
            episode_length=episode_length,
        ),
    )
    row = {"size": f"{uavs}x{users}x{pilots}, n={levels}", "states": cfg.env.num_states}
    env, params = make_env(cfg)

    def rollout(key):
        obs, state = env.reset(key, params)

        def body(state, key):
            k_a, k_s = jax.random.split(key)
            action = jax.random.randint(k_a, (uavs,), 0, env.num_actions, jnp.int32)
            _, state, reward, *_ = env.step(k_s, state, action, params)
            return state, reward.sum()

        return jax.lax.scan(body, state, jax.random.split(key, 20_000))[1].sum()

    run = jax.jit(rollout)
    run(jax.random.key(0)).block_until_ready()
    start = time.perf_counter()
    run(jax.random.key(1)).block_until_ready()
    row["env_steps_per_s"] = 20_000 / (time.perf_counter() - start)
    for seeds in seeds_list:
        try:
            driver.check_memory(cfg, seeds)
            times = chunk_times(cfg, seeds, repeats)
            row[f"train_steps_per_s_{seeds}_seeds"] = seeds * episode_length / min(times)
        except ValueError as err:
            row[f"train_steps_per_s_{seeds}_seeds"] = f"refused: {err}"
    timings = {}

    def log(message):
        name = message.split(": ", 1)[1]
        if name.endswith(" …"):
            timings[name[:-2]] = time.perf_counter()
        else:
            key = name.split(" done in ")[0]
            timings[key] = time.perf_counter() - timings[key]

    ref = reference_values(
        params, cfg.env, jax.random.key(0), heuristics=("best_response",), log=log
    )
    row["reference_seconds"] = timings
    row["relaxed_per_step"] = ref["relaxed_interference_free_per_step"]
    row["exact_per_step"] = ref["exact_lattice_per_step"]
    row["best_response_per_step"] = ref["best_response_per_step"]
    del jaxuav
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episode-length", type=int, default=200)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8])
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        size = tuple(int(x) for x in args.child.split(","))
        print(json.dumps(measure(size, args.seeds, args.episode_length, args.repeats)))
        return
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=f"{root}{os.pathsep}{root / 'bench'}")
    rows = []
    for size in SIZES:
        cmd = [sys.executable, __file__, "--child", ",".join(map(str, size))]
        cmd += ["--episode-length", str(args.episode_length), "--repeats", str(args.repeats)]
        cmd += ["--seeds", *map(str, args.seeds)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), file=sys.stderr)
    print(json.dumps({"benchmark": "scale", "results": rows}, indent=2))


if __name__ == "__main__":
    main()
