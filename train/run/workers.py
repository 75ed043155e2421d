"""The default placement of ``python -m train.dqn`` on a CPU: one worker process per core.

A scan-compiled training step on a CPU is bound by per-op cost; XLA's thread pool
slows such loops down and several CPU devices in one process run one after another,
so one process per core, each with one XLA thread (``PJRT_NPROC=1``), is what uses
the cores (docs/benchmarks.md, "Both cores"). The command becomes process 0 of a
``jax.distributed`` run on 127.0.0.1 and starts the others: the same command with
``--process-id k``.

This module imports no JAX, so that the command can start its workers before it
imports JAX itself: starting the interpreter and importing JAX takes seconds, and the
workers then do it at the same time as process 0 instead of after it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

#: ``train.run.compile_share.ENV_DIR`` (this module imports no JAX).
SHARE_DIR_ENV = "JAXUAV_COMPILE_SHARE_DIR"


def cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def worker_count(num_seeds: int, num_cores: int) -> int:
    """Single-threaded worker processes for a run: the largest divisor of ``num_seeds``
    that is at most ``num_cores`` (every worker holds the same number of seeds)."""
    if num_seeds < 1 or num_cores < 1:
        raise ValueError(f"num_seeds={num_seeds}, num_cores={num_cores}: allowed >= 1")
    return max(d for d in range(1, min(num_cores, num_seeds) + 1) if num_seeds % d == 0)


@dataclasses.dataclass
class Placement:
    """The workers of a run: ``processes[k - 1]`` is process ``k`` of ``count``.

    ``logs`` hold each worker's stderr, shown only if it fails. ``share_dir`` is the
    directory the processes share their compilations through (:mod:`train.run.compile_share`);
    the placement made it and removes it.
    """

    address: str
    count: int
    processes: list = dataclasses.field(default_factory=list)
    logs: list = dataclasses.field(default_factory=list)
    share_dir: str | None = None

    def stop(self) -> None:
        """Stop the workers (a run that failed or was refused) and close their logs."""
        for process in self.processes:
            process.terminate()
        for process in self.processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:  # it did not take SIGTERM: not left running
                process.kill()
                process.wait()
        self.close()

    def close(self) -> None:
        """Close the logs and remove the share directory (call once the workers are gone)."""
        for log in self.logs:
            log.close()
        if self.share_dir is not None:
            shutil.rmtree(self.share_dir, ignore_errors=True)
            if os.environ.get(SHARE_DIR_ENV) == self.share_dir:
                del os.environ[SHARE_DIR_ENV]
            self.share_dir = None


def _placement_parser() -> argparse.ArgumentParser:
    """The few flags the placement depends on (the command's parser checks them all)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--seed")  # so that --seed is never read as --seeds
    p.add_argument("--resume")
    for flag in ("--devices", "--coordinator", "--num-processes", "--process-id"):
        p.add_argument(flag)
    p.add_argument("-h", "--help", action="store_true")
    return p


def seeds_to_place(seeds, resume, placement_flags=()) -> int | None:
    """The seed count to place on the cores, or ``None`` where the default does not apply.

    ``None`` where a placement flag is given, where the backend is not a CPU, or where a
    resumed run's manifest cannot be read (the command's own checks then report it).
    """
    if any(v is not None for v in placement_flags):
        return None
    if os.environ.get("JAX_PLATFORMS", "cpu") != "cpu" or _accelerator_installed():
        return None
    if resume is not None:
        try:
            manifest = json.loads((Path(resume) / "manifest.json").read_text())
        except (OSError, ValueError):
            return None
        seeds = manifest.get("num_seeds") if isinstance(manifest, dict) else None
    return seeds if isinstance(seeds, int) and seeds >= 1 else None


def planned_seeds(argv: list[str]) -> int | None:
    """:func:`seeds_to_place` read from the command line without the command's parser
    (``None`` for ``--help`` and where the few flags it reads do not parse)."""
    try:
        args, _ = _placement_parser().parse_known_args(argv)
    except (SystemExit, argparse.ArgumentError):
        return None
    if args.help:
        return None
    placed = (args.devices, args.coordinator, args.num_processes, args.process_id)
    return seeds_to_place(args.seeds, args.resume, placed)


def start(argv: list[str], num_seeds: int | None) -> Placement | None:
    """Start the workers of ``python -m train.dqn argv`` for ``num_seeds`` seeds.

    ``None`` (nothing started) if one process serves: ``num_seeds`` is ``None`` or has
    no divisor in ``2 .. cores()``. Sets ``PJRT_NPROC=1`` (unless given) and the
    directory of the shared compilations (:data:`SHARE_DIR_ENV`) for this process and
    the workers; call it before JAX starts a backend.
    """
    if num_seeds is None:
        return None
    os.environ.setdefault("PJRT_NPROC", "1")
    count = worker_count(num_seeds, cores())
    if count == 1:
        return None
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        placement = Placement(f"127.0.0.1:{s.getsockname()[1]}", count)
    placement.share_dir = tempfile.mkdtemp(prefix="jaxuav-compile-")
    os.environ[SHARE_DIR_ENV] = placement.share_dir
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    common = [sys.executable, "-m", "train.dqn", *argv, "--no-progress", "--no-plot"]
    common += ["--coordinator", placement.address, "--num-processes", str(count)]
    for k in range(1, count):
        log = tempfile.TemporaryFile(mode="w+")  # shown only if the worker fails
        cmd = [*common, "--process-id", str(k)]
        placement.processes.append(
            subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log)
        )
        placement.logs.append(log)
    return placement


def leave_if_placed_worker() -> None:
    """End a worker of the default placement whose run succeeded, without its teardown.

    Call it once ``main`` has returned. Process 0 waits for its workers' exit status
    before it exits, and a worker's interpreter teardown (JAX's buffers, threads and
    modules) took about half a second after the run's last barrier. The worker wrote
    nothing but its log, which is flushed here. Process 0, a process started by hand
    with ``--coordinator`` and a worker whose run failed exit as usual.
    """
    if os.environ.get(SHARE_DIR_ENV) is None:
        return
    import jax  # only a placed worker, which has imported it, gets here

    if jax.process_count() < 2 or jax.process_index() == 0:
        return
    jax.distributed.shutdown()  # the barrier process 0 waits at before it exits
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _accelerator_installed() -> bool:
    """Whether a JAX GPU or TPU plugin is installed (then the default backend is not the CPU)."""
    import importlib.metadata

    names = (d.metadata["Name"] or "" for d in importlib.metadata.distributions())
    prefixes = ("jax-cuda", "jax_cuda", "jax-rocm", "jax_rocm", "libtpu")
    return any(n.lower().startswith(prefixes) for n in names)
