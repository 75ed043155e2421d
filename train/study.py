"""``python -m train.study``: which DQN improvements get the learner to the optimum, measured.

Five parts, each trained with ``--seeds`` seeds (one compiled program per
variant: the seeds are its vmap axis, and every variant gets its own wall time):

* ``variants``: the paper's physics (2 drones × 2 users × 2 pilots, M = 100,
  n = 3) with the paper's learner on the ``quick`` schedule, then with one
  option at a time (:data:`VARIANTS`), then the ``tuned`` preset.
* ``harder``: the sweep configurations in which single seeds failed
  (:data:`HARDER`), for the paper's learner and ``tuned``.
* ``collapse``: the paper's ε schedule compressed so that ε reaches, at the last
  episode, the value the paper reaches at episode 50 000; replay memories of
  1000 (the paper's), 10 000 and 100 000 transitions.
* ``panel`` (only when asked for: ``--parts panel``): ``tuned`` and ``tuned_vdn`` on
  :data:`PANEL`, every entry on a user drop no tuning run used; run it with held-out
  seeds (``--seed 1000``), so that no number it reports was tuned on.
* ``ablation`` (``--parts ablation``): ``tuned`` with one of its changes from the paper's
  learner taken back at a time (:data:`ABLATION`), on held-out drop 11.

Every run is measured against the best known value of its configuration: the
exact lattice optimum where it can be enumerated, else best response
(:mod:`train.references`). Per seed: the learning curve (team reward per step
of each episode, as a fraction), the 50-episode mean at the end, and the greedy
policy's settled value: ``train.evaluate``'s per-step reward at the last step of a
greedy episode from the configuration's own start points. Against the paper's relaxed
bound: the greedy episode's mean and the 50-episode mean at the end (the paper's
measure). Outputs: ``study.csv``
(one row per run and seed), ``study.json`` (the same plus curves) and
``study.png`` (:mod:`figures.study`).

    python -m train.study --seeds 8 --workers 2 --out results --name study

``--workers 2`` deals the runs to two processes with one XLA thread each, one per
core of a 2-core CPU; each run's wall time is then that of one core. ``--from-run RUN``
measures a finished ``python -m train.dqn`` run of the one run the other flags plan
(same config and seeds) instead of training it: the command line puts a worker on each
core for one run's seeds.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io as stdio
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from train.algos.dqn import make_env, make_train, seed_keys
from train.config import DQNConfig, check_seeds, preset
from train.evaluate import EVALUATION_SEED, load_params, rollout
from train.references import reference_values
from train.run import driver, io, plots, rundir, signals
from train.run.errors import fail, file_errors_as_one_line

#: One option at a time on top of the paper's learner (``quick`` schedule); ``tuned``
#: is the preset of that name.
VARIANTS: dict[str, dict | None] = {
    "paper_learner": {},
    "double_dqn": {"double_dqn": True},
    "n_step_3": {"n_step": 3},
    "huber": {"loss": "huber"},
    "polyak_0.5": {"target_tau": 0.5, "target_update_every": 1},
    "buffer_10k": {"buffer_size": 10_000},
    "exploring_starts": {"exploring_starts": True},
    "features": {"env": {"obs_mode": "features"}},
    "own_users_reward": {"env": {"reward_mode": "per_agent"}},
    "features_own_users_reward": {"env": {"obs_mode": "features", "reward_mode": "per_agent"}},
    "tuned": None,
    "tuned_vdn": {"learner": "vdn"},  # tuned with value decomposition (train.algos.team)
    # tuned on the paper's one-hot state: the ablation's best on its drop (11), so
    # measured on the panel's other drops only.
    "tuned_index": {"env": {"obs_mode": "index"}},
}
#: Variants built on the ``tuned`` preset rather than on ``quick``.
ON_TUNED = ("tuned", "tuned_vdn", "tuned_index")

#: Harder configurations (overrides of the 2 × 2 × 2 paper physics).
HARDER: dict[str, dict] = {
    "antennas_50": {"physics": {"num_antennas": 50.0}},
    "pilots_3": {"env": {"num_pilots": 3}},
    "users_2_uav_1": {"env": {"num_uavs": 1}},
    "users_3_pilots_2": {"env": {"num_users": 3}},
    "users_4_pilots_2": {"env": {"num_users": 4}},
}
HARDER_VARIANTS = ("paper_learner", "tuned")

#: The held-out panel: every entry on a user drop (``users_seed``) no tuning run used
#: (tuning used drop 0, and the study's other drops 1 and 2), with held-out seeds
#: (``--seed 1000``). Overrides of the 2 × 2 × 2 paper physics.
PANEL: dict[str, dict] = {
    "paper_drop_11": {"users_seed": 11},
    "paper_drop_12": {"users_seed": 12},
    "paper_drop_13": {"users_seed": 13},
    "pilots_3": {"users_seed": 14, "env": {"num_pilots": 3}},
    "users_3_pilots_2": {"users_seed": 15, "env": {"num_users": 3}},
    "users_4_pilots_2": {"users_seed": 16, "env": {"num_users": 4}},
    "antennas_50": {"users_seed": 17, "physics": {"num_antennas": 50.0}},
    "uav_1_users_2": {"users_seed": 18, "env": {"num_uavs": 1}},
    "uav_3_users_6_pilots_4": {
        "users_seed": 19,
        "env": {"num_uavs": 3, "num_users": 6, "num_pilots": 4},
    },
    # n = 5 levels; feature observations (tuned's), since the one-hot table at this size
    # is refused by the memory guard for 8 seeds.
    "uav_4_users_8_pilots_6_levels_5": {
        "users_seed": 20,
        "env": {"num_uavs": 4, "num_users": 8, "num_pilots": 6, "num_power_levels": 5},
    },
}
PANEL_VARIANTS = ("tuned", "tuned_vdn")

#: The ablation: ``tuned`` with one of its eight changes from the paper's learner (on the
#: ``quick`` schedule) taken back at a time, on a held-out drop (run with held-out seeds).
ABLATION_DROP = 11
ABLATION: dict[str, dict] = {
    "tuned": {},
    "without_800_episodes": {"num_episodes": 150, "chunk_episodes": 50},
    "without_lr_3e-4": {"learning_rate": 1e-3},
    "without_10k_memory": {"buffer_size": 1000},
    "without_features": {"env": {"obs_mode": "index"}},
    "without_own_users_reward": {"env": {"reward_mode": "team"}},
    "without_own_users_power": {"env": {"power_action_scope": "all"}},
    "without_double_dqn": {"double_dqn": False},
    "without_3_step": {"n_step": 1},
}

#: Replay memories of the collapse part.
COLLAPSE_BUFFERS = (1000, 10_000, 100_000)
COLLAPSE_EPISODES = 300
#: ε the paper's schedule reaches at its last episode (50 000 × 2000 steps, eq. (2)).
PAPER_FINAL_EPSILON = 0.001 + 0.899 * math.exp(-4e-8 * 50_000 * 2000)

PARTS = ("variants", "harder", "collapse", "panel", "ablation")
DEFAULT_PARTS = ("variants", "harder", "collapse")  # panel and ablation: asked for by name

COLUMNS = (
    "part",
    "configuration",
    "variant",
    "seed",
    "episodes",
    "reference",
    "reference_per_step",
    "greedy_final_per_step",
    "greedy_final_fraction",
    "final_50_mean_fraction",
    "relaxed_per_step",
    "greedy_episode_fraction_of_relaxed",
    "final_50_mean_fraction_of_relaxed",
    "users_seed",
    "wall_s",
)


@dataclasses.dataclass(frozen=True)
class Run:
    """One trained variant on one configuration (all seeds)."""

    part: str
    configuration: str
    variant: str
    config: DQNConfig


def variant_config(variant: str, overrides: dict | None = None, **schedule) -> DQNConfig:
    """``variant``'s config (:data:`VARIANTS`) with a configuration's ``overrides``."""
    options = _merge(VARIANTS[variant] or {}, overrides or {})
    env_overrides = options.pop("env")
    base = "tuned" if variant in ON_TUNED else "quick"
    return preset(base, env_overrides=env_overrides, **options, **schedule)


def ablation_config(name: str, overrides: dict | None = None, **schedule) -> DQNConfig:
    """``tuned`` with :data:`ABLATION` ``[name]`` taken back, on the ablation's drop.

    Taking the 800 episodes back keeps ε's decay over the first half of the run.
    """
    options = _merge(ABLATION[name], overrides or {})
    env_overrides = options.pop("env")
    options = {**options, **schedule}
    if "num_episodes" in options:
        length = env_overrides.get("episode_length", preset("tuned").env.episode_length)
        options["eps_decay"] = 5.0 / (0.5 * options["num_episodes"] * length)
    return preset("tuned", env_overrides=env_overrides, users_seed=ABLATION_DROP, **options)


def collapse_config(buffer_size: int, **schedule) -> DQNConfig:
    """The paper learner on a schedule whose ε ends where the paper's ends (0.0175)."""
    episodes = schedule.get("num_episodes", COLLAPSE_EPISODES)
    cfg = preset("quick", num_episodes=episodes, chunk_episodes=episodes)
    steps = cfg.total_steps
    decay = math.log((cfg.eps_start - cfg.eps_end) / (PAPER_FINAL_EPSILON - cfg.eps_end)) / steps
    return dataclasses.replace(cfg, buffer_size=buffer_size, eps_decay=decay)


