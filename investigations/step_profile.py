"""Where a paper training step's time goes: the steady-state step built up stage by stage.

Each stage adds one part of :func:`train.algos.dqn.make_chunk`'s step, with the library's own
functions and the lazy optimiser's steady phase (where a 50 000-episode run spends more
than 99.98 % of its steps), to the stages before it, and is timed as one ``jit(lax.scan)``
of ``--steps`` steps for one seed, vmapped over the two drones as the trainer does:

1. ``env``: key split, uniformly random actions, :func:`jaxuav.step` (eq. 4);
2. ``act``: the acting row read through the lazy Adam, Q at it, ε-greedy;
3. ``add``: the transition into each agent's replay memory;
4. ``sample``: a minibatch of 10 per agent;
5. ``read``: the batch rows read through the lazy Adam (catch-up of skipped steps);
6. ``grad``: target forward, online forward and backward (the TD loss's gradient);
7. ``apply``: the lazy Adam update of the batch rows and optax's Adam on the head;
8. ``sync``: the target copy every 60 episodes (a ``lax.cond`` per episode);
9. ``metrics``: the per-step sums the trainer records.

What a stage leaves unused is summed into one scalar so that XLA cannot drop it (one
small op per step, included in the stage's cost). The anchor (``bench/anchor_dqn.py``) and
the trainer's own chunk (``bench/train_throughput.py --child ours``) are timed in their
own processes in the same run. µs per step are best-of-``--repeats``.

    PJRT_NPROC=1 python investigations/step_profile.py --steps 2000 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

STAGES = ("env", "act", "add", "sample", "read", "grad", "apply", "sync", "metrics")
ROOT = Path(__file__).resolve().parents[1]


def make_stage_run(stage: str, steps: int):
    """``(carry, run(carry, episode) -> carry)`` of the step up to ``stage``, one seed."""
    import jax
    import jax.numpy as jnp

    from train.algos import replay
    from train.algos.dqn import (
        continue_at,
        epsilon,
        epsilon_greedy,
        make_chunk,
        make_env,
        make_network,
        make_optimizer,
        seed_keys,
        td_loss_of_q,
    )
    from train.algos.network import q_from_input_rows
    from train.config import preset
    from train.optim.schedule import learn_count

    level = STAGES.index(stage)
    cfg = preset("paper", num_episodes=1, chunk_episodes=1, env_overrides={"episode_length": steps})
    env, env_params = make_env(cfg, training=True)
    network = make_network(cfg, env)
    opt = make_optimizer(cfg, env)
    init, run_chunk = make_chunk(cfg)
    carry, _ = jax.jit(run_chunk, static_argnums=1)(init(seed_keys(0, 1)[0]), 1)  # rows current
    first = -(-(20_000 + cfg.batch_size - 1) // steps)  # past the bias-corrected phases
    carry = continue_at(cfg, carry, first)
    num_agents, batch_size, phase = env.num_agents, cfg.batch_size, "steady"
    read = jax.vmap(lambda p, s, rows, c: opt.read(p, s, rows, c, phase), (0, 0, 0, None))

    def step(loop, step_number):
        carry, sink, sums = loop
        key, k_explore, k_random, k_env, k_sample = jax.random.split(
            jax.random.wrap_key_data(carry.key), 5
        )
        count = learn_count(step_number, batch_size)
        if level >= 1:
            rows = read(carry.params, carry.opt_state, carry.obs[:, None], count).kernel
            q = jax.vmap(q_from_input_rows)(carry.params, rows)[:, 0]
            action = epsilon_greedy(k_explore, k_random, q, epsilon(cfg, carry.global_step))
        else:
            action = jax.random.randint(k_random, (num_agents,), 0, env.num_actions)
        obs, env_state, reward, terminated, _, info = env.step(
            k_env, carry.env_state, action, env_params
        )
        params, opt_state, memory = carry.params, carry.opt_state, carry.memory
        transition = replay.Transition(
            obs=carry.obs,
            action=action,
            reward=reward.astype(jnp.float32),
            next_obs=info["final_observation"],
            terminated=jnp.broadcast_to(terminated, (num_agents,)),
        )
        unused = [reward]
        if level >= 2:
            memory = replay.add(memory, transition, step_number % cfg.buffer_size)  # as trained
        if level >= 3:
            batch = replay.sample(memory, k_sample, batch_size)
            unused = [batch.reward, batch.next_obs]
        if level >= 4:
            current = read(params, opt_state, batch.obs, count)
            unused.append(current.kernel[..., 0] + current.mu[..., 0] + current.nu[..., 0])
        if level >= 5:
            q_next = jax.vmap(network.apply)(carry.target_params, batch.next_obs)

            def loss_of_rows(rows, params, q_next, batch):
                q = q_from_input_rows(params, rows)
                return td_loss_of_q(q, q_next, batch, cfg.discount)

            grad = jax.value_and_grad(loss_of_rows, argnums=(0, 1))
            loss, (row_grads, head_grads) = jax.vmap(grad)(current.kernel, params, q_next, batch)
            unused = [loss, row_grads[..., 0], head_grads["params"]["output"]["kernel"][:, 0]]
        if level >= 6:
            apply = jax.vmap(
                lambda p, s, r, cur, g, h: opt.apply(p, s, r, cur, g, h, True, count, phase),
                (0, 0, 0, 0, 0, 0),
            )
            params, opt_state = apply(params, opt_state, batch.obs, current, row_grads, head_grads)
            unused = [loss]
        if level >= 8:
            record = {"episode_reward": reward, "loss": loss, "learned": jnp.float32(1.0)}
            record.update(team_reward=info["team_reward"], stream_reward=info["stream_reward"])
            sums = {k: sums[k] + v for k, v in record.items()} | {"xy": info["uav_xy_m"]}
            unused = []
        sink = sink + sum(jnp.sum(jnp.ravel(x)[:1]).astype(jnp.float32) for x in unused)
        carry = carry.replace(
            params=params,
            opt_state=opt_state,
            memory=memory,
            env_state=env_state,
            obs=obs,
            key=jax.random.key_data(key),
            global_step=carry.global_step + 1,
        )
        return (carry, sink, sums), None

    def run(carry, episode):
        numbers = episode * steps + jnp.arange(steps, dtype=jnp.int32)
        zeros = {"episode_reward": jnp.zeros(num_agents), "loss": jnp.zeros(num_agents)}
        zeros |= {"learned": jnp.float32(0.0), "team_reward": jnp.float32(0.0)}
        zeros |= {"stream_reward": jnp.zeros(carry.env_state.power_level.shape)}
        zeros |= {"xy": jnp.zeros((num_agents, 2))}
        (carry, sink, sums), _ = jax.lax.scan(step, (carry, jnp.float32(0.0), zeros), numbers)
        if level >= 7:

            def synced():
                params, state = jax.vmap(lambda p, s: opt.materialize(p, s, count, phase))(
                    carry.params, carry.opt_state
                )
                return carry.replace(params=params, opt_state=state, target_params=params)

            count = learn_count((episode + 1) * steps, batch_size)
            carry = jax.lax.cond((episode + 1) % 60 == 0, synced, lambda: carry)
        return carry, sink, sums

    return carry, first, jax.jit(run, donate_argnums=0)


def time_stage(stage: str, steps: int, repeats: int) -> float:
    import jax
    import jax.numpy as jnp

    carry, first, run = make_stage_run(stage, steps)
    carry = jax.tree.map(jnp.copy, carry)
    carry, *_ = jax.block_until_ready(run(carry, jnp.int32(first)))  # compile, warm up
    best = float("inf")
    for i in range(repeats):
        start = time.perf_counter()
        carry, *_ = jax.block_until_ready(run(carry, jnp.int32(first + 1 + i)))
        best = min(best, time.perf_counter() - start)
    return best / steps * 1e6


def child_json(args: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=f"{ROOT}:{ROOT / 'bench'}")
    out = subprocess.run(
        [sys.executable, *args], env=env, capture_output=True, text=True, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    steps, repeats = str(args.steps), str(args.repeats)
    anchor = child_json(["bench/anchor_dqn.py", "--steps", steps, "--repeats", repeats])
    ours = child_json(
        ["bench/train_throughput.py", "--child", "ours", "--seeds", "1"]
        + ["--episode-length", steps, "--repeats", repeats]
    )
    rows, before = [], 0.0
    for stage in STAGES:
        total = time_stage(stage, args.steps, args.repeats)
        rows.append({"stage": stage, "us_per_step": total, "adds_us": total - before})
        before = total
    import jax

    report = {
        "benchmark": "step_profile",
        "config": "paper preset, 1 seed, steady phase of the lazy Adam",
        "steps": args.steps,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
        "anchor_us_per_step": anchor["us_per_step_per_seed"],
        "ours_us_per_step": ours["us_per_step_per_seed"],
        "ours_over_anchor_steps_per_s": anchor["us_per_step_per_seed"]
        / ours["us_per_step_per_seed"],
        "stages": rows,
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
