"""The default placement's workers: which command lines get them, and a refused run stops them.

The bit-identity of a run on two workers is tests/test_sharding.py's.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from train.run import workers

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def on_cpu(monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setattr(workers, "_accelerator_installed", lambda: False)


def test_the_placement_reads_the_seeds_and_nothing_else(on_cpu, tmp_path):
    assert workers.planned_seeds(["--seeds", "8"]) == 8
    assert workers.planned_seeds(["--seeds=2", "--episodes", "3"]) == 2
    assert workers.planned_seeds(["--preset", "tiny"]) == 1
    # --seed is the base seed, never an abbreviation of --seeds.
    assert workers.planned_seeds(["--seed", "4"]) == 1
    assert workers.planned_seeds(["--seeds", "two"]) is None  # the command's parser reports it
    assert workers.planned_seeds(["--seeds", "2", "--help"]) is None
    for flag in ("--devices", "--coordinator", "--num-processes", "--process-id"):
        assert workers.planned_seeds(["--seeds", "2", flag, "1"]) is None
    (tmp_path / "manifest.json").write_text(json.dumps({"num_seeds": 4}))
    assert workers.planned_seeds(["--resume", str(tmp_path)]) == 4
    assert workers.planned_seeds(["--resume", str(tmp_path / "missing")]) is None


def test_no_workers_off_the_cpu(monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    assert workers.planned_seeds(["--seeds", "2"]) is None
    assert workers.start(["--seeds", "2"], None) is None


def _processes_naming(token: str) -> list[str]:
    """Command lines of the running processes that contain ``token`` (Linux ``/proc``)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, UnicodeDecodeError):
            continue
        if token in cmdline:
            found.append(cmdline)
    return found


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc")
def test_a_refused_run_stops_the_workers_it_started_and_writes_nothing(tmp_path_factory):
    if workers.cores() < 2:
        pytest.skip("one core: the command starts no workers")
    tmp_path, temp = tmp_path_factory.mktemp("out"), tmp_path_factory.mktemp("temp")
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(temp))
    for name in ("JAX_PLATFORMS", "PJRT_NPROC", "XLA_FLAGS"):
        env.pop(name, None)
    token = f"refused-{os.getpid()}"
    cmd = [sys.executable, "-m", "train.dqn", "--preset", "tiny", "--seeds", "2"]
    cmd += ["--episodes", "0", "--out", str(tmp_path), "--name", token]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "num_episodes=0 is out of range" in lines[0], done.stderr
    assert not any(tmp_path.iterdir())
    assert _processes_naming(token) == []  # the worker it started is gone, not orphaned
    assert not list(temp.glob("jaxuav-compile-*"))  # and so is the directory it made


_LEAVING = """
import sys, jax
from train.run import workers
index = {"worker": 1, "process": 0}.get(sys.argv[1])
if index is not None:  # process `index` of a two-process run
    jax.process_count, jax.process_index = (lambda: 2), (lambda: index)
jax.distributed.shutdown = lambda: sys.stdout.write("barrier ")
sys.stdout.write("log ")  # block-buffered: lost if the worker left without a flush
workers.leave_if_placed_worker()
sys.stdout.write("teardown")
"""


@pytest.mark.parametrize("process", ["worker", "process 0", "not placed"])
def test_only_a_placed_worker_leaves_early_and_flushes_its_log(process):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    env.pop("PYTHONUNBUFFERED", None)
    env.pop(workers.SHARE_DIR_ENV, None)
    if process != "not placed":
        env[workers.SHARE_DIR_ENV] = "/nonexistent"  # only its presence is read
    cmd = [sys.executable, "-c", _LEAVING, process.split()[0]]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    # A worker waits at process 0's barrier, then exits without running what follows.
    assert done.stdout == ("log barrier " if process == "worker" else "log teardown")
