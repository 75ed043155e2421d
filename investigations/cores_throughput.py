"""End-to-end throughput of `python -m train.dqn` with one seed and with several.

Runs the command of docs/benchmarks.md ("Both cores") in a fresh process per setting
and prints JSON with steps/s = seeds x episodes x steps per episode / wall time, the
seconds process 0 spent in XLA compilation (``JAX_LOG_COMPILES``, with each program
over a second named) and when each chunk ended (from process 0's progress bar). Each
row is a setting's fastest run; ``ratio_of_medians`` compares the median runs instead,
``ratio_median_of_rounds`` is the median over the rounds of each round's ratio (against
the one-seed run of the same checkout in the same round) and ``ratio_of_totals`` the
throughput over all rounds (every run's steps over every run's seconds):

* ``seeds1_one_thread``: ``--seeds 1`` under ``PJRT_NPROC=1`` (the reference);
* ``seedsS_default``: ``--seeds S`` with the default placement (one single-threaded
  worker process per core, :mod:`train.run.workers`);
* ``seedsS_one_device``: ``--seeds S --devices 1`` with XLA's default thread pool (how
  ``train.dqn`` ran before it used the cores by default);
* ``seeds1_one_thread_checkout`` and ``seedsS_default_checkout`` (with ``--checkout
  DIR``): the reference and the default placement run from another checkout of the
  repository (an earlier revision), in the same interleaving;
* ``seedsS_independent`` (with ``--independent``): S one-seed runs under
  ``PJRT_NPROC=1`` started at once (``--seed 0 .. S-1``), sharing nothing, as one would
  use the cores without the placement (:func:`timed_together`).

With ``--counters`` each command runs under ``perf stat`` (``investigations/counters.py``): every
run gains its CPU seconds, the cores it used, its mean core clock and its instructions
per cycle, with the machine's steal time meanwhile, and each row the medians of those
and, round by round, its clock and IPC against the reference run of the same round
(``clock_ratio_per_round``).

    python investigations/cores_throughput.py                  # paper preset, 100 episodes, S = 2
    python investigations/cores_throughput.py --skip-one-device --independent --repeats 5
    python investigations/cores_throughput.py --seeds 8 --episodes 50
    python investigations/cores_throughput.py --skip-one-device --repeats 2   # best of 2, interleaved
    python investigations/cores_throughput.py --skip-one-device --repeats 10 --counters
    git worktree add /tmp/before REV && python investigations/cores_throughput.py --checkout /tmp/before
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import counters  # investigations/counters.py and investigations/rounds.py, beside this script
import rounds

ROOT = Path(__file__).resolve().parents[1]


COMPILED = re.compile(r"Finished XLA compilation of (.*) in ([0-9.]+) sec")
#: The progress bar's line at a chunk's end, with the episodes done.
CHUNK_END = re.compile(rb"\] (\d+)/\d+ episodes ")
#: Process 0's first compilation of the run's init program: the run's start-up is over
#: (interpreter, imports, the workers joining, the checks and the run directory).
INIT_COMPILE = b"Compiling jit(init_from_key_data)"


def command(seeds: int, episodes: int, chunk: int, out, *flags: str) -> list[str]:
    """The benchmark's ``python -m train.dqn`` command line, writing run ``run`` under ``out``."""
    cmd = [sys.executable, "-m", "train.dqn", "--preset", "paper", "--seeds", str(seeds)]
    cmd += ["--episodes", str(episodes), "--chunk-episodes", str(chunk), "--no-reference"]
    return [*cmd, "--no-plot", "--out", str(out), "--name", "run", *flags]


def command_env(root: Path, **extra: str) -> dict:
    """This environment for the command from checkout ``root``: no thread or XLA setting
    of its own, JAX's compilations logged, and ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "XLA_FLAGS")}
    return {**env, "PYTHONPATH": str(root), "JAX_LOG_COMPILES": "1", **extra}


def _compilations(stderr: str) -> dict:
    """Process 0's seconds in XLA compilation, from its ``JAX_LOG_COMPILES`` lines."""
    compiles = [(name, float(sec)) for name, sec in COMPILED.findall(stderr)]
    return {
        "xla_compile_s_process_0": sum(sec for _, sec in compiles),
        "xla_compile_s_over_1s": [[name, sec] for name, sec in compiles if sec > 1.0],
    }


