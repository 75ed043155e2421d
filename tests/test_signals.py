"""Ctrl-C and SIGTERM stop a run at once, its workers too, and leave it resumable (130 / 143)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.options import DENSE_ADAM
from train import dqn
from train.run import metrics_log

REPO = Path(__file__).resolve().parents[1]
# Long enough that the signal always arrives before the end (it is sent after chunk 1).
ARGV = [
    "--preset",
    "tiny",
    "--episodes",
    "4000",
    "--chunk-episodes",
    "1",
    "--episode-length",
    "100",
]
ARGV += ["--no-reference", "--no-plot", "--no-progress", *DENSE_ADAM]


def start(out: Path, *extra, **env_extra) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "train.dqn", *ARGV, "--out", str(out), "--name", "r", *extra]
    env = dict(os.environ, PJRT_NPROC="1", **env_extra)
    return subprocess.Popen(
        cmd, cwd=REPO, env=env, stderr=subprocess.PIPE, text=True, start_new_session=True
    )


def wait_for(path: Path, process: subprocess.Popen, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < end, f"{path} did not appear"
        time.sleep(0.05)


def stopped(process: subprocess.Popen, signum: int) -> str:
    process.send_signal(signum)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 128 + signum, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(signal.Signals(signum).name) and "--resume" in lines[0], err
    with pytest.raises(ProcessLookupError):  # no worker is left behind
        os.killpg(process.pid, 0)
    return lines[0]


def test_ctrl_c_while_compiling_leaves_a_resumable_run(tmp_path):
    process = start(tmp_path)
    wait_for(tmp_path / "r" / "manifest.json", process)  # the chunk compiles after it
    line = stopped(process, signal.SIGINT)
    assert "episode 0" in line
    dqn.main(
        [
            "--resume",
            str(tmp_path / "r"),
            "--no-progress",
            "--no-plot",
            "--no-reference",
            "--stop-after-chunks",
            "1",
        ]
    )


def test_sigterm_stops_every_worker_and_keeps_the_last_chunk(tmp_path_factory):
    tmp_path, temp = tmp_path_factory.mktemp("out"), tmp_path_factory.mktemp("temp")
    # A worker process per core by default.
    process = start(tmp_path, "--seeds", "2", TMPDIR=str(temp))
    wait_for(tmp_path / "r" / "checkpoint.npz", process)
    assert list(temp.glob("jaxuav-compile-*"))  # the workers' shared compilations
    stopped(process, signal.SIGTERM)
    assert not list(temp.glob("jaxuav-compile-*"))
    time.sleep(0.5)
    done = int(np.load(tmp_path / "r" / "checkpoint.npz")[".episode"].ravel()[0])
    assert 1 <= done < 4000
    metrics = metrics_log.read(tmp_path / "r")
    assert metrics["team_reward"].shape[1] >= done
