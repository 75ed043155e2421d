"""``python -m train.dqn``: train, resume, and report a run (the command line on top of
:mod:`train.algos.dqn`, :mod:`train.run.driver` and :mod:`train.references`)."""

from __future__ import annotations

if __name__ == "__main__":  # before JAX starts any thread, so that every thread inherits it
    from train.run import signals as _signals

    _signals.install(lambda done: "stopped before the run started: nothing was written")
    # The workers of the default placement start now, so that they import JAX while this
    # process does (train.run.workers imports none); main checks the flags and stops them
    # if the run is refused.
    import sys as _sys

    from train.run import workers as _workers

    _EARLY_WORKERS = _workers.start(_sys.argv[1:], _workers.planned_seeds(_sys.argv[1:]))
    if _EARLY_WORKERS is not None:
        _signals.add_children(_EARLY_WORKERS.processes)
        _signals.remove_on_stop(_EARLY_WORKERS.share_dir)

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxuav
from train import flags
from train.config import PRESETS, DQNConfig, check_seeds, preset
from train.references import benchmarks
from train.run import compile_share, driver, io, plots, rundir, sharding, signals, workers
from train.run.errors import fail, file_errors_as_one_line


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m train.dqn",
        description="Train one independent DQN per drone (paper Table II defaults).",
    )
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (a vmap axis)")
    p.add_argument("--seed", type=int, default=0, help="base seed; seed keys are split from it")
    p.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    flags.add_config_flags(p)
    p.add_argument("--out", type=Path, default=Path("runs"), help="parent of run directories")
    p.add_argument("--name", help="run directory name (default: preset-seeds-time)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run directory")
    p.add_argument("--resume", type=Path, help="continue the run in this directory")
    p.add_argument("--no-plot", action="store_true", help="skip the learning-curve figure")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--no-reference",
        action="store_true",
        help="skip the reference values (relaxed, exact, best response) and their fractions",
    )
    p.add_argument(
        "--stop-after-chunks",
        type=int,
        help="stop (checkpointed, resumable) after this many chunks of this invocation",
    )
    place = p.add_argument_group("placement (the numbers do not depend on it)")
    place.add_argument(
        "--devices",
        help="shard the seeds over 'all' devices (of every process) or the first N",
    )
    place.add_argument("--coordinator", help="host:port of process 0 for a multi-process run")
    place.add_argument("--num-processes", type=int, help="processes in a multi-process run")
    place.add_argument("--process-id", type=int, help="this process, 0 .. num_processes - 1")
    return p


def _start_processes(args) -> None:
    """``jax.distributed.initialize`` from the flags (or SLURM's variables, see README)."""
    given = [args.coordinator, args.num_processes, args.process_id]
    if all(v is None for v in given):
        return
    if any(v is None for v in given):
        fail("--coordinator, --num-processes and --process-id go together")
    try:
        sharding.initialize(args.coordinator, args.num_processes, args.process_id)
    except ValueError as err:
        fail(str(err))
    compile_share.enable()  # the default placement's processes: one compilation for all
    if args.devices is None:
        args.devices = "all"


#: Flags that only say where a new run goes (meaningless with --resume).
NEW_RUN_FLAGS = ("preset", "out", "name", "overwrite")


def given_flags(argv) -> set[str]:
    """The dests of the flags written on the command line (not left at their defaults)."""
    parser = build_parser()
    for action in parser._actions:
        action.default = argparse.SUPPRESS
    return set(vars(parser.parse_args(argv)))


