"""Seconds per paper episode through the lazy optimiser's phases, alone and beside others.

    python investigations/early_phases.py [--episodes 14] [--processes 2] [--repeats 2]

Each process (one XLA thread, ``PJRT_NPROC=1``) builds one seed of the paper preset,
compiles a one-episode chunk ahead, waits at a barrier, then times episodes
``0 .. episodes - 1`` one call each: episode 0 holds the dense Adam steps (Adam steps
below ``dense_until``), episodes 1-8 the bias-corrected row-sparse steps, episode 9
the switch to the table, the rest the steady state. Per repeat, one process runs alone,
then ``--processes`` run at once. This is the part of the first chunk of
``investigations/cores_throughput.py``'s command that two workers run slower than one.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(barrier: Path, count: int, episodes: int) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from train.algos.dqn import make_chunk, seed_keys
    from train.config import preset

    config = preset("paper", num_episodes=max(episodes, 100), chunk_episodes=1)
    init, run = make_chunk(config)
    jitted_init = jax.jit(jax.vmap(lambda data: init(jax.random.wrap_key_data(data))))
    jitted_run = jax.jit(
        jax.vmap(lambda c, f: run(c, 1, f, episodes=(0, config.num_episodes)), (0, None)),
        donate_argnums=0,
    )
    carry = jax.tree.map(jnp.copy, jitted_init(jax.random.key_data(seed_keys(0, 1))))
    episode = jitted_run.lower(carry, np.int32(0)).compile()
    (barrier / f"ready-{os.getpid()}").touch()
    while len(list(barrier.glob("ready-*"))) < count:
        time.sleep(0.001)
    seconds = []
    for e in range(episodes):
        start = time.perf_counter()
        carry, metrics = episode(carry, np.int32(e))
        jax.block_until_ready(metrics)
        seconds.append(time.perf_counter() - start)
    print(json.dumps(seconds))


def together(count: int, episodes: int) -> list[list[float]]:
    """Each of ``count`` processes' episode times, the processes released together."""
    env = dict(os.environ, PJRT_NPROC="1", PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    with tempfile.TemporaryDirectory() as barrier:
        cmd = [sys.executable, __file__, "--child", barrier, "--count", str(count)]
        cmd += ["--episodes", str(episodes)]
        procs = [
            subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True, cwd=ROOT)
            for _ in range(count)
        ]
        outputs = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise SystemExit("a timing process failed")
    return [json.loads(out.strip().splitlines()[-1]) for out in outputs]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=14)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--count", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        child(args.child, args.count, args.episodes)
        return {}
    if args.episodes < 1 or args.processes < 2 or args.repeats < 1:
        raise SystemExit("--episodes >= 1, --processes >= 2 and --repeats >= 1 are allowed")
    alone, beside = [], []
    for _ in range(args.repeats):
        alone += together(1, args.episodes)
        beside += together(args.processes, args.episodes)

    def medians(runs):
        return [statistics.median(run[e] for run in runs) for e in range(args.episodes)]

    alone_median, beside_median = medians(alone), medians(beside)
    import jax

    report = {
        "benchmark": "early_phases",
        "config": "paper preset, 1 seed per process, PJRT_NPROC=1",
        "processes": args.processes,
        "repeats": args.repeats,
        "jax": jax.__version__,
        "episode_s_alone": alone,
        "episode_s_together": beside,
        "median_s_alone": alone_median,
        "median_s_together": beside_median,
        "slowdown_median": [b / a for a, b in zip(alone_median, beside_median, strict=True)],
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
