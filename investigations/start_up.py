"""Seconds until every process of the both-cores command is training, over several runs.

    python investigations/start_up.py --repeats 6                      # one seed, two seeds
    python investigations/start_up.py --repeats 6 --checkout /tmp/before

Runs the command of docs/benchmarks.md ("Both cores") with ``--seeds 1`` under
``PJRT_NPROC=1`` and with ``--seeds 2`` and the default placement, interleaved, each
with :mod:`timeline`'s ``sitecustomize``, and stops each run as soon as every process
has dispatched its first chunk (the first gather follows that call at once). Start-up
is what a run spends before its first chunk: the interpreters, JAX's import, the
distributed runtime, tracing, compiling or loading each program and the init. The
rest of a run is the same code in every checkout, so this is how a change to the
start-up is measured without the drift of a whole run. ``--checkout DIR`` adds the
two-seed command run from another checkout to the interleaving.

Prints JSON: for each setting every run's start-up and their median, and
``placement_cost_s``, the two-seed median less the one-seed median.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import signal
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from cores_throughput import _cpu_model, _revision, checkout_root, command
from timeline import recorded

ROOT = Path(__file__).resolve().parents[1]

#: A run that is not training after this long is reported as failed.
LIMIT_S = 300.0


def start_up(seeds: int, root: Path) -> float:
    """Seconds from the command's start until each of its processes dispatched a chunk."""
    with tempfile.TemporaryDirectory() as scratch:
        cmd, env, events = recorded(seeds, 100, 50, root, Path(scratch))
        log = Path(scratch) / "stderr"
        with log.open("w") as stderr:
            start = time.time()
            run = subprocess.Popen(
                cmd,
                cwd=root,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=stderr,
                start_new_session=True,  # the workers too are stopped with it
            )
            try:
                training = _wait_until_training(events, seeds, run, start)
            finally:
                os.killpg(run.pid, signal.SIGKILL)
                run.wait()
        if training is None:
            raise SystemExit(f"{' '.join(cmd)} did not start training:\n{log.read_text()[-3000:]}")
        return round(training - start, 4)


def _wait_until_training(events: Path, processes: int, run, start: float) -> float | None:
    """When the last of ``processes`` logged its first gather; ``None`` if it never did."""
    while run.poll() is None and time.time() - start < LIMIT_S:
        firsts = []
        for path in events.iterdir():  # a line still being written lacks the event
            gathers = [
                line for line in path.read_text().splitlines() if line.endswith(" to_host start")
            ]
            firsts += [float(gathers[0].split()[0])] if gathers else []
        if len(firsts) == processes:
            return max(firsts)
        time.sleep(0.05)
    return None


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=6)
    p.add_argument("--checkout", type=Path, help="also run --seeds 2 from this checkout")
    args = p.parse_args(argv)
    if args.repeats < 1:
        raise SystemExit(f"--repeats {args.repeats}: allowed >= 1")
    settings = {"seeds1_one_thread": (1, ROOT), "seeds2_default": (2, ROOT)}
    if args.checkout is not None:
        settings["seeds2_default_checkout"] = (2, checkout_root(args.checkout))
    runs = {name: [] for name in settings}
    for _ in range(args.repeats):
        for name, (seeds, root) in settings.items():
            runs[name].append(start_up(seeds, root))
            time.sleep(1.0)  # the killed processes' memory is given back
    report = {
        "benchmark": "start_up",
        "command": "python -m " + " ".join(command(2, 100, 50, "OUT")[2:]),
        "cpu": _cpu_model(),
        "jax": importlib.metadata.version("jax"),
        "repeats": args.repeats,
        "revisions": {},
    }
    for name, (_, root) in settings.items():
        report["revisions"][name] = _revision(root)
        report[name] = {"start_up_s": runs[name], "median_s": statistics.median(runs[name])}
    report["placement_cost_s"] = round(
        report["seeds2_default"]["median_s"] - report["seeds1_one_thread"]["median_s"], 4
    )
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