def timed_run(
    seeds: int,
    episodes: int,
    chunk: int,
    extra_env: dict,
    flags: list[str],
    root: Path = ROOT,
    with_counters: bool = False,
) -> dict:
    """Wall seconds of one run of the command, process 0's compilations and chunk ends.

    ``chunk_end_s``: seconds from the start of the command to the end of each chunk (as
    process 0's progress bar reports it), so the difference of two is one chunk's time.
    ``start_up_s``: seconds to process 0's first compilation of the init program (read
    when a block of its stderr arrives, so a little late). ``with_counters`` runs the
    command under ``perf stat`` and adds :func:`counters.derived`.
    """
    env = command_env(root, **extra_env)
    with tempfile.TemporaryDirectory() as out:
        counted = Path(out) / "perf-stat.csv"
        cmd = command(seeds, episodes, chunk, out, *flags)
        cmd = [*counters.prefix(counted), *cmd] if with_counters else cmd
        stolen, start = counters.steal_seconds(), time.perf_counter()
        proc = subprocess.Popen(
            cmd, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        stderr, ends, started = b"", [], None
        while block := proc.stderr.read1(65536):
            now = time.perf_counter() - start
            for match in CHUNK_END.finditer(block):
                ends.append((int(match[1]), now))
            stderr += block
            if started is None and INIT_COMPILE in stderr:
                started = now
        wall = time.perf_counter() - start
        if proc.wait() != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{stderr.decode()[-3000:]}")
        counts = counters.parse(counted.read_text()) if with_counters else None
        stolen = counters.steal_seconds() - stolen
    return {
        "wall_s": wall,
        **_compilations(stderr.decode()),
        "chunk_end_s": [[done, t] for done, t in ends],
        "start_up_s": started,
        **({} if counts is None else counters.derived(counts, wall, stolen)),
    }


def timed_together(count: int, episodes: int, chunk: int) -> dict:
    """Wall seconds of ``count`` one-seed runs of the command started at once.

    Each runs ``--seed k`` under ``PJRT_NPROC=1`` into its own directory and shares
    nothing with the others: every process compiles its own programs, all at once, and
    writes its own files. ``wall_s`` is the last one's exit.
    """
    env = command_env(ROOT, PJRT_NPROC="1")
    with tempfile.TemporaryDirectory() as out:
        procs, logs = [], []
        start = time.perf_counter()
        for k in range(count):
            # Each its own seed into its own directory (the last --name wins).
            flags = ("--seed", str(k), "--no-progress", "--name", f"run{k}")
            cmd = command(1, episodes, chunk, out, *flags)
            logs.append(tempfile.TemporaryFile())
            procs.append(
                subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=logs[-1])
            )
        ends = [None] * count
        while None in ends:
            for k, proc in enumerate(procs):
                if ends[k] is None and proc.poll() is not None:
                    ends[k] = time.perf_counter() - start
            time.sleep(0.01)
        stderr = []
        for proc, log in zip(procs, logs, strict=True):
            log.seek(0)
            stderr.append(log.read().decode())
            if proc.returncode != 0:
                raise SystemExit(f"a one-seed run failed:\n{stderr[-1][-3000:]}")
    return {
        "wall_s": max(ends),
        "wall_s_each_process": ends,
        **_compilations(stderr[0]),
        "chunk_end_s": [],
        "start_up_s": None,
    }


