"""The floor of each stage of the paper step: its arithmetic alone, written the shortest way.

``investigations/step_profile.py`` says what each stage of the trainer's steady step costs. This
script says what the same arithmetic costs when nothing else is there: each floor is one
``jit(lax.scan)`` of ``--steps`` steps, one seed, the two drones on a leading axis, with the
paper's shapes (one-hot table ``[2, 1936, 500]``, 12 actions, batch 10), written directly
in ``jax.numpy`` with a hand-written backward pass, no flax and no optax, and every
random draw precomputed (so the floors hold no random-number cost; ``keys`` measures that
alone). Each row includes the rows above it:

* ``scan``: the loop itself, one add per step;
* ``keys``: the trainer's key split and draws (5-way split, ε draw, random actions,
  batch indices);
* ``act``: the acting row's gather, ReLU, ``[2, 1, 500] × [2, 500, 12]``, argmax, ε-greedy;
* ``forward``: the batch's online and target row gathers and forwards, the TD error;
* ``grad``: the backward pass (the head's and the hidden layer's products, bias sums);
* ``rows_adam``: the duplicate-row sum, Adam on the 10 rows, their writes into the
  kernel and both moment tables and the step table (the lazy catch-up left out: the
  trainer's steady read of the rows costs about 1 µs, ``step_profile``);
* ``head_adam``: Adam on the head, its output kernel stored ``[actions, hidden]`` (the
  layout XLA's CPU loops run fastest; ``investigations/layout_cost.py``) and no copies;
* ``env``: :func:`jaxuav.step` (eq. 4) at the chosen actions, a ring write of the
  transition: the whole step but the catch-up, the metric sums and the target sync.

Every floor stores the output kernel ``[actions, hidden]``; ``grad_hidden_actions`` is the
``grad`` floor with it stored ``[hidden, actions]``, as flax and the trainer store it.

Timed beside them, in the same process: the anchor (``bench/anchor_dqn.py``), the
trainer's steady chunk (``ours`` of ``bench/train_throughput.py``) and the trainer's step
built up stage by stage (``investigations/step_profile.py``), so that each stage's cost and its
floor come from one run. µs per step are
best of ``--rounds``, in one process, every round timing each once (so the
process's speed, which varies from one process to the next here, is shared).

    PJRT_NPROC=1 python investigations/stage_floor.py --steps 2000 --rounds 5 \\
        --out results/bench/stage_floor.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from step_profile import STAGES, make_stage_run

from train.algos.threefry import unroll_on_cpu
from train.optim.lazy_adam import adam_step
from train.optim.rows import sum_duplicate_rows

unroll_on_cpu()  # the trainer's lowering of the random draws (train/algos/threefry.py)

FLOORS = ("scan", "keys", "act", "forward", "grad", "rows_adam", "head_adam", "env")
AGENTS, STATES, HIDDEN, ACTIONS, BATCH, MEMORY = 2, 1936, 500, 12, 10, 1000
LR, B1, B2, EPS, DISCOUNT = 1e-4, 0.9, 0.999, 1e-8, 0.9
SIZE = {"a": AGENTS, "k": ACTIONS, "h": HIDDEN}  # the output kernel's axes, by letter


def draws(steps: int, seed: int = 0) -> dict:
    """Every random number the floors use, drawn once: ``[steps, ...]`` arrays."""
    rng = np.random.default_rng(seed)
    a_b = (steps, AGENTS, BATCH)
    return {
        "obs": rng.integers(0, STATES, (steps, AGENTS), dtype=np.int32),
        "rows": rng.integers(0, STATES, a_b, dtype=np.int32),
        "next_rows": rng.integers(0, STATES, a_b, dtype=np.int32),
        "action": rng.integers(0, ACTIONS, a_b, dtype=np.int32),
        "reward": rng.standard_normal(a_b).astype(np.float32),
        "explore": rng.random((steps, AGENTS)) < 0.1,
        "random_action": rng.integers(0, ACTIONS, (steps, AGENTS), dtype=np.int32),
    }


def init_carry(key, kernel_axes: str = "akh"):

    k1, k2 = jax.random.split(key)
    kernel = 0.03 * jax.random.normal(k1, (AGENTS, STATES, HIDDEN))
    head = {  # the output kernel stored [actions, hidden]
        "out_kernel": 0.04 * jax.random.normal(k2, tuple(SIZE[a] for a in kernel_axes)),
        "out_bias": jnp.zeros((AGENTS, ACTIONS)),
        "in_bias": jnp.zeros((AGENTS, HIDDEN)),
    }
    zeros = jax.tree.map(jnp.zeros_like, head)
    return {
        "kernel": kernel,
        "mu": jnp.zeros_like(kernel),
        "nu": jnp.zeros_like(kernel),
        "last": jnp.zeros((AGENTS, STATES), jnp.int32),
        "head": head,
        "head_mu": zeros,
        "head_nu": zeros,
        "target_kernel": kernel,
        "target_head": head,
        "memory": jnp.zeros((AGENTS, MEMORY), jnp.int32),
        "key": jax.random.key_data(key),
        "sink": jnp.float32(0.0),
    }


def adam(param, grad, mu, nu, count):
    """The project's Adam arithmetic (:func:`train.optim.lazy_adam.adam_step`) at the floors' rates."""
    return adam_step(param, grad, mu, nu, count, LR, B1, B2, EPS)


def q_of(head, hidden, kernel_axes: str = "akh"):
    """``[A, R, H] -> [A, R, actions]``; the output kernel's axes are ``kernel_axes``."""

    q = jnp.einsum(f"arh,{kernel_axes}->ark", hidden, head["out_kernel"])
    return q + head["out_bias"][:, None]


