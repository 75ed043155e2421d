"""Environment-only throughput: random actions under ``jit(scan(vmap(step)))``.

Prints one JSON object: steps/s of the paper's 2 drones x 2 users x 2 pilots
configuration for 1, 64 and 4096 parallel environments, and, when gymnax is
installed (``pip install -e .[bench]``), gymnax's CartPole-v1 through the same
harness in the same process, with the ratio jaxuav / CartPole; and, when jaxmarl
is installed (``pip install -e .[jaxmarl]``), the same configuration through
:class:`jaxuav.wrappers.JaxMARLEnv` (dict actions, rewards and dones, JaxMARL's
auto-reset), with the ratio adapter / core. The harness keeps the rewards only, so
XLA drops the observations of every environment alike.

    python bench/env_throughput.py                 # XLA's default CPU thread pool
    PJRT_NPROC=1 python bench/env_throughput.py    # one thread per process

Steps/s counts environment transitions (parallel envs x scan length); each
number is the best of ``--repeats`` timed calls after one compiling call.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp

import jaxuav


def make_runner(reset, step, sample_action, num_envs: int, num_steps: int):
    """``run(key) -> checksum``: reset ``num_envs`` envs, then scan ``num_steps`` vmapped steps."""

    def run(key):
        key_reset, key_scan = jax.random.split(key)
        _, state = jax.vmap(reset)(jax.random.split(key_reset, num_envs))

        def body(carry, key_t):
            state, total = carry
            key_a, key_s = jax.random.split(key_t)
            actions = jax.vmap(sample_action)(jax.random.split(key_a, num_envs))
            _, state, reward, *_ = jax.vmap(step)(jax.random.split(key_s, num_envs), state, actions)
            return (state, total + jnp.sum(reward)), None

        (_, total), _ = jax.lax.scan(body, (state, 0.0), jax.random.split(key_scan, num_steps))
        return total

    return jax.jit(run)


def measure(run, num_envs: int, num_steps: int, repeats: int) -> dict:
    """Time one compiling call, then the best of ``repeats`` calls with fresh keys."""
    t0 = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    first_call_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(r + 1)))
        best = min(best, time.perf_counter() - t0)
    return {
        "num_envs": num_envs,
        "num_steps": num_steps,
        "steps_per_s": num_envs * num_steps / best,
        "best_s": best,
        "first_call_s": first_call_s,
    }


def jaxuav_runner(num_envs: int, num_steps: int):
    cfg = jaxuav.EnvConfig()
    params = jaxuav.default_params(cfg, jax.random.key(0))
    space = jaxuav.action_space(cfg)
    return make_runner(
        lambda k: jaxuav.reset(k, params, cfg),
        lambda k, s, a: jaxuav.step(k, s, a, params, cfg),
        space.sample,
        num_envs,
        num_steps,
    )


def jaxmarl_runner(num_envs: int, num_steps: int):
    from jaxuav.wrappers import JaxMARLEnv

    cfg = jaxuav.EnvConfig()
    env = JaxMARLEnv(cfg, jaxuav.default_params(cfg, jax.random.key(0)))
    joint = jaxuav.action_space(cfg)

    def sample_action(key):
        # The core's draw, handed out per agent: both runners spend the same on randomness,
        # so the ratio is the cost of the dict interface and of JaxMARL's auto-reset.
        action = joint.sample(key)
        return {agent: action[a] for a, agent in enumerate(env.agents)}

    def step(key, state, actions):
        obs, state, reward, dones, _ = env.step(key, state, actions)
        return obs, state, jnp.stack([reward[agent] for agent in env.agents]), dones

    return make_runner(env.reset, step, sample_action, num_envs, num_steps)


def cartpole_runner(num_envs: int, num_steps: int):
    import gymnax

    env, env_params = gymnax.make("CartPole-v1")
    return make_runner(
        lambda k: env.reset(k, env_params),
        lambda k, s, a: env.step(k, s, a, env_params),
        lambda k: env.action_space(env_params).sample(k),
        num_envs,
        num_steps,
    )


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64, 4096])
    parser.add_argument("--transitions", type=float, default=4e6, help="per measurement")
    parser.add_argument("--max-steps", type=int, default=20_000, help="scan length cap")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    try:
        import gymnax  # noqa: F401

        have_gymnax = True
    except ImportError:
        have_gymnax = False
    try:
        # jaxmarl prints a line about its submodules on import, past contextlib's
        # redirect: point the stdout file descriptor at stderr meanwhile (JSON only on stdout).
        sys.stdout.flush()
        saved = os.dup(1)
        os.dup2(2, 1)
        try:
            import jaxuav.wrappers.jaxmarl_env  # noqa: F401
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        have_jaxmarl = True
    except ImportError:
        have_jaxmarl = False

    results = []
    for num_envs in args.envs:
        num_steps = max(10, min(args.max_steps, int(args.transitions // num_envs)))
        runner = jaxuav_runner(num_envs, num_steps)
        row = {"jaxuav": measure(runner, num_envs, num_steps, args.repeats)}
        if have_jaxmarl:
            runner = jaxmarl_runner(num_envs, num_steps)
            row["jaxmarl_adapter"] = measure(runner, num_envs, num_steps, args.repeats)
            row["ratio_jaxmarl_adapter_over_jaxuav"] = (
                row["jaxmarl_adapter"]["steps_per_s"] / row["jaxuav"]["steps_per_s"]
            )
        if have_gymnax:
            runner = cartpole_runner(num_envs, num_steps)
            row["cartpole"] = measure(runner, num_envs, num_steps, args.repeats)
            row["ratio_jaxuav_over_cartpole"] = (
                row["jaxuav"]["steps_per_s"] / row["cartpole"]["steps_per_s"]
            )
        results.append(row)
    report = {
        "benchmark": "env_throughput",
        "config": "2 drones x 2 users x 2 pilots, n=3, random actions",
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "gymnax": have_gymnax,
        "jaxmarl": have_jaxmarl,
        "results": results,
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
