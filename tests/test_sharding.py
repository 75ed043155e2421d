"""Seeds sharded over host devices and over processes give the unsharded run's numbers, bit for bit.

Device counts are fixed when jax starts, so each check runs in a fresh subprocess
(``--xla_force_host_platform_device_count=2``, or two ``jax.distributed`` processes
on 127.0.0.1).
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from tests import processes
from train import dqn as cli
from train.run import sharding, workers

ROOT = Path(__file__).resolve().parents[1]


def _env(**extra):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


TWO_DEVICES = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    from train.run import driver, io, sharding
    from train.config import preset

    out = sys.argv[1]
    assert jax.device_count() == 2, jax.devices()
    cfg = preset(
        "tiny", num_episodes=4, chunk_episodes=2, optimizer="adam_dense",
        env_overrides={"episode_length": 20},
    )
    mesh = sharding.seed_mesh("all")
    report = {}
    # Dense Adam (tests/options.py); the default placement test runs the lazy optimiser.
    for seeds in (4,):  # two seeds per device, each computed in its own call
        plain_carry, plain = driver.run(cfg, f"{out}/plain{seeds}", seeds, progress=False)
        carry, metrics = driver.run(cfg, f"{out}/shard{seeds}", seeds, progress=False, mesh=mesh)
        report[f"devices_{seeds}"] = sorted(
            d.id for d in carry.params["params"]["input"]["kernel"].sharding.device_set
        )
        a = io.tree_to_arrays(sharding.to_host(plain_carry))
        b = io.tree_to_arrays(sharding.to_host(carry))
        report[f"carry_equal_{seeds}"] = all(np.array_equal(a[k], b[k]) for k in a)
        report[f"metrics_equal_{seeds}"] = all(np.array_equal(plain[k], metrics[k]) for k in plain)
    # Start sharded, stop after one chunk, resume unsharded: still the same run.
    driver.run(cfg, f"{out}/switch", 4, progress=False, mesh=mesh, stop_after_chunks=1)
    resumed = driver.resume(f"{out}/switch", progress=False)[1]
    plain = io.load_npz(f"{out}/plain4/metrics.npz")
    report["resume_equal"] = all(np.array_equal(plain[k], resumed[k]) for k in plain)
    print(json.dumps(report))
    """
)


def test_two_host_devices_give_the_unsharded_numbers(tmp_path):
    env = _env(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = subprocess.run(
        [sys.executable, "-c", TWO_DEVICES, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["devices_4"] == [0, 1]
    assert {k: v for k, v in report.items() if not k.startswith("devices")} == {
        "carry_equal_4": True,
        "metrics_equal_4": True,
        "resume_equal": True,
    }


def test_two_processes_and_the_default_placement_give_one_processs_numbers(tmp_path):
    common = [sys.executable, "-m", "train.dqn", "--preset", "tiny", "--seeds", "2"]
    common += ["--episodes", "4", "--chunk-episodes", "2", "--episode-length", "20"]
    common += ["--no-reference", "--out", str(tmp_path)]
    common += ["--no-plot", "--no-progress"]
    # The default placement is a single-threaded worker per core: on two cores or more it
    # is two jax.distributed processes, each the same command with --process-id k, so it
    # tests the multi-process path itself. On one core the processes are started by hand.
    num_workers = min(workers.cores(), 2)
    placed = "default" if num_workers == 2 else "multi"
    if placed == "multi":
        address = processes.local_address()
        flags = ["--name", "multi", "--coordinator", address, "--num-processes", "2"]
        processes.run_together(
            [[*common, *flags, "--process-id", str(i)] for i in range(2)], _env()
        )
    if placed == "default":
        temp = tmp_path.parent / f"{tmp_path.name}-temp"
        temp.mkdir()
        env = _env(TMPDIR=str(temp))
        env.pop("JAX_PLATFORMS")
        env.pop("PJRT_NPROC", None)
        done = subprocess.run(
            [*common, "--name", "default"], env=env, capture_output=True, text=True, cwd=ROOT
        )
        assert done.returncode == 0, done.stderr[-3000:]
        # The directory the processes shared their compilations through
        # (train.run.compile_share, tests/test_compile_share.py) is gone.
        assert not list(temp.glob("jaxuav-compile-*"))
    # The reference in this interpreter (its backend has started, so one process): the
    # same program as process 0's, which the suite's compilation cache then holds.
    cli.main([*common[3:], "--name", "single", "--devices", "1"])
    manifest = json.loads((tmp_path / placed / "manifest.json").read_text())
    assert manifest["placement"] == {"devices": 2, "processes": 2}
    assert manifest["finished"]
    if placed == "default":
        assert manifest["seeds_per_call"] == 1
    single = json.loads((tmp_path / "single" / "manifest.json").read_text())
    assert single["placement"] == {"devices": 1, "processes": 1}
    for name in ("metrics.npz", "checkpoint.npz"):
        alone = np.load(tmp_path / "single" / name)
        other = np.load(tmp_path / placed / name)
        assert other.files == alone.files
        for k in other.files:
            np.testing.assert_array_equal(other[k], alone[k], err_msg=f"{placed}/{name}:{k}")
    # Process 1 computed half the seeds but wrote nothing of its own.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([placed, "single"])


def test_placement_errors_name_the_field_and_the_range():
    mesh = sharding.seed_mesh(1)
    assert mesh.size == 1
    with pytest.raises(ValueError, match=r"--devices 5 is out of range: allowed 'all' or 1\.\.1"):
        sharding.seed_mesh(5)

    class TwoDevices:
        size = 2

    with pytest.raises(ValueError, match="seeds=3 is out of range: allowed a multiple of the 2"):
        sharding.check_seeds(3, TwoDevices())
    with pytest.raises(ValueError, match=r"process_id=2 is out of range: allowed \[0, 1\]"):
        sharding.initialize("127.0.0.1:1234", 2, 2)
    with pytest.raises(ValueError, match="coordinator_address"):
        sharding.initialize("localhost", 2, 0)


def test_cli_refuses_partial_process_flags(tmp_path, capsys):
    from train.dqn import main

    for flags, message in (
        (["--coordinator", "127.0.0.1:1"], "go together"),
        (["--devices", "9"], "--devices 9 is out of range"),
        (["--stop-after-chunks", "0"], "stop_after_chunks=0 is out of range"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(["--preset", "tiny", *flags, "--out", str(tmp_path)])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before a run directory was made


def test_worker_count_is_the_largest_divisor_of_the_seeds_that_fits_the_cores():
    assert workers.worker_count(2, 2) == 2
    assert workers.worker_count(8, 2) == 2
    assert workers.worker_count(3, 2) == 1
    assert workers.worker_count(6, 4) == 3
    assert workers.worker_count(1, 16) == 1
    with pytest.raises(ValueError, match="num_seeds"):
        workers.worker_count(0, 2)


def test_per_device_hands_its_function_single_device_arrays():
    # A jitted op's output on a one-device mesh keeps the mesh's sharding on its shard;
    # a chunk program fed that on its first call and plain shards later compiled twice.
    mesh = sharding.seed_mesh(1)
    copied = jax.numpy.copy(sharding.place(np.zeros((2, 3), np.float32), mesh))
    seen = []

    def fn(tree):
        seen.append(tree.sharding)
        return tree + 1

    out = sharding.per_device(fn, mesh, copied)
    out = sharding.per_device(fn, mesh, out)
    single = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    assert seen == [single, single]
    np.testing.assert_array_equal(np.asarray(out), 2.0)
