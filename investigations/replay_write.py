"""What the replay memory's write costs a training step: one slot in place, or a masked select.

The trainer writes each step's transition into one slot of the ring
(:func:`train.algos.replay.add` with the slot from its step number). The earlier write was a
masked select over the whole memory, ``capacity × transition size`` per step: little for
the paper's 1000 one-hot indices, most of the step for ``tuned``'s 10 000 feature
vectors. This times the steady-state chunk (``bench/chunk_timing.py``; 1 seed, one
process per measurement, ``--processes`` processes per write, interleaved, and the
median of their best chunks reported: one process of this machine can run 15 % slower
than the next) with each write, for each configuration:

* ``paper``: the paper preset (one-hot index, memory 1000);
* ``tuned``: ``--preset tuned`` (features, memory 10 000), 2 drones × 2 users;
* ``tuned_3x6x4``: ``tuned`` on the panel's 3 drones × 6 users × 4 pilots (drop 19).

    PJRT_NPROC=1 python investigations/replay_write.py --processes 3 --out results/bench/replay_write.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))  # chunk_timing
from report import emit  # noqa: E402

CONFIGS = ("paper", "tuned", "tuned_3x6x4")
WRITES = ("slot", "masked")


def config_of(name: str, steps: int):
    """The configuration ``name``, its chunk about ``steps`` environment steps long."""
    from train.config import preset

    if name == "paper":
        return preset("paper", num_episodes=max(1, steps // 2000), chunk_episodes=1)
    overrides = {"num_uavs": 3, "num_users": 6, "num_pilots": 4} if name != "tuned" else {}
    tuned = preset("tuned", users_seed=19 if overrides else 0, env_overrides=overrides)
    chunk = max(1, steps // tuned.steps_per_episode)
    return preset(
        "tuned",
        users_seed=tuned.users_seed,
        env_overrides=overrides,
        num_episodes=chunk,
        chunk_episodes=chunk,
    )


def child(name: str, write: str, steps: int, repeats: int) -> dict:
    """µs per step of one steady chunk of ``name`` with the ``write`` replay write."""
    from chunk_timing import chunk_times

    import train.algos.replay

    if write == "masked":  # this process only: the write without the trainer's slot
        add = train.algos.replay.add
        train.algos.replay.add = lambda memory, transition, slot=None: add(memory, transition)
    config = config_of(name, steps)
    best = min(chunk_times(config, 1, repeats))
    played = config.chunk_episodes * config.steps_per_episode
    return {"config": name, "write": write, "us_per_step": best / played * 1e6}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", nargs="+", choices=CONFIGS, default=list(CONFIGS))
    p.add_argument("--steps", type=int, default=4000, help="environment steps per timed chunk")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--processes", type=int, default=1, help="processes per measurement")
    p.add_argument("--out", type=Path)
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(*args.child, args.steps, args.repeats)))
        return {}
    import jax

    rows = []
    for name in args.configs:
        per_process = {write: [] for write in WRITES}
        for _ in range(args.processes):
            for write in WRITES:
                cmd = [sys.executable, __file__, "--child", name, write]
                cmd += ["--steps", str(args.steps), "--repeats", str(args.repeats)]
                out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
                per_process[write].append(json.loads(out.strip().splitlines()[-1])["us_per_step"])
        for write, times in per_process.items():
            median = float(np.median(times))
            rows.append({"config": name, "write": write, "us_per_step": median, "runs": times})
    for row in rows:
        masked = next(r for r in rows if r["config"] == row["config"] and r["write"] == "masked")
        row["speedup_vs_masked"] = masked["us_per_step"] / row["us_per_step"]
    report = {
        "command": "PJRT_NPROC=1 python investigations/replay_write.py "
        + " ".join(argv or sys.argv[1:]),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "results": rows,
    }
    return emit(report, args.out)


if __name__ == "__main__":
    main()