def plan(args) -> list[Run]:
    """Every run of the study, built (and so validated) before anything trains."""
    schedule = {}
    if args.episodes is not None:
        schedule = {"num_episodes": args.episodes, "chunk_episodes": args.episodes}
    length = {"env": {"episode_length": args.episode_length}} if args.episode_length else {}
    runs = []
    if "variants" in args.parts:
        for variant in args.variants:
            config = variant_config(variant, length, **schedule)
            runs.append(Run("variants", "paper_2x2x2", variant, config))
    if "harder" in args.parts:
        for name in args.configurations:
            for variant in args.harder_variants:
                config = variant_config(variant, _merge(length, HARDER[name]), **schedule)
                runs.append(Run("harder", name, variant, config))
    if "panel" in args.parts:
        for name in args.panel:
            for variant in args.panel_variants:
                config = variant_config(variant, _merge(length, PANEL[name]), **schedule)
                runs.append(Run("panel", name, variant, config))
    if "ablation" in args.parts:
        for name in args.ablation:
            config = ablation_config(name, length, **schedule)
            runs.append(Run("ablation", f"paper_drop_{ABLATION_DROP}", name, config))
    if "collapse" in args.parts:
        for buffer_size in COLLAPSE_BUFFERS:
            cfg = collapse_config(buffer_size, **schedule)
            if args.episode_length:
                cfg = dataclasses.replace(
                    cfg, env=dataclasses.replace(cfg.env, episode_length=args.episode_length)
                )
            runs.append(Run("collapse", "paper_schedule_compressed", f"buffer_{buffer_size}", cfg))
    return runs


