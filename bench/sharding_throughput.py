"""Steps/s of 8 seeds on one host device against the same seeds sharded over two.

Every variant runs in its own subprocess started with
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (so the only difference is
the mesh), under both thread settings: XLA's default pool and ``PJRT_NPROC=1``.
The parent prints one JSON report with each variant's steps/s and the ratio of
two devices to one measured in the same run, for dense Adam and ``sparse_adam``.

    python bench/sharding_throughput.py --seeds 8 --episode-length 100 --repeats 3

Steps/s = seeds x environment steps / best wall time of one compiled chunk
(``--episode-length`` steps of the paper configuration), compile excluded.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(devices: int, optimizer: str, seeds: int, episode_length: int, repeats: int) -> dict:
    from chunk_timing import chunk_times

    from train.config import preset
    from train.run import sharding

    cfg = preset(
        "paper",
        num_episodes=1,
        chunk_episodes=1,
        optimizer=optimizer,
        env_overrides={"episode_length": episode_length},
    )
    mesh = sharding.seed_mesh(devices) if devices > 1 else None
    times = chunk_times(cfg, seeds, repeats, mesh)
    return {
        "devices": devices,
        "optimizer": optimizer,
        "seeds": seeds,
        "steps_per_s": seeds * episode_length / min(times),
        "times_s": times,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--episode-length", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--optimizers", nargs="+", default=["adam", "sparse_adam"])
    p.add_argument("--child", nargs=2, metavar=("DEVICES", "OPTIMIZER"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        result = measure(
            int(args.child[0]), args.child[1], args.seeds, args.episode_length, args.repeats
        )
        print(json.dumps(result))
        return
    report = []
    for threads in ("default", "PJRT_NPROC=1"):
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        env["PYTHONPATH"] = str(ROOT)
        env.pop("PJRT_NPROC", None)
        if threads != "default":
            env["PJRT_NPROC"] = "1"
        for optimizer in args.optimizers:
            results = {}
            for devices in (1, 2):
                cmd = [sys.executable, __file__, "--child", str(devices), optimizer]
                cmd += ["--seeds", str(args.seeds), "--episode-length", str(args.episode_length)]
                cmd += ["--repeats", str(args.repeats)]
                out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                results[devices] = json.loads(out.stdout.strip().splitlines()[-1])
            row = {
                "threads": threads,
                "optimizer": optimizer,
                "seeds": args.seeds,
                "one_device_steps_per_s": results[1]["steps_per_s"],
                "two_devices_steps_per_s": results[2]["steps_per_s"],
                "ratio_two_to_one": results[2]["steps_per_s"] / results[1]["steps_per_s"],
            }
            print(json.dumps(row), file=sys.stderr)
            report.append(row)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
