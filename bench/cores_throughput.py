"""End-to-end throughput of `python -m train.dqn` with one seed and with several.

Runs the command of docs/benchmarks.md ("Both cores") in a fresh process per setting
and prints JSON with steps/s = seeds x episodes x steps per episode / wall time, and the
seconds process 0 spent in XLA compilation (``JAX_LOG_COMPILES``):

* ``seeds1_one_thread``: ``--seeds 1`` under ``PJRT_NPROC=1`` (the reference);
* ``seedsS_default``: ``--seeds S`` with the default placement (one single-threaded
  CPU device per core, :func:`train.sharding.use_cores`);
* ``seedsS_one_device``: ``--seeds S --devices 1`` with XLA's default thread pool (how
  ``train.dqn`` ran before it used the cores by default).

    python bench/cores_throughput.py                  # paper preset, 100 episodes, S = 2
    python bench/cores_throughput.py --seeds 8 --episodes 50
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


COMPILED = re.compile(r"Finished XLA compilation of .* in ([0-9.]+) sec")


def timed_run(
    seeds: int, episodes: int, chunk: int, extra_env: dict, flags: list[str]
) -> tuple[float, float]:
    """``(wall s, XLA compile s of process 0)`` of one run of the command."""
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "XLA_FLAGS")}
    env.update(extra_env, PYTHONPATH=str(ROOT), JAX_LOG_COMPILES="1")
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "train.dqn", "--preset", "paper", "--seeds", str(seeds)]
        cmd += ["--episodes", str(episodes), "--chunk-episodes", str(chunk), "--no-reference"]
        cmd += ["--no-plot", "--no-progress", "--out", out, "--name", "run", *flags]
        start = time.perf_counter()
        done = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - start
    return wall, sum(float(s) for s in COMPILED.findall(done.stderr))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--chunk-episodes", type=int, default=50)
    p.add_argument("--skip-one-device", action="store_true")
    args = p.parse_args(argv)
    steps = 2000 * args.episodes
    settings = [
        ("seeds1_one_thread", 1, {"PJRT_NPROC": "1"}, []),
        (f"seeds{args.seeds}_default", args.seeds, {}, []),
    ]
    if not args.skip_one_device:
        settings.append((f"seeds{args.seeds}_one_device", args.seeds, {}, ["--devices", "1"]))
    rows = []
    for name, seeds, extra_env, flags in settings:
        wall, compile_s = timed_run(seeds, args.episodes, args.chunk_episodes, extra_env, flags)
        rows.append(
            {
                "setting": name,
                "seeds": seeds,
                "wall_s": wall,
                "steps_per_s": seeds * steps / wall,
                "xla_compile_s_process_0": compile_s,
            }
        )
    for row in rows:
        row["ratio_vs_seeds1_one_thread"] = row["steps_per_s"] / rows[0]["steps_per_s"]
    import jax

    report = {
        "benchmark": "cores_throughput",
        "command": "python -m train.dqn --preset paper --episodes "
        f"{args.episodes} --chunk-episodes {args.chunk_episodes} --no-reference --no-plot",
        "cores": len(os.sched_getaffinity(0)),
        "jax": jax.__version__,
        "results": rows,
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