def config_from_args(args):
    """The run's ``DQNConfig`` from the preset and the flags; ``ValueError`` names a bad one."""
    for name in ("num_episodes", "chunk_episodes"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"{name}={value} is out of range: allowed an integer >= 1")
    env_overrides, overrides = flags.overrides(args)
    if args.chunk_episodes is None and args.num_episodes is not None:
        # The preset's chunk may not divide a user-chosen episode count: use the largest
        # divisor no bigger than it, so one compiled chunk still serves the whole run.
        default_chunk = PRESETS[args.preset]().chunk_episodes
        episodes = args.num_episodes
        overrides["chunk_episodes"] = max(
            d for d in range(1, min(default_chunk, episodes) + 1) if episodes % d == 0
        )
    return preset(args.preset, env_overrides=env_overrides, **overrides)


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def print_references(bench: dict) -> None:
    """The targets of a run, before it trains."""
    parts = [f"relaxed optimum {bench['relaxed_interference_free_per_step']:.4f}"]
    if bench.get("exact_lattice_per_step") is not None:
        parts.append(f"exact lattice optimum {bench['exact_lattice_per_step']:.4f}")
    if bench.get("best_response_per_step") is not None:
        parts.append(f"best response {bench['best_response_per_step']:.4f}")
    _log("targets per step: " + ", ".join(parts))


def summarise(run_dir: Path, metrics: dict, steps_per_episode: int, bench: dict) -> dict:
    """Final 50-episode mean of the team reward per seed, and as fractions of the benchmarks."""
    reward = metrics.get("team_reward", metrics["episode_reward"][..., 0])
    window = min(50, reward.shape[1])
    final = reward[:, -window:].mean(axis=1)
    summary = {
        "run_dir": str(run_dir),
        "episodes": int(reward.shape[1]),
        "final_window_episodes": window,
        "final_mean_episode_reward_per_seed": final.tolist(),
        "final_mean_reward_per_step_per_seed": (final / steps_per_episode).tolist(),
        "benchmarks": bench,
    }
    if bench is None:
        return summary
    summary["fraction_of_relaxed_per_seed"] = (
        final / steps_per_episode / bench["relaxed_interference_free_per_step"]
    ).tolist()
    per_step = final / steps_per_episode
    for name, key in (
        ("exact", "exact_lattice_per_step"),
        ("best_response", "best_response_per_step"),
        ("best_known_feasible", "best_known_feasible_per_step"),
    ):
        if bench.get(key) is not None:
            summary[f"fraction_of_{name}_per_seed"] = (per_step / bench[key]).tolist()
    return summary


#: The summary's key of the greedy policy's settled value over the best known one.
GREEDY_KEY = "greedy_final_fraction_of_best_known_feasible"


def greedy_settled(run_dir: Path) -> dict:
    """``{GREEDY_KEY: [S]}``: where each seed's greedy policy ends one episode
    (``python -m train.evaluate``), over the run's best known value; ``{}`` without one."""
    from train.evaluate import evaluate

    result = evaluate(run_dir)
    return {GREEDY_KEY: result[GREEDY_KEY]} if GREEDY_KEY in result else {}


def print_seeds(summary: dict, steps_per_episode: int) -> None:
    """One line per seed: its final average against the best feasible value (the exact optimum,
    else best response), then the relaxed bound; and where its greedy policy settles."""
    best = "exact optimum" if "fraction_of_exact_per_seed" in summary else "best known value"
    for seed, value in enumerate(summary["final_mean_reward_per_step_per_seed"]):
        fractions = [
            f"{100 * summary[key][seed]:.1f} % of the {label}"
            for key, label in (  # the best feasible value first; relaxed bounds it above
                ("fraction_of_exact_per_seed", "exact lattice optimum"),
                ("fraction_of_best_response_per_seed", "best response"),
                ("fraction_of_relaxed_per_seed", "relaxed bound"),
            )
            if key in summary
            and (
                key != "fraction_of_best_response_per_seed"
                or "fraction_of_exact_per_seed" not in summary
            )
        ]
        settled = summary.get(GREEDY_KEY)
        print(
            f"seed {seed}: final {summary['final_window_episodes']}-episode mean "
            f"{value:.4f} per step ({value * steps_per_episode:.1f} per episode)"
            + "".join(", " + f for f in fractions)
            + (
                f"; greedy policy settles at {100 * settled[seed]:.1f} % of the {best}"
                if settled
                else ""
            )
        )


