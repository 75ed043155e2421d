"""``python -m train.sweep``: the paper's parameter sweeps, as a CSV table and a figure.

For every configuration of one swept axis this measures, per step of an episode:

* the relaxed centralized bound (interference-free, the paper's benchmark; and
  full eq. (4) at the same positions) — :func:`jaxuav.optimum.relaxed_optimum`;
* the exact lattice optimum, where the enumeration fits
  (:data:`train.references.EXACT_LIMIT` candidates), else left empty;
* the best-response and gradient-ascent heuristics (feasible lower bounds);
* the DQN: ``--preset`` trained for ``--episodes`` episodes per seed, then its
  greedy policy played for one episode (ε = 0), mean team reward per step.

Axes that keep every array shape (``antennas``, ``noise_w``, ``p_max_w``) stack
their params and train every value × seed in **one** compiled program
(``vmap`` over params and seeds). Shape-changing axes (``pilots``, ``users``,
with ``--uavs 1 2`` for drones) compile once per configuration.

Example (the README lists the commands behind its numbers)::

    python -m train.sweep --axis antennas --values 10 20 30 40 50 100 \\
        --optimizer sparse_adam --episodes 600 --name antennas
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxuav
from train.algos.dqn import make_chunk, make_env, seed_keys
from train.config import OPTIMIZERS, PRESETS, check_seeds, preset
from train.evaluate import EVALUATION_SEED, rollout
from train.references import reference_values
from train.run import io, plots, rundir, signals
from train.run.errors import fail, file_errors_as_one_line

#: Axes whose values go into EnvParams (vmapped) or into the EnvConfig shapes (looped).
PARAM_AXES = ("antennas", "noise_w", "p_max_w")
SHAPE_AXES = ("pilots", "users")
AXES = PARAM_AXES + SHAPE_AXES

COLUMNS = (
    "axis",
    "value",
    "num_uavs",
    "num_users",
    "num_pilots",
    "num_antennas",
    "relaxed_interference_free",
    "relaxed_full_eq4",
    "exact_lattice",
    "best_response",
    "gradient_ascent",
    "dqn_greedy_mean",
    "dqn_greedy_min",
    "dqn_greedy_max",
    "dqn_seeds",
    "dqn_episodes",
)


@dataclasses.dataclass(frozen=True)
class Point:
    """One configuration of a sweep: its training config and its env params."""

    value: float
    config: object  # DQNConfig
    params: jaxuav.EnvParams


def build_points(args) -> list[Point]:
    """Every configuration of the sweep, validated before anything is trained."""
    base_overrides = {"num_episodes": args.episodes, "chunk_episodes": args.episodes}
    if args.optimizer:
        base_overrides["optimizer"] = args.optimizer
    points = []
    uavs = args.uavs or [None]
    for value, num_uavs in itertools.product(args.values, uavs):
        env_overrides = {} if num_uavs is None else {"num_uavs": num_uavs}
        if args.episode_length is not None:
            env_overrides["episode_length"] = args.episode_length
        overrides = dict(base_overrides)
        physical = {}
        if args.axis == "pilots":
            env_overrides["num_pilots"] = _whole(value, "pilots")
        elif args.axis == "users":
            env_overrides["num_users"] = _whole(value, "users")
        elif args.axis == "antennas":
            physical["num_antennas"] = float(value)
        else:
            physical[args.axis] = float(value)
        config = preset(args.preset, env_overrides=env_overrides, **overrides)
        _, params = make_env(config, **physical)
        points.append(Point(float(value), config, params))
    return points


def _whole(value: float, field: str) -> int:
    if value != int(value) or value < 1:
        raise ValueError(f"{field}={value} is out of range: allowed an integer >= 1")
    return int(value)


def train_and_play(points: list[Point], num_seeds: int, base_seed: int) -> np.ndarray:
    """Greedy per-step team reward ``[len(points), num_seeds]`` after training each point.

    Points that share a config (a params axis) are trained in one program, vmapped
    over their stacked params and the seeds.
    """
    keys = seed_keys(base_seed, num_seeds)
    play_keys = jax.random.split(jax.random.key(EVALUATION_SEED), num_seeds)
    out = np.zeros((len(points), num_seeds))
    groups: dict = {}
    for i, point in enumerate(points):
        groups.setdefault(_shape_key(point.config), []).append(i)
    for indices in groups.values():
        config = points[indices[0]].config
        env, _ = make_env(config)
        train_env, _ = make_env(config, training=True)  # exploring starts, if asked

        def one(key, play_key, env_params, config=config, env=env, train_env=train_env):
            init, run = make_chunk(config, train_env, env_params)
            carry, _ = run(init(key), config.num_episodes)
            team, _, _ = rollout(config, env, env_params, carry.params, play_key)
            return team.mean()

        per_seed = jax.vmap(one, in_axes=(0, 0, None))
        per_params = jax.jit(jax.vmap(per_seed, in_axes=(None, None, 0)))
        stacked = jaxuav.stack_params([points[i].params for i in indices])
        out[indices] = np.asarray(per_params(keys, play_keys, stacked))
    return out


def _shape_key(config) -> str:
    # A physical axis lives in the points' params, not their configs: equal configs
    # compile to one program, vmapped over the stacked params.
    return json.dumps(config.to_dict(), sort_keys=True)


def bounds_and_heuristics(point: Point, key: jax.Array) -> dict:
    """Relaxed bounds, the exact optimum where enumerable, and both heuristics (per step)."""
    ref = reference_values(point.params, point.config.env, key)
    return {
        "relaxed_interference_free": ref["relaxed_interference_free_per_step"],
        "relaxed_full_eq4": ref["relaxed_full_eq4_per_step"],
        "exact_lattice": ref["exact_lattice_per_step"],
        "best_response": ref["best_response_per_step"],
        "gradient_ascent": ref["gradient_ascent_per_step"],
    }


def run_sweep(args) -> list[dict]:
    points = build_points(args)
    out_dir = rundir.create(args.out, args.name, rundir.SWEEP, args.overwrite)
    io.atomic_write_json(
        out_dir / "sweep.json",
        {
            "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "configs": [p.config.to_dict() for p in points],
            "environment": io.environment_manifest(),
        },
    )
    t0 = time.perf_counter()
    greedy = train_and_play(points, args.seeds, args.seed)
    train_s = time.perf_counter() - t0
    rows = []
    for i, point in enumerate(points):
        row = {
            "axis": args.axis,
            "value": point.value,
            "num_uavs": point.config.env.num_uavs,
            "num_users": point.config.env.num_users,
            "num_pilots": point.config.env.num_pilots,
            "num_antennas": float(point.params.num_antennas),
        }
        row.update(bounds_and_heuristics(point, jax.random.key(args.seed + i)))
        row.update(
            dqn_greedy_mean=float(greedy[i].mean()),
            dqn_greedy_min=float(greedy[i].min()),
            dqn_greedy_max=float(greedy[i].max()),
            dqn_seeds=args.seeds,
            dqn_episodes=args.episodes,
        )
        rows.append(row)
        print(_describe(row), file=sys.stderr)
    write_csv(out_dir / "sweep.csv", rows)
    summary = {"rows": rows, "train_s": train_s, "total_s": time.perf_counter() - t0}
    io.atomic_write_json(out_dir / "results.json", summary)
    if not args.no_plot:
        summary["figure"] = plots.draw_figure(out_dir / "sweep.csv")
    return rows


def _describe(row: dict) -> str:
    bound = row["relaxed_interference_free"]
    parts = [f"{row['axis']}={row['value']:g} A={row['num_uavs']}"]
    for name in ("exact_lattice", "best_response", "gradient_ascent", "dqn_greedy_mean"):
        if row[name] is not None:
            parts.append(f"{name} {row[name]:.3f} ({100 * row[name] / bound:.1f} %)")
    return f"{' | '.join(parts)} of relaxed {bound:.3f}"


def write_csv(path: Path, rows: list[dict]) -> None:
    import io as stdio

    buffer = stdio.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row[k] is None else row[k]) for k in COLUMNS})
    io.atomic_write_bytes(path, buffer.getvalue().encode())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.sweep", description=__doc__.splitlines()[0])
    p.add_argument("--axis", required=True, choices=AXES)
    p.add_argument("--values", required=True, type=float, nargs="+")
    p.add_argument("--uavs", type=int, nargs="+", help="drone counts crossed with the values")
    p.add_argument("--preset", default="quick", choices=sorted(PRESETS))
    p.add_argument("--episodes", type=int, default=150, help="DQN episodes per seed")
    p.add_argument("--episode-length", type=int, help="override the preset's episode length")
    p.add_argument("--optimizer", choices=list(OPTIMIZERS))
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/sweeps"))
    p.add_argument("--name", help="output directory name (default: the axis)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-plot", action="store_true")
    return p


def main(argv=None) -> list[dict]:
    args = build_parser().parse_args(argv)
    args.name = args.axis if args.name is None else args.name  # "" is refused by name
    try:
        check_seeds(args.seeds, args.seed)
        build_points(args)  # every configuration is validated before any work
        rundir.check(args.out, args.name, rundir.SWEEP, args.overwrite)
    except ValueError as err:
        fail(f"{err}")
    with file_errors_as_one_line():
        return run_sweep(args)


if __name__ == "__main__":
    signals.install(lambda done: "the sweep stopped; run it again with --overwrite")
    main()
