"""``python -m jaxuav``: a random-policy rollout of the paper's 2x2x2 network, as a smoke run."""

import argparse
import json
import sys
from typing import NoReturn

import jax
import jax.numpy as jnp

import jaxuav


def _fail(message: str) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for flag, value, high in (("--envs", args.envs, 2**16), ("--steps", args.steps, 2**31 - 1)):
        if not 1 <= value <= high:
            _fail(f"{flag} {value} is out of range: allowed an integer in [1, {high}]")
    if not 0 <= args.seed < 2**32:
        _fail(f"--seed {args.seed} is out of range: allowed an integer in [0, 2**32 - 1]")
    cfg = jaxuav.EnvConfig()
    key_users, key_run = jax.random.split(jax.random.key(args.seed))
    params = jaxuav.default_params(cfg, key_users)

    @jax.jit
    def run(key):
        keys = jax.random.split(key, args.envs)
        _, state = jax.vmap(lambda k: jaxuav.reset(k, params, cfg))(keys)

        def body(state, key_t):
            key_a, key_s = jax.random.split(key_t)
            action = jax.vmap(jaxuav.action_space(cfg).sample)(jax.random.split(key_a, args.envs))
            step = jax.vmap(lambda k, s, a: jaxuav.step(k, s, a, params, cfg))
            _, state, reward, *_ = step(jax.random.split(key_s, args.envs), state, action)
            return state, jnp.mean(reward[:, 0])

        return jax.lax.scan(body, state, jax.random.split(key_run, args.steps))[1]

    rewards = run(key_run)
    report = {
        "policy": "uniform random",
        "users_xy_m": params.user_xy_m.tolist(),
        "envs": args.envs,
        "steps": args.steps,
        "mean_team_reward_per_step": float(jnp.mean(rewards)),
    }
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