def gather(table, index):
    """``table [A, S, H]`` at ``index [A, R]``: ``[A, R, H]``."""

    return jax.vmap(lambda t, i: t[i])(table, index)


def td_grads(c, x, kernel_axes: str = "akh"):
    """TD error's gradients with respect to the batch rows and the head, by hand."""

    head, rows, action = c["head"], x["rows"], x["action"]
    next_rows = gather(c["target_kernel"], x["next_rows"])
    next_hidden = jax.nn.relu(next_rows + c["target_head"]["in_bias"][:, None])
    q_next = jnp.max(q_of(c["target_head"], next_hidden, kernel_axes), axis=-1)
    current = gather(c["kernel"], rows)
    hidden = jax.nn.relu(current + head["in_bias"][:, None])
    q = q_of(head, hidden, kernel_axes)
    q_taken = jnp.take_along_axis(q, action[..., None], axis=-1)[..., 0]
    error = q_taken - (x["reward"] + DISCOUNT * q_next)  # [A, B]
    d_q = jax.nn.one_hot(action, ACTIONS) * (2.0 / BATCH) * error[..., None]  # [A, B, K]
    d_hidden = jnp.einsum(f"abk,{kernel_axes}->abh", d_q, head["out_kernel"]) * (hidden > 0)
    grads = {
        "out_kernel": jnp.einsum(f"abk,abh->{kernel_axes}", d_q, hidden),
        "out_bias": jnp.sum(d_q, axis=1),
        "in_bias": jnp.sum(d_hidden, axis=1),
    }
    return jnp.mean(error**2), current, d_hidden, grads


def rows_adam(c, rows, current, d_rows, count):
    """Duplicate rows summed, Adam on the rows, the three tables and the step table written."""

    summed = jax.vmap(sum_duplicate_rows)(rows, d_rows)
    mu, nu = gather(c["mu"], rows), gather(c["nu"], rows)
    new = adam(current, summed, mu, nu, count)

    def write(table, index, values):
        return jax.vmap(lambda t, i, v: t.at[i].set(v))(table, index, values)

    out = dict(c)
    for name, value in zip(("kernel", "mu", "nu"), new, strict=True):
        out[name] = write(c[name], rows, value)
    out["last"] = write(c["last"], rows, jnp.full(rows.shape, count, jnp.int32))
    return out


def head_adam(c, grads, count):
    """Adam on each leaf of the head, in its stored layout."""
    new = {k: adam(c["head"][k], grads[k], c["head_mu"][k], c["head_nu"][k], count) for k in grads}
    head, mu, nu = ({k: v[i] for k, v in new.items()} for i in range(3))
    return c | {"head": head, "head_mu": mu, "head_nu": nu}


