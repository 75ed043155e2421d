"""A run's greedy policies on user drops drawn from a key of the caller's (held-out drops).

``python -m train.evaluate RUN --drops N --drops-seed S`` plays every seed's greedy
policy for one episode on each of ``N`` drops drawn from ``jax.random.key(S)``
(:func:`jaxuav.drops.sample_drops`, the config's ``drop`` mode), each drop held fixed for
its episode, from the configuration's own start points. Each drop gets its own reference:
the exact lattice optimum where it can be enumerated (:func:`jaxuav.optimum.
exact_lattice_optima`, vmapped over the drops), else best response (one search per drop).
The settled value is the team reward per step at the episode's last step.

A key is held out when no training run drew from it; on a small lattice a drawn drop can
still coincide with one a run trained on (two users on 121 points make 7 260 drops), which
``drop="uniform"`` rules out.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

import jaxuav
from jaxuav import optimum
from jaxuav.drops import sample_drops
from train.evaluate import EVALUATION_SEED, load_params, rollout
from train.learner import make_env
from train.references import EXACT_LIMIT

MAX_DROPS = 4096


def drop_references(env_cfg, env_params, drops: np.ndarray) -> tuple[str, np.ndarray]:
    """``(name, per-step value [D])`` of each drop's best known value."""
    if optimum.lattice_candidates(env_cfg) <= EXACT_LIMIT:
        exact = optimum.exact_lattice_optima(env_params, env_cfg, drops)
        return "exact_lattice", np.asarray(exact["team_reward"])
    values = [
        optimum.best_response(env_params.replace(user_xy_m=users), env_cfg, jax.random.key(0))[
            "team_reward"
        ]
        for users in np.asarray(drops)
    ]
    return "best_response", np.asarray(values)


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
        team = rollout(config, env, env_params.replace(user_xy_m=users), policy, key)[0]
        return team[-1]

    per_drop = jax.vmap(settled, in_axes=(None, None, 0))
    final = np.asarray(jax.jit(jax.vmap(per_drop, in_axes=(0, 0, None)))(params, keys, drops))
    reference, values = drop_references(env_cfg, env_params, drops)
    fraction = final / values[None, :]
    return {
        "run_dir": str(run_dir),
        "num_drops": num_drops,
        "drops_seed": drops_seed,
        "drop": env_cfg.drop,
        "reference": reference,
        "reference_per_step_per_drop": values.tolist(),
        "greedy_final_per_step_per_drop": final.tolist(),
        "greedy_final_fraction_per_drop": fraction.tolist(),
        "greedy_final_fraction_min_per_seed": fraction.min(axis=1).tolist(),
        "greedy_final_fraction_mean_per_seed": fraction.mean(axis=1).tolist(),
        "user_xy_m_per_drop": drops.tolist(),
    }