def _merge(a: dict, b: dict) -> dict:
    out = {**a, **b}
    out["env"] = {**a.get("env", {}), **b.get("env", {})}
    return out


def reference_of(config: DQNConfig, cache: dict) -> tuple[str, float, float]:
    """``(name, per-step value, relaxed per step)``: the best known value (exact, else best
    response) and the paper's relaxed bound."""
    key = (config.env, config.physics, config.users_seed)
    if key not in cache:
        _, env_params = make_env(config)
        ref = reference_values(env_params, config.env, jax.random.key(0), ("best_response",))
        relaxed = ref["relaxed_interference_free_per_step"]
        if ref["exact_lattice_per_step"] is not None:
            cache[key] = ("exact_lattice", ref["exact_lattice_per_step"], relaxed)
        else:
            cache[key] = ("best_response", ref["best_response_per_step"], relaxed)
    return cache[key]


def train_run(run: Run, num_seeds: int, base_seed: int) -> dict:
    """Train ``run`` for every seed in one program; its curves and greedy values."""
    config = run.config
    start = time.perf_counter()
    carry, metrics = jax.jit(jax.vmap(make_train(config)))(seed_keys(base_seed, num_seeds))
    jax.block_until_ready(carry)
    wall_s = time.perf_counter() - start
    return greedy_play(config, carry.params, metrics["team_reward"], wall_s)