def _default_placement(args, argv, early):
    """The workers of the default placement (``train.run.workers``); ``None``: one process.

    With no placement flags on a CPU, one single-threaded worker process per core: this
    process becomes process 0 of a ``jax.distributed`` run on 127.0.0.1, the others
    compute their own seeds, process 0 writes the run. The numbers are those of one
    process (tested). ``early``: the workers the command started before it imported
    JAX, kept if the flags agree with them and stopped otherwise.
    """
    placed = (args.devices, args.coordinator, args.num_processes, args.process_id)
    num_seeds = workers.seeds_to_place(args.seeds, args.resume, placed)
    if num_seeds is not None and _backend_started():  # in a JAX program: one process
        num_seeds = None
    if num_seeds is not None and args.resume is None:
        try:  # the checks that need no JAX backend (it must start after the workers)
            check_seeds(args.seeds, args.seed)
            config_from_args(args)
            name = "new-run" if args.name is None else args.name  # "" is refused by name
            rundir.check(args.out, name, rundir.RUN, args.overwrite)
        except ValueError:
            num_seeds = None  # main reports it, once
    count = 1 if num_seeds is None else workers.worker_count(num_seeds, workers.cores())
    if early is not None and early.count != count:
        early.stop()
        early = None
    placement = early
    if placement is None:
        placement = workers.start(argv, num_seeds)
        if placement is not None:
            signals.add_children(placement.processes)
            signals.remove_on_stop(placement.share_dir)
    if placement is not None:
        args.coordinator, args.num_processes, args.process_id = (
            placement.address,
            placement.count,
            0,
        )
    return placement


def _backend_started() -> bool:
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # a JAX release that moved it: assume the worst
        return True
    return backends_are_initialized()


def _finish(placement, succeeded: bool) -> None:
    """Wait for the workers of a run that succeeded; stop those of one that did not."""
    if placement is None:
        return
    if not succeeded:
        placement.stop()
        return
    jax.distributed.shutdown()  # the workers wait at its barrier before they exit
    for process, log in zip(placement.processes, placement.logs, strict=True):
        if process.wait() != 0:
            log.seek(0)
            sys.stderr.write(log.read()[-3000:])
            placement.close()
            fail(f"worker process {process.args[-1]} exited with status {process.returncode}")
    placement.close()


def main(argv=None) -> dict:
    early = globals().get("_EARLY_WORKERS") if argv is None else None
    argv = sys.argv[1:] if argv is None else list(argv)
    placement, succeeded = early, False
    try:
        args = build_parser().parse_args(argv)
        t0 = time.perf_counter()
        placement = _default_placement(args, argv, early)
        with file_errors_as_one_line():
            summary = _main(args, given_flags(argv), t0)
        succeeded = True
        return summary
    finally:
        _finish(placement, succeeded)


def check_resume_flags(args, given: set[str], config, manifest: dict) -> None:
    """``ValueError`` naming a flag that contradicts the saved run (``--episodes`` extends it)."""
    for dest in NEW_RUN_FLAGS:
        if dest in given:
            raise ValueError(
                f"--{dest.replace('_', '-')} has no meaning with --resume: a resumed run keeps "
                "its directory and its saved config"
            )
    saved = {"seeds": ("num_seeds", manifest["num_seeds"])}
    saved["seed"] = ("base_seed", manifest["base_seed"])
    for source, cls in ((config.env, jaxuav.EnvConfig), (config, DQNConfig)):
        for field in flags.config_fields(cls):
            if field.name != "num_episodes":  # an extension (driver.extended)
                saved[field.name] = (field.name, getattr(source, field.name))
    for dest in sorted(given & saved.keys()):
        field, value = saved[dest]
        if getattr(args, dest) != value:
            raise ValueError(
                f"--{dest.replace('_', '-')} {getattr(args, dest)} contradicts the run's saved "
                f"{field}={value!r}: a resumed run keeps its config (only --episodes can "
                "extend it)"
            )