def make_floor(floor: str, steps: int, kernel_axes: str = "akh"):
    """``run(carry, first) -> carry`` for the step up to ``floor``, jitted, donating."""

    level = FLOORS.index(floor)
    env = env_params = env_state = None
    if level >= 7:
        from train.algos.dqn import make_env
        from train.config import preset

        cfg = preset("paper", env_overrides={"episode_length": steps})
        env, env_params = make_env(cfg, training=True)
        _, env_state = env.reset(jax.random.key(0), env_params)
    x_all = jax.tree.map(jnp.asarray, draws(steps))

    def step(loop, x):
        c, env_state = loop
        count = x["count"].astype(jnp.float32)
        sink = c["sink"] + x["reward"][0, 0]
        if level >= 1:
            k = jax.random.split(jax.random.wrap_key_data(c["key"]), 5)
            explore = jax.random.uniform(k[1], (AGENTS,)) < 0.1
            random_action = jax.random.randint(k[2], (AGENTS,), 0, ACTIONS)
            batch_index = jax.random.randint(k[4], (AGENTS, BATCH), 0, MEMORY)
            c = c | {"key": jax.random.key_data(k[0])}
            sink = sink + explore[0] + random_action[0] + batch_index[0, 0]
        if level >= 2:
            row = gather(c["kernel"], x["obs"][:, None])
            hidden = jax.nn.relu(row + c["head"]["in_bias"][:, None])
            q = q_of(c["head"], hidden, kernel_axes)[:, 0]
            action = jnp.where(x["explore"], x["random_action"], jnp.argmax(q, axis=-1))
            # In the trainer the batch depends on the action (through the memory). Without
            # such a dependency XLA copies the kernel rather than write it in place after
            # the acting read (an optimization barrier does not help), so the batch rows
            # are shifted by the actions: two small integer ops.
            x = x | {"rows": (x["rows"] + action[:, None]) % STATES}
            sink = sink + action[0]
        if level >= 3:  # at the forward floor XLA drops the unused backward pass
            loss, current, d_rows, head_grads = td_grads(c, x, kernel_axes)
        if level == 3:
            sink = sink + loss
        if level == 4:
            sink = sink + loss + jnp.sum(d_rows) + sum(map(jnp.sum, head_grads.values()))
        if level >= 5:
            c = rows_adam(c, x["rows"], current, d_rows, count)
            if level < 6:
                sink = sink + loss + sum(map(jnp.sum, head_grads.values()))
        if level >= 6:
            c = head_adam(c, head_grads, count)
            sink = sink + loss
        if level >= 7:
            key_env = jax.random.fold_in(jax.random.wrap_key_data(c["key"]), 1)
            obs, env_state, reward, *_ = env.step(key_env, env_state, action, env_params)
            slot = x["count"] % MEMORY
            c = c | {"memory": c["memory"].at[:, slot].set(obs)}
            sink = sink + reward[0]
        return (c | {"sink": sink}, env_state), None

    def run(carry, first):
        counts = {"count": first + jnp.arange(steps, dtype=jnp.int32)}
        (carry, _), _ = jax.lax.scan(step, (carry, env_state), x_all | counts)
        return carry

    return jax.jit(run, donate_argnums=0)


def prepare_floor(floor: str, steps: int, kernel_axes: str = "akh"):
    """``play()``: ``steps`` more steps of the floor up to ``floor``, compiled and warm."""
    run = make_floor(floor, steps, kernel_axes)
    carry = jax.tree.map(jnp.copy, init_carry(jax.random.key(0), kernel_axes))
    state = {"carry": carry, "first": 20_000}

    def play():
        state["carry"] = jax.block_until_ready(run(state["carry"], jnp.int32(state["first"])))
        state["first"] += steps

    play()  # compile, warm up
    return play


def prepare_stage(stage: str, steps: int):
    """``play()`` of ``investigations/step_profile.py``'s trainer step built up to ``stage``."""
    carry, first, run = make_stage_run(stage, steps)
    state = {"carry": jax.tree.map(jnp.copy, carry), "episode": first}

    def play():
        out = run(state["carry"], jnp.int32(state["episode"]))
        state["carry"] = jax.block_until_ready(out)[0]
        state["episode"] += 1

    play()  # compile, warm up
    return play


def interleaved(players: dict, rounds: int, steps: int) -> dict:
    """µs per step of each player, every round playing each once: ``{name: [per round]}``."""
    times = {name: [] for name in players}
    for _ in range(rounds):
        for name, play in players.items():
            start = time.perf_counter()
            play()
            times[name].append((time.perf_counter() - start) / steps * 1e6)
    return times


def main(argv=None) -> dict:
    from train_throughput import prepare_variant

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    command = sys.argv[1:] if argv is None else argv
    players = {name: prepare_variant(name, 1, args.steps)[0] for name in ("anchor", "ours")}
    players |= {f"stage_{stage}": prepare_stage(stage, args.steps) for stage in STAGES}
    players |= {floor: prepare_floor(floor, args.steps) for floor in FLOORS}
    # The same forward and backward with the output kernel stored as the trainer (and
    # flax) stores it, [hidden, actions]: what the layout costs.
    players["grad_hidden_actions"] = prepare_floor("grad", args.steps, "ahk")
    times = interleaved(players, args.rounds, args.steps)
    best = {name: min(values) for name, values in times.items()}
    report_rows = {}
    for kind, names in (("stages", [f"stage_{s}" for s in STAGES]), ("floors", FLOORS)):
        rows, before = [], 0.0
        for name in names:
            rows.append({"name": name, "us_per_step": best[name], "adds_us": best[name] - before})
            before = best[name]
        report_rows[kind] = rows
    report = {
        "benchmark": "stage_floor",
        "command": " ".join(["PJRT_NPROC=1 python investigations/stage_floor.py", *command]),
        "config": "paper shapes, 1 seed, 2 drones, hand-written arithmetic, no catch-up",
        "steps": args.steps,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
        "anchor_us_per_step": best["anchor"],
        "ours_us_per_step": best["ours"],
        "floor_over_anchor_steps_per_s": best["anchor"] / best["env"],
        "ours_over_anchor_steps_per_s": best["anchor"] / best["ours"],
        **report_rows,
        "us_per_step_each_round": times,
    }
    print(json.dumps(report, indent=2))
    if args.out:
        from train.run.io import atomic_write_json

        atomic_write_json(args.out, report)
    return report


if __name__ == "__main__":
    main()