def greedy_play(config: DQNConfig, params, team_reward, wall_s: float) -> dict:
    """Every seed's greedy episode from the configuration's own start points.

    ``params`` and ``team_reward [seeds, episodes]`` (each episode's summed team reward)
    have the seeds on their leading axis.
    """
    env, env_params = make_env(config)
    num_seeds = np.shape(team_reward)[0]
    play_keys = jax.random.split(jax.random.key(EVALUATION_SEED), num_seeds)
    play = jax.vmap(lambda p, k: rollout(config, env, env_params, p, k)[0])
    team = np.asarray(jax.jit(play)(params, play_keys))
    return {
        "curve_per_step": np.asarray(team_reward) / config.steps_per_episode,
        "greedy_final_per_step": team[:, -1],
        "greedy_episode_per_step": team.mean(axis=1),
        "wall_s": wall_s,
    }


def check_saved_run(run: Run, run_dir: Path, num_seeds: int, base_seed: int) -> None:
    """``ValueError`` unless ``run_dir`` is a finished run of ``run``'s config and seeds."""
    config, manifest = driver.load_run(Path(run_dir))
    wanted = {"finished": True, "num_seeds": num_seeds, "base_seed": base_seed}
    for key, value in wanted.items():
        if manifest.get(key) != value:
            got = manifest.get(key)
            raise ValueError(f"--from-run {run_dir}: its manifest has {key}={got!r}, not {value!r}")
    if config != run.config:
        raise ValueError(
            f"--from-run {run_dir} was not trained with {run.variant} on {run.configuration}: "
            "allowed a run of exactly that config"
        )


def saved_run_result(run: Run, run_dir: Path, num_seeds: int, base_seed: int) -> dict:
    """:func:`train_run`'s result for ``run`` trained by ``python -m train.dqn`` instead.

    The command line computes one seed per compiled call (``docs/benchmarks.md``), so its
    numbers are not those of this study's one program for all seeds, but they are the
    same at every placement. ``ValueError`` unless the saved run is finished and has
    exactly ``run``'s config, ``num_seeds`` seeds and base seed ``base_seed``.
    """
    check_saved_run(run, run_dir, num_seeds, base_seed)
    config, _, params = load_params(run_dir)
    metrics = io.load_npz(Path(run_dir) / "metrics.npz")
    summary = Path(run_dir) / "summary.json"
    wall_s = io.load_json(summary).get("wall_s", math.nan) if summary.exists() else math.nan
    return greedy_play(config, params, metrics["team_reward"], wall_s)