def _checked(args, given: set[str], mesh):
    """``(config, run_dir)`` of a new or resumed run after every check; writes nothing."""
    stop = args.stop_after_chunks
    if stop is not None and stop < 1:
        raise ValueError(f"stop_after_chunks={stop} is out of range: allowed an integer >= 1")
    if args.resume is not None:
        config, manifest = driver.load_run(args.resume)
        check_resume_flags(args, given, config, manifest)
        return driver.extended(config, args.num_episodes), args.resume
    check_seeds(args.seeds, args.seed)
    config = config_from_args(args)
    name = args.name
    if name is None:
        name = f"{args.preset}-s{args.seeds}-{time.strftime('%Y%m%d-%H%M%S')}"
    if sharding.is_writer():  # the other processes write nothing (and start later)
        run_dir = rundir.check(args.out, name, rundir.RUN, args.overwrite)
    else:
        run_dir = Path(args.out) / name
    driver.check_run(config, args.seeds, mesh)
    return config, run_dir


_DROPS_HINT = "measure the policy with python -m train.evaluate RUN --drops 32 --drops-seed S"


def _saved_benchmarks(run_dir: Path):
    """A resumed run's ``benchmarks.json``; ``None`` (recompute) if missing or damaged."""
    path = Path(run_dir) / "benchmarks.json"
    if not path.exists():
        return None
    try:
        return io.load_json(path)
    except io.RunFileError as err:
        _log(f"{err}: recomputing it")
        return None


def _resume_line(run_dir: Path):
    def line(done: int) -> str:
        return f"{run_dir} is resumable from episode {done}: python -m train.dqn --resume {run_dir}"

    return line


def _main(args, given: set[str], t0) -> dict:
    _start_processes(args)
    try:
        mesh = sharding.seed_mesh(args.devices)
        config, run_dir = _checked(args, given, mesh)
    except ValueError as err:
        fail(str(err))
    if jax.process_index() == 0:
        signals.set_message(_resume_line(run_dir))
    bench = None
    references = sharding.is_writer() and not args.no_reference
    if references and config.env.users == "per_episode":
        # One drop's optimum says nothing about a run whose users move every episode.
        _log(f"no reference values: users={config.env.users!r}; {_DROPS_HINT}")
    elif references:
        bench = _saved_benchmarks(run_dir) if args.resume is not None else None
        if bench is None:  # a resumed run printed its targets when it started
            bench = benchmarks(config, log=None if args.no_progress else _log)
            print_references(bench)
            if args.resume is not None:  # kept now, so that a later resume need not recompute
                io.atomic_write_json(Path(run_dir) / "benchmarks.json", bench)
    try:
        if args.resume is not None:
            carry, metrics = driver.resume(
                run_dir, not args.no_progress, args.stop_after_chunks, mesh, args.num_episodes
            )
        else:
            carry, metrics = driver.run(
                config,
                run_dir,
                args.seeds,
                args.seed,
                args.overwrite,
                not args.no_progress,
                args.stop_after_chunks,
                mesh,
            )
    except io.RunFileError as err:
        fail(str(err))
    if not sharding.is_writer():
        return {"run_dir": str(run_dir), "process_id": jax.process_index()}
    if bench is not None and args.resume is None:  # a resumed run's is on disk already
        io.atomic_write_json(Path(run_dir) / "benchmarks.json", bench)
    summary = summarise(run_dir, metrics, config.steps_per_episode, bench)
    if bench is not None and not args.stop_after_chunks:
        summary.update(greedy_settled(run_dir))
    summary["wall_s"] = time.perf_counter() - t0
    if not args.no_plot:
        summary["figure"] = plots.draw_figure(Path(run_dir))
    print_seeds(summary, config.steps_per_episode)
    print(json.dumps(summary, default=lambda x: np.asarray(x).tolist()))
    return summary


if __name__ == "__main__":
    main()
    workers.leave_if_placed_worker()
