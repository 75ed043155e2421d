"""Environment + training steps per second of the DQN, against a PureJaxRL-style reference.

Each variant runs in its own subprocess (so that peak memory is its own) and
prints JSON; the parent prints one JSON report with the ratios to the
reference measured in the same run:

* ``anchor``: a minimal single-agent DQN with the paper's network on gymnax CartPole
  (``bench/anchor_dqn.py``, extra ``[bench]``): what one scan-compiled DQN step costs
  on this machine; ``ratio_vs_anchor`` is each variant's steps/s over the anchor's;
* ``reference``: the same algorithm written the straightforward way: a dense
  ``one_hot(state) @ W1`` input layer and ``optax.adam``;
* ``ours``: the default optimiser ``"adam"``, the paper's Adam computed lazily and
  exactly on the one-hot layer (:mod:`train.optim.lazy_adam`);
* ``ours_tree_head``: ``ours`` with the head's Adam on optax's tree of leaves (the
  layout before the head was raveled, :mod:`train.optim.lazy_adam`), to measure that change
  in the same run;
* ``ours_dense``: ``"adam_dense"``, the row-gather input layer with ``optax.adam``;
* ``ours_sparse``: the opt-in ``sparse_adam`` (a different algorithm);
* ``adam_floor``: no environment and no network, only one fused dense Adam pass
  (read and write weights and both moments) over the same number of parameters
  (seeds x agents x (1936 x 500 + head)). Dense Adam touches every weight every
  step, so this is an upper bound on any dense-Adam variant's steps/s here.

    python bench/train_throughput.py                     # paper config, 1 and 8 seeds
    PJRT_NPROC=1 python bench/train_throughput.py        # one thread per process

Steps/s = seeds x environment steps / best wall time of one compiled chunk
(``--episode-length`` steps; per-step cost does not depend on it), timed in the steady
state: after a warm-up episode the Adam step count jumps past the lazy optimiser's
bias-corrected phases (``bench/chunk_timing.py``), where a 50 000-episode run spends
more than 99.98 % of its steps.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = (
    "anchor",
    "reference",
    "ours",
    "ours_tree_head",
    "ours_dense",
    "ours_sparse",
    "adam_floor",
)
OPTIMIZER = {
    "reference": "adam_dense",
    "ours": "adam",
    "ours_tree_head": "adam",
    "ours_dense": "adam_dense",
}


def prepare_variant(variant: str, seeds: int, episode_length: int):
    """``(play, compile_s)``: ``play()`` runs one steady-state episode of ``variant`` and blocks.

    ``variant`` is ``ours``, ``ours_sparse``, ``reference`` or the ``anchor`` (one call
    plays ``episode_length`` anchor steps).
    """
    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    from chunk_timing import steady_episode

    from train.algos.dqn import continue_at, make_chunk, seed_keys, steady_chunk
    from train.config import preset

    class DenseOneHotQNetwork(nn.Module):
        num_states: int
        num_actions: int
        hidden_size: int = 500

        @nn.compact
        def __call__(self, obs):
            x = jax.nn.one_hot(obs, self.num_states)
            x = nn.relu(nn.Dense(self.hidden_size)(x))
            return nn.Dense(self.num_actions)(x)

    if variant == "anchor":
        from anchor_dqn import make_anchor

        init, run = make_anchor(episode_length)
        state = {"carry": jax.jit(jax.vmap(init))(jax.random.split(jax.random.key(0), seeds))}
        run_seeds = jax.jit(jax.vmap(run, in_axes=(0, None)), donate_argnums=0)
        t0 = time.perf_counter()
        state["carry"] = jax.block_until_ready(run_seeds(state["carry"], jnp.int32(0)))
        compile_s, state["step"] = time.perf_counter() - t0, 1

        def play_anchor():
            first = jnp.int32(state["step"] * episode_length)
            state["carry"] = jax.block_until_ready(run_seeds(state["carry"], first))
            state["step"] += 1

        return play_anchor, compile_s
    if variant == "ours_tree_head":  # this process only: each variant runs in its own
        import train.optim.interface

        class TreeHeadLazyAdam(train.optim.interface.LazyAdam):
            ravel_head = False

        train.optim.interface.LazyAdam = TreeHeadLazyAdam
    cfg = preset(
        "paper",
        num_episodes=1,
        chunk_episodes=1,
        optimizer=OPTIMIZER.get(variant, "sparse_adam"),
        env_overrides={"episode_length": episode_length},
    )
    network = None
    if variant == "reference":
        network = DenseOneHotQNetwork(cfg.env.num_states, cfg.env.num_actions, cfg.hidden_size)
    init, run = make_chunk(cfg, network=network)
    init_seeds = jax.jit(jax.vmap(init))
    first = steady_episode(cfg)
    steady = bool(steady_chunk(cfg, first))

    def chunk(steady):
        one = lambda c, first: run(c, 1, first, steady)  # noqa: E731
        return jax.jit(jax.vmap(one, in_axes=(0, None)), donate_argnums=0)

    carry = jax.tree.map(jnp.copy, init_seeds(seed_keys(0, seeds)))  # distinct, donatable
    carry, _ = chunk(False)(carry, jnp.int32(0))  # fills the memory past one batch
    carry = jax.tree.map(jnp.copy, continue_at(cfg, carry, first))
    t0 = time.perf_counter()
    compiled = chunk(steady).lower(carry, jnp.int32(first)).compile()
    compile_s = time.perf_counter() - t0
    state = {"carry": carry, "episode": first}

    def play():
        state["carry"], metrics = compiled(state["carry"], jnp.int32(state["episode"]))
        jax.block_until_ready(metrics)
        state["episode"] += 1

    play()  # warm-up
    play.compiled = compiled  # investigations/op_profile.py reads its HLO
    return play, compile_s


def run_variant(variant: str, seeds: int, episode_length: int, repeats: int) -> dict:
    if variant == "adam_floor":
        return adam_floor(seeds, episode_length, repeats)
    if variant == "anchor":
        from anchor_dqn import time_anchor

        return time_anchor(episode_length, repeats, seeds)
    play, compile_s = prepare_variant(variant, seeds, episode_length)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        play()
        best = min(best, time.perf_counter() - t0)
    return {
        "variant": variant,
        "seeds": seeds,
        "steps_per_s": seeds * episode_length / best,
        "us_per_step_per_seed": best / (seeds * episode_length) * 1e6,
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def adam_floor(seeds: int, num_steps: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from train.config import DQNConfig

    cfg = DQNConfig()
    per_agent = cfg.env.num_states * cfg.hidden_size + cfg.hidden_size * (cfg.env.num_actions + 1)
    n = seeds * cfg.env.num_uavs * per_agent
    b1, b2, lr, eps = 0.9, 0.999, cfg.learning_rate, 1e-8

    @jax.jit
    def passes(p, m, v):
        def body(c, t):
            p, m, v = c
            m, v = b1 * m, b2 * v  # the gradient is zero on all but a few rows
            p = p - lr * (m / (1 - b1**t)) / (jnp.sqrt(v / (1 - b2**t)) + eps)
            return (p, m, v), None

        steps = jnp.arange(1, num_steps + 1, dtype=jnp.float32)
        return jax.lax.scan(body, (p, m, v), steps)[0]

    state = (jnp.ones(n), jnp.full(n, 1e-3), jnp.full(n, 1e-6))
    t0 = time.perf_counter()
    state = jax.block_until_ready(passes(*state))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(passes(*state))
        best = min(best, time.perf_counter() - t0)
    return {
        "variant": "adam_floor",
        "seeds": seeds,
        "steps_per_s": seeds * num_steps / best,
        "us_per_step_per_seed": best / (seeds * num_steps) * 1e6,
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "parameters": n,
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8])
    p.add_argument("--episode-length", type=int, default=200)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(run_variant(args.child, args.seeds[0], args.episode_length, args.repeats)))
        return {}
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    rows = []
    for seeds in args.seeds:
        for variant in args.variants:
            cmd = [sys.executable, __file__, "--child", variant, "--seeds", str(seeds)]
            cmd += ["--episode-length", str(args.episode_length), "--repeats", str(args.repeats)]
            out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    for row in rows:
        for name in ("reference", "anchor"):
            ref = [r for r in rows if r["seeds"] == row["seeds"] and r["variant"] == name]
            if ref:
                row[f"ratio_vs_{name}"] = row["steps_per_s"] / ref[0]["steps_per_s"]
    import jax

    report = {
        "benchmark": "train_throughput",
        "config": "paper preset (2 drones, 2 users, 2 pilots, M=100, n=3), Table II",
        "episode_length": args.episode_length,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
        "results": rows,
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