def measure(run: Run, args, cache: dict) -> tuple[list[dict], dict]:
    """Train and evaluate one run: its CSV rows (one per seed) and its JSON record.

    With ``--from-run`` the run is not trained here but read from that directory
    (:func:`saved_run_result`).
    """
    reference, value, relaxed = reference_of(run.config, cache)
    if args.from_run is not None:
        result = saved_run_result(run, args.from_run, args.seeds, args.seed)
    else:
        result = train_run(run, args.seeds, args.seed)
    curve = result["curve_per_step"] / value
    window = min(50, curve.shape[1])
    greedy = result["greedy_final_per_step"] / value
    final_50 = curve[:, -window:].mean(axis=1)
    episode_of_relaxed = result["greedy_episode_per_step"] / relaxed
    rows = [
        {
            "part": run.part,
            "configuration": run.configuration,
            "variant": run.variant,
            "seed": seed,
            "episodes": run.config.num_episodes,
            "reference": reference,
            "reference_per_step": value,
            "greedy_final_per_step": float(result["greedy_final_per_step"][seed]),
            "greedy_final_fraction": float(greedy[seed]),
            "final_50_mean_fraction": float(final_50[seed]),
            "relaxed_per_step": relaxed,
            "greedy_episode_fraction_of_relaxed": float(episode_of_relaxed[seed]),
            "final_50_mean_fraction_of_relaxed": float(final_50[seed] * value / relaxed),
            "users_seed": run.config.users_seed,
            "wall_s": result["wall_s"],
        }
        for seed in range(args.seeds)
    ]
    record = {
        "part": run.part,
        "configuration": run.configuration,
        "variant": run.variant,
        "config": run.config.to_dict(),
        "reference": reference,
        "reference_per_step": value,
        "wall_s": result["wall_s"],
        "greedy_final_fraction_per_seed": greedy.tolist(),
        "relaxed_per_step": relaxed,
        "users_seed": run.config.users_seed,
        "greedy_episode_fraction_of_relaxed_per_seed": episode_of_relaxed.tolist(),
        "final_50_mean_fraction_of_relaxed_per_seed": (final_50 * value / relaxed).tolist(),
        "curve_fraction_mean": curve.mean(axis=0).tolist(),
        "curve_fraction_min": curve.min(axis=0).tolist(),
        "curve_fraction_max": curve.max(axis=0).tolist(),
    }
    if args.from_run is not None:
        record["trained_by"] = f"python -m train.dqn, run directory {args.from_run}"
    print(
        f"{run.part} {run.configuration} {run.variant}: greedy "
        f"mean {100 * greedy.mean():.1f} %, worst {100 * greedy.min():.1f} % of {reference} "
        f"{value:.3f}/step, {result['wall_s']:.0f} s",
        file=sys.stderr,
        flush=True,
    )
    return rows, record


def _worker_command(args, index: int, partial: Path) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "train.study",
        "--seeds",
        str(args.seeds),
        "--seed",
        str(args.seed),
    ]
    cmd += ["--parts", *args.parts, "--variants", *args.variants]
    cmd += ["--configurations", *args.configurations, "--harder-variants", *args.harder_variants]
    cmd += ["--panel", *args.panel, "--panel-variants", *args.panel_variants]
    cmd += ["--ablation", *args.ablation]
    for flag, value in (("--episodes", args.episodes), ("--episode-length", args.episode_length)):
        if value is not None:
            cmd += [flag, str(value)]
    return cmd + [
        "--workers",
        str(args.workers),
        "--worker-index",
        str(index),
        "--partial",
        str(partial),
    ]


def measure_all(runs: list[Run], args, out_dir: Path) -> list[tuple[list[dict], dict]]:
    """Every run's rows and record, in plan order.

    With ``--workers N`` the runs are dealt round-robin to N processes, each with one XLA
    thread (``PJRT_NPROC=1``): one process per core is the way to use both cores of a
    dispatch-bound loop (docs/benchmarks.md).
    """
    if args.workers == 1:
        partial = out_dir / ".worker-0.json"
        results = measure_each(runs, args, partial)
        partial.unlink()
        return results
    partials = [out_dir / f".worker-{k}.json" for k in range(args.workers)]
    env = dict(os.environ, PJRT_NPROC="1")
    procs = [
        subprocess.Popen(_worker_command(args, k, partials[k]), env=env)
        for k in range(args.workers)
    ]
    signals.add_children(procs)  # a stopped study stops its workers
    if any(proc.wait() != 0 for proc in procs):
        raise RuntimeError("a study worker failed (its error is printed above)")
    results: list = [None] * len(runs)
    for k, partial in enumerate(partials):
        for offset, item in enumerate(json.loads(partial.read_text())):
            results[k + offset * args.workers] = (item["rows"], item["record"])
        partial.unlink()
    return results


def measure_each(runs: list[Run], args, partial: Path) -> list[tuple[list[dict], dict]]:
    """Every run's rows and record; ``partial`` holds the finished ones after each run.

    A study stopped part-way thus keeps the runs it finished in its directory (the
    hidden ``.worker-k.json``, which ``--overwrite`` may replace).
    """
    cache: dict = {}
    results: list = []
    io.atomic_write_json(partial, results)
    for run in runs:
        results.append(measure(run, args, cache))
        io.atomic_write_json(partial, [{"rows": r, "record": rec} for r, rec in results])
    return results


