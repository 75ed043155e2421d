"""How much two busy cores give over one, for the same work in two processes.

    python investigations/core_scaling.py [--workloads python numpy anchor ours] [--repeats 7]

For each workload, one process pinned to core 0 times it alone; then one process pinned
to each core time it at the same moment (each warms up, compiles, then waits at a
barrier until every process is ready). The scaling is the summed rate of the concurrent
processes over the lone rate: 2.0 means the cores do not slow each other down. Every
process runs one XLA thread (``PJRT_NPROC=1``). Workloads:

* ``python``: a pure-Python integer loop (no memory traffic to speak of);
* ``numpy``: small matrix products, ``[10, 500] × [500, 12]``, the paper step's size;
* ``anchor``: the minimal single-agent DQN of ``bench/anchor_dqn.py``;
* ``ours``: the paper step in its steady state (``bench/train_throughput.py``'s ``ours``).

This is the ceiling any multi-process placement of ``train.dqn --seeds 2`` can reach on the
machine, measured with work that shares nothing between the processes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
WORKLOADS = ("python", "numpy", "anchor", "ours")


def _python_work():
    def work():
        x = 1
        for _ in range(2_000_000):
            x = (x * 1103515245 + 12345) & 0xFFFFFFFF
        return x

    return work, 2_000_000


def _numpy_work():
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = rng.random((10, 500), np.float32), rng.random((500, 12), np.float32)

    def work():
        for _ in range(20_000):
            a @ b

    return work, 20_000


def _trainer_work(variant: str, length: int):
    sys.path.insert(0, str(HERE.parent / "bench"))  # bench/train_throughput.py
    from train_throughput import prepare_variant

    play, _ = prepare_variant(variant, 1, length)
    return play, length


def child(workload: str, barrier: Path, index: int, repeats: int) -> dict:
    os.sched_setaffinity(0, {index})
    if workload == "python":
        work, units = _python_work()
    elif workload == "numpy":
        work, units = _numpy_work()
    else:
        work, units = _trainer_work(workload, 2000)
    work()  # warm-up
    (barrier / f"ready-{index}").touch()
    while not (barrier / "go").exists():
        time.sleep(0.005)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    times.sort()
    return {"index": index, "units_per_s": units / times[len(times) // 2]}


def together(workload: str, cores: list[int], repeats: int) -> list[dict]:
    """Every core's median rate, the processes timed at the same moment."""
    env = dict(os.environ, PJRT_NPROC="1")
    with tempfile.TemporaryDirectory() as barrier:
        procs = [
            subprocess.Popen(
                [sys.executable, __file__, "--child", workload, "--barrier", barrier]
                + ["--index", str(core), "--repeats", str(repeats)],
                env=env,
                stdout=subprocess.PIPE,
                text=True,
            )
            for core in cores
        ]
        while not all((Path(barrier) / f"ready-{c}").exists() for c in cores):
            if any(p.poll() not in (None, 0) for p in procs):
                raise RuntimeError(f"a {workload} process failed")
            time.sleep(0.01)
        (Path(barrier) / "go").touch()
        return [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workloads", nargs="+", choices=WORKLOADS, default=list(WORKLOADS))
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--child", choices=WORKLOADS, help=argparse.SUPPRESS)
    p.add_argument("--barrier", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--index", type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.barrier, args.index, args.repeats)))
        return {}
    cores = sorted(os.sched_getaffinity(0))[:2]
    out = {"cores": cores, "repeats": args.repeats, "workloads": {}}
    for workload in args.workloads:
        alone = together(workload, cores[:1], args.repeats)[0]["units_per_s"]
        both = [r["units_per_s"] for r in together(workload, cores, args.repeats)]
        out["workloads"][workload] = {
            "alone_units_per_s": alone,
            "together_units_per_s": both,
            "scaling": sum(both) / alone,
        }
        print(f"{workload}: {sum(both) / alone:.2f}x with {len(cores)} cores", file=sys.stderr)
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
