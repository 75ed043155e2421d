"""Processes of one ``jax.distributed`` run on 127.0.0.1, started and awaited together."""

import socket
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def local_address() -> str:
    """``127.0.0.1:PORT`` with a port that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"


def run_together(commands: list[list[str]], env: dict, timeout: float = 600) -> list[str]:
    """Each command's stdout, once all have exited; asserts that every one succeeded."""
    procs = [
        subprocess.Popen(
            cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
        )
        for cmd in commands
    ]
    outputs = [p.communicate(timeout=timeout) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-3000:]
    return [out for out, _ in outputs]