def run_worker(args) -> None:
    measure_each(plan(args)[args.worker_index :: args.workers], args, args.partial)


def run_study(args) -> dict:
    runs = plan(args)
    out_dir = rundir.create(args.out, args.name, rundir.STUDY, args.overwrite)
    study = {
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "environment": io.environment_manifest(),
        "runs": [],
    }
    io.atomic_write_json(out_dir / "study.json", study)  # marks the directory as a study's
    results = measure_all(runs, args, out_dir)
    rows = [row for run_rows, _ in results for row in run_rows]
    study["runs"] = [record for _, record in results]
    write_csv(out_dir / "study.csv", rows)
    io.atomic_write_json(out_dir / "study.json", study)
    if not args.no_plot:
        study["figure"] = plots.draw_figure(out_dir / "study.json")
    return study


def write_csv(path: Path, rows: list[dict]) -> None:
    buffer = stdio.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    io.atomic_write_bytes(path, buffer.getvalue().encode())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.study", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--seed", type=int, default=0, help="base seed; seed keys are split from it")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(DEFAULT_PARTS))
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    p.add_argument("--configurations", nargs="+", choices=list(HARDER), default=list(HARDER))
    p.add_argument(
        "--harder-variants", nargs="+", choices=list(VARIANTS), default=list(HARDER_VARIANTS)
    )
    p.add_argument("--panel", nargs="+", choices=list(PANEL), default=list(PANEL))
    p.add_argument("--ablation", nargs="+", choices=list(ABLATION), default=list(ABLATION))
    p.add_argument(
        "--panel-variants", nargs="+", choices=list(VARIANTS), default=list(PANEL_VARIANTS)
    )
    p.add_argument("--episodes", type=int, help="override every run's episodes (smoke tests)")
    p.add_argument("--episode-length", type=int, help="override every run's episode length")
    p.add_argument("--out", type=Path, default=Path("runs"))
    p.add_argument("--name", default="study")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes, each with one XLA thread (2 on a 2-core CPU: one per core)",
    )
    p.add_argument(
        "--from-run",
        type=Path,
        help="measure this finished `python -m train.dqn` run as the one run the other flags "
        "plan, instead of training it (same config, --seeds and --seed)",
    )
    p.add_argument("--worker-index", type=int, help=argparse.SUPPRESS)
    p.add_argument("--partial", type=Path, help=argparse.SUPPRESS)
    return p


def check_from_run(runs: list[Run], args) -> None:
    """``ValueError`` unless ``--from-run`` names a saved run of the one run planned."""
    if len(runs) != 1 or args.workers != 1:
        raise ValueError(
            f"--from-run measures one run: the other flags plan {len(runs)} with "
            f"--workers {args.workers}; allowed one run (one --parts, one entry, one "
            "variant) and --workers 1"
        )
    check_saved_run(runs[0], args.from_run, args.seeds, args.seed)


def main(argv=None) -> dict:
    args = build_parser().parse_args(argv)
    try:
        check_seeds(args.seeds, args.seed)
    except ValueError as err:
        fail(str(err))
    if args.workers < 1:
        fail(f"workers={args.workers} is out of range: allowed an integer >= 1")
    if args.worker_index is not None:
        if not 0 <= args.worker_index < args.workers or args.partial is None:
            fail(
                f"--worker-index {args.worker_index} is out of range: allowed [0, "
                f"{args.workers - 1}] with --partial (it is set by train.study for its workers)"
            )
        return run_worker(args)
    for name in ("episodes", "episode_length"):
        value = getattr(args, name)
        if value is not None and value < 1:
            fail(f"{name}={value} is out of range: allowed an integer >= 1")
    try:
        runs = plan(args)  # every configuration is validated before any work
        if args.from_run is not None:
            check_from_run(runs, args)
        rundir.check(args.out, args.name, rundir.STUDY, args.overwrite)
    except ValueError as err:  # io.RunFileError included
        fail(f"{err}")
    with file_errors_as_one_line():
        return run_study(args)


if __name__ == "__main__":
    signals.install(lambda done: "the study stopped; run it again with --overwrite")
    main()
