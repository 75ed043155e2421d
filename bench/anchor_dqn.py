"""The anchor: a minimal single-agent DQN with the paper's network, compiled into one scan.

The cost of one scan-compiled DQN step on a given machine, against which the paper
step is measured (``bench/train_throughput.py --variants anchor ours``,
``investigations/step_profile.py``). Everything the paper's learner has, once, and nothing else:

* gymnax CartPole-v1 (extra ``[bench]``), one environment, auto-reset by gymnax;
* Q-network ``4 -> 500 ReLU -> 2``, ``optax.adam(1e-4)``, γ = 0.99;
* a ring memory of 1000 transitions, a uniform batch of 10 with replacement;
* one update per environment step behind a ``lax.cond`` on the (unbatched) step
  counter, a hard target copy every 100 steps (another ``lax.cond``);
* ε-greedy with a fixed ε = 0.1 (the schedule costs one op and changes nothing here).

``make_anchor(num_steps)`` returns ``(init(key) -> carry, run(carry, first_step) -> carry)``
with ``run`` playing ``num_steps`` steps; ``python bench/anchor_dqn.py`` prints its steps/s.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

HIDDEN = 500
BATCH = 10
MEMORY = 1000
TARGET_EVERY = 100
DISCOUNT = 0.99
EPSILON = 0.1


class QNet(nn.Module):
    num_actions: int

    @nn.compact
    def __call__(self, obs):
        return nn.Dense(self.num_actions)(nn.relu(nn.Dense(HIDDEN)(obs)))


class AnchorCarry(NamedTuple):
    params: Any
    target: Any
    opt_state: Any
    memory: tuple  # (obs [N, 4], action [N], reward [N], next_obs [N, 4], done [N])
    env_state: Any
    obs: jax.Array
    key: jax.Array


def make_anchor(num_steps: int):
    """``(init, run)`` of the anchor DQN; ``run(carry, first_step)`` plays ``num_steps`` steps."""
    import gymnax

    env, env_params = gymnax.make("CartPole-v1")
    num_actions = env.action_space(env_params).n
    net = QNet(num_actions)
    adam = optax.adam(1e-4)

    def init(key):
        key_net, key_reset, key_run = jax.random.split(key, 3)
        obs, env_state = env.reset(key_reset, env_params)
        params = net.init(key_net, obs)
        memory = (
            jnp.zeros((MEMORY,) + obs.shape, obs.dtype),
            jnp.zeros((MEMORY,), jnp.int32),
            jnp.zeros((MEMORY,), jnp.float32),
            jnp.zeros((MEMORY,) + obs.shape, obs.dtype),
            jnp.zeros((MEMORY,), bool),
        )
        return AnchorCarry(params, params, adam.init(params), memory, env_state, obs, key_run)

    def loss_fn(params, target, batch):
        obs, action, reward, next_obs, done = batch
        q_next = jnp.max(net.apply(target, next_obs), axis=-1)
        y = reward + DISCOUNT * (1.0 - done) * jax.lax.stop_gradient(q_next)
        q = jnp.take_along_axis(net.apply(params, obs), action[:, None], axis=1)[:, 0]
        return jnp.mean((q - y) ** 2)

    def learn(carry, key, t):
        idx = jax.random.randint(key, (BATCH,), 0, jnp.minimum(t + 1, MEMORY))
        batch = jax.tree.map(lambda buf: buf[idx], carry.memory)
        grads = jax.grad(loss_fn)(carry.params, carry.target, batch)
        updates, opt_state = adam.update(grads, carry.opt_state, carry.params)
        return optax.apply_updates(carry.params, updates), opt_state

    def step(carry: AnchorCarry, t):
        key, key_eps, key_act, key_env, key_batch = jax.random.split(carry.key, 5)
        q = net.apply(carry.params, carry.obs)
        random_action = jax.random.randint(key_act, (), 0, num_actions)
        explore = jax.random.uniform(key_eps) < EPSILON
        action = jnp.where(explore, random_action, jnp.argmax(q))
        obs, env_state, reward, done, _, _ = env.step(key_env, carry.env_state, action, env_params)
        slot = t % MEMORY
        new = (carry.obs, action, reward.astype(jnp.float32), obs, done)
        memory = tuple(buf.at[slot].set(x) for buf, x in zip(carry.memory, new, strict=True))
        carry = carry._replace(memory=memory, env_state=env_state, obs=obs, key=key)
        params, opt_state = jax.lax.cond(
            t >= BATCH - 1,
            lambda c: learn(c, key_batch, t),
            lambda c: (c.params, c.opt_state),
            carry,
        )
        target = jax.lax.cond((t + 1) % TARGET_EVERY == 0, lambda: params, lambda: carry.target)
        return carry._replace(params=params, opt_state=opt_state, target=target), None

    def run(carry, first_step):
        steps = first_step + jnp.arange(num_steps, dtype=jnp.int32)
        return jax.lax.scan(step, carry, steps)[0]

    return init, run


def time_anchor(num_steps: int, repeats: int, num_seeds: int = 1) -> dict:
    """Best wall time of ``num_steps`` anchor steps (vmapped over ``num_seeds``), after warm-up."""
    init, run = make_anchor(num_steps)
    keys = jax.random.split(jax.random.key(0), num_seeds)
    carry = jax.jit(jax.vmap(init))(keys)
    run_seeds = jax.jit(jax.vmap(run, in_axes=(0, None)), donate_argnums=0)
    carry = jax.block_until_ready(run_seeds(carry, jnp.int32(0)))  # compile, fill the memory
    best = float("inf")
    for i in range(repeats):
        start = time.perf_counter()
        carry = jax.block_until_ready(run_seeds(carry, jnp.int32((i + 1) * num_steps)))
        best = min(best, time.perf_counter() - start)
    return {
        "variant": "anchor",
        "seeds": num_seeds,
        "steps_per_s": num_seeds * num_steps / best,
        "us_per_step_per_seed": best / (num_seeds * num_steps) * 1e6,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seeds", type=int, default=1)
    args = p.parse_args(argv)
    print(json.dumps(time_anchor(args.steps, args.repeats, args.seeds)))


if __name__ == "__main__":
    main()
