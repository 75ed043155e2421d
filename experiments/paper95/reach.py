"""What the paper's drones can reach by flying k lattice steps, under both β readings.

    python experiments/paper95/reach.py > results/paper95/reach.json

For Table II's drop (2 drones, 2 users, 2 pilots, n = 3, users_seed 0) and each
``beta_convention``: the relaxed optimum (the paper's 100 %), the exact lattice optimum, and
for k = 0, 1, …, the best team reward per step over every power matrix with the drones at
lattice points at most k steps in total (Manhattan, on the lattice) from their start
corners. k = 0 is power control alone; the first k whose value reaches 95 % of relaxed is
how far the drones must fly before the paper's target is reachable at all.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import optimum
from jaxuav.optimum.exact import team_reward_at
from train.algos.dqn import make_env
from train.config import preset


def best_per_position(params, cfg) -> tuple[np.ndarray, np.ndarray]:
    """``(cells [P, A, 2], best team reward over every level matrix [P])``, two drones."""
    side = cfg.lattice_side
    points = np.array(list(itertools.product(range(side), repeat=2)), np.int32)  # (ix, iy)
    cells = np.array(list(itertools.product(points, repeat=cfg.num_uavs)), np.int32)
    levels = np.array(
        list(itertools.product(range(cfg.num_power_levels + 1), repeat=cfg.num_streams)), np.int32
    ).reshape(-1, cfg.num_users, cfg.num_pilots)

    def best(cell):
        return jnp.max(jax.vmap(lambda lv: team_reward_at(cell, lv, params, cfg))(levels))

    values = jax.jit(lambda c: jax.lax.map(best, c, batch_size=256))(jnp.asarray(cells))
    return cells, np.asarray(values)


def reach(beta_convention: str, max_steps: int = 30) -> dict:
    config = preset("paper")
    config = dataclasses.replace(
        config, env=dataclasses.replace(config.env, beta_convention=beta_convention)
    )
    env, params = make_env(config)
    cfg = env.cfg
    relaxed = float(optimum.relaxed_optimum(params, cfg)["interference_free_per_step"])
    cells, values = best_per_position(params, cfg)
    start = np.asarray(params.uav_start_xy_m) / cfg.lattice_spacing_m  # [A, 2] lattice
    steps = np.abs(cells - start[None].astype(np.int32)).sum(axis=(1, 2))
    by_steps = [float(values[steps <= k].max()) for k in range(max_steps + 1)]
    reaching = [k for k, v in enumerate(by_steps) if v >= 0.95 * relaxed]
    return {
        "beta_convention": beta_convention,
        "relaxed_per_step": relaxed,
        "exact_per_step": float(values.max()),
        "best_within_k_steps_per_step": by_steps,
        "best_within_k_steps_fraction_of_relaxed": [v / relaxed for v in by_steps],
        "fewest_steps_to_95_percent_of_relaxed": reaching[0] if reaching else None,
    }


def main() -> int:
    out = {
        "configuration": "paper preset (Table II), users_seed 0, start corners",
        "readings": [reach("power"), reach("literal")],
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