def _revision(checkout: Path) -> str:
    return subprocess.run(
        ["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()


def checkout_root(checkout: Path) -> Path:
    """``--checkout``'s directory, resolved; exits naming the flag if it is no checkout
    of this repository."""
    if not (checkout / "train" / "dqn.py").is_file():
        raise SystemExit(f"--checkout {checkout}: not a checkout of this repository")
    return checkout.resolve()


def _cpu_model() -> str | None:
    """The CPU's model name (Linux), e.g. ``"AMD EPYC"``; ``None`` where it is not known."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else None


def round_order(settings: list, round_index: int) -> list:
    """The settings in the order round ``round_index`` runs them: as given in even rounds,
    reversed in odd ones.

    Interleaved, so that a slow spell of a shared machine falls on every setting rather
    than on one; alternated, so that a steady drift over the rounds does not favour the
    setting that always runs first.
    """
    return list(settings) if round_index % 2 == 0 else list(settings)[::-1]


def _arguments(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--chunk-episodes", type=int, default=50)
    p.add_argument("--skip-one-device", action="store_true")
    p.add_argument("--checkout", type=Path, help="also time the reference from this checkout")
    p.add_argument(
        "--independent",
        action="store_true",
        help="also time --seeds one-seed runs started at once, sharing nothing",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="run the settings this many times, interleaved; each row is the fastest run",
    )
    p.add_argument(
        "--counters",
        action="store_true",
        help="run each command under perf stat: its CPU time, core clock and IPC",
    )
    args = p.parse_args(argv)
    if args.repeats < 1:
        raise SystemExit(f"--repeats {args.repeats} is out of range: allowed an integer >= 1")
    if args.counters and (why := counters.available()) is not None:
        from train.run.errors import fail

        fail(f"--counters: {why}")
    return args


def _settings(args) -> list[tuple]:
    """Each setting's (name, seeds, extra environment, flags, checkout root); an extra
    environment of ``None`` marks the independent runs."""
    settings = [
        ("seeds1_one_thread", 1, {"PJRT_NPROC": "1"}, [], ROOT),
        (f"seeds{args.seeds}_default", args.seeds, {}, [], ROOT),
    ]
    if not args.skip_one_device:
        flags = ["--devices", "1"]
        settings.append((f"seeds{args.seeds}_one_device", args.seeds, {}, flags, ROOT))
    if args.checkout is not None:
        checkout = checkout_root(args.checkout)
        settings.append(("seeds1_one_thread_checkout", 1, {"PJRT_NPROC": "1"}, [], checkout))
        settings.append((f"seeds{args.seeds}_default_checkout", args.seeds, {}, [], checkout))
    if args.independent:
        settings.append((f"seeds{args.seeds}_independent", args.seeds, None, [], ROOT))
    return settings


def _rows(settings, runs: dict, steps: int, repeats: int) -> list[dict]:
    """One row per setting: its fastest run, its every run's walls and its ratios."""
    rows = []
    for name, seeds, *_ in settings:
        fastest = min(runs[name], key=lambda timed: timed["wall_s"])
        row = {"setting": name, "seeds": seeds, "steps_per_s": seeds * steps / fastest["wall_s"]}
        walls = [t["wall_s"] for t in runs[name]]
        rows.append({**row, **fastest, "wall_s_every_run": walls})
        rows[-1]["chunk_end_s_every_run"] = [t["chunk_end_s"] for t in runs[name]]
        rows[-1]["wall_s_median"] = statistics.median(walls)
    for row, (_, _, _, _, root) in zip(rows, settings, strict=True):
        row["ratio_vs_seeds1_one_thread"] = row["steps_per_s"] / rows[0]["steps_per_s"]
        # The same ratio from each setting's median run, less sensitive to one fast run.
        row["ratio_of_medians"] = (
            row["seeds"] * rows[0]["wall_s_median"] / (rows[0]["seeds"] * row["wall_s_median"])
        )
        # Each round against the one-seed run of its checkout in the same round, minutes
        # apart: the machine's drift between rounds cancels.
        ref = "seeds1_one_thread" if root == ROOT else "seeds1_one_thread_checkout"
        if row["setting"] == ref:  # the checkout's reference against this checkout's
            ref = "seeds1_one_thread"
        pairs = list(zip(runs[ref], runs[row["setting"]], strict=True))
        row["ratio_per_round"] = [row["seeds"] * r["wall_s"] / t["wall_s"] for r, t in pairs]
        refs = [r["wall_s"] for r, _ in pairs]
        walls = [t["wall_s"] for _, t in pairs]
        row["ratio_of_totals"] = rounds.ratio_of_totals(refs, walls, row["seeds"])
        row["ratio_median_of_rounds"] = statistics.median(row["ratio_per_round"])
        if repeats > 1:
            interval = rounds.bootstrap_interval(refs, walls, row["seeds"])
            row["ratio_of_totals_ci95"] = list(interval)
        if all("clock_ghz" in timed for timed in pairs[0]):
            row.update(_counter_ratios(pairs))
    return rows


def _counter_ratios(pairs) -> dict:
    """Each round's clock and IPC against the reference run of the same round, and the
    medians of the setting's counters."""
    clock = [t["clock_ghz"] / r["clock_ghz"] for r, t in pairs]
    ipc = [t["ipc"] / r["ipc"] for r, t in pairs]
    runs = [t for _, t in pairs]
    return {
        "clock_ghz_median": statistics.median(t["clock_ghz"] for t in runs),
        "steal_s_median": statistics.median(t["steal_s"] for t in runs),
        "cores_used_median": statistics.median(t["cores_used"] for t in runs),
        "ipc_median": statistics.median(t["ipc"] for t in runs),
        "clock_ratio_per_round": clock,
        "clock_ratio_median": statistics.median(clock),
        "ipc_ratio_median": statistics.median(ipc),
        "counters_every_run": [{k: t[k] for k in counters.FIELDS} for t in runs],
    }


def main(argv=None) -> dict:
    args = _arguments(argv)
    steps = 2000 * args.episodes
    settings = _settings(args)
    runs = {name: [] for name, *_ in settings}
    for round_index in range(args.repeats):
        for name, seeds, extra_env, flags, root in round_order(settings, round_index):
            if extra_env is None:  # the independent runs
                timed = timed_together(seeds, args.episodes, args.chunk_episodes)
            else:
                timed = timed_run(
                    seeds, args.episodes, args.chunk_episodes, extra_env, flags, root, args.counters
                )
            runs[name].append(timed)
    rows = _rows(settings, runs, steps, args.repeats)
    import jax

    report = {
        "benchmark": "cores_throughput",
        "command": "python -m train.dqn --preset paper --episodes "
        f"{args.episodes} --chunk-episodes {args.chunk_episodes} --no-reference --no-plot",
        "cores": len(os.sched_getaffinity(0)),
        "cpu": _cpu_model(),
        "jax": jax.__version__,
        "repeats": args.repeats,
        "counters": args.counters,
        "revision": _revision(ROOT),
        "checkout_revision": _revision(args.checkout) if args.checkout else None,
        "results": rows,
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
