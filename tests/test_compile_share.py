"""Two processes of a run on one host compile a program once: process 1 loads process 0's.

The default placement's bit-identity with one process is tests/test_sharding.py's.
"""

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax

from tests import processes
from train.run import compile_share, workers

ROOT = Path(__file__).resolve().parents[1]

PROCESS = textwrap.dedent(
    """
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from train.run import compile_share, sharding

    address, process_id = sys.argv[1], int(sys.argv[2])
    sharding.initialize(address, 2, process_id)
    enabled = compile_share.enable()
    x = jax.device_put(np.linspace(0.0, 1.0, 64, dtype=np.float32).reshape(8, 8))
    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **_: hits.append(event) if event.endswith("/cache_hits") else None
    )

    def f(x):
        def body(c, _):
            return jnp.tanh(c @ c.T) + jnp.sin(c), None

        return jax.lax.scan(body, x, None, length=20)[0]

    fn = compile_share.compiled_once(jax.jit(f))
    first, second = fn(x), fn(x)
    hits_of_fn = len(hits)

    # Owned by process 1, compiled ahead from abstract arguments, then called: one
    # compilation (or load) in each process.
    compiles = []

    def on_duration(event, _, **__):
        if event.endswith("backend_compile_duration"):
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    ahead = compile_share.compiled_once(jax.jit(lambda c: f(c) * 2.0), by=1)
    single = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    ahead.compile_if_owner(jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=single))
    compiled_ahead = len(compiles)
    doubled = ahead(jax.device_put(x, single))  # committed, as the driver's carry is
    beyond = compile_share.compiled_once(jax.jit(lambda c: c + 1.0), by=2)
    print(json.dumps({
        "enabled": enabled,
        "device": jax.local_devices()[0].id,
        "cache_hits": hits_of_fn,
        "ahead_hits": len(hits) - hits_of_fn,
        "ahead_compiles": [compiled_ahead, len(compiles)],
        "ahead_doubles": bool(np.array_equal(doubled, 2.0 * first)),
        "owners": [ahead.owner, beyond.owner],
        "bits": np.asarray(first).tobytes().hex(),
        "again": bool(np.array_equal(first, second)),
    }))
    jax.distributed.shutdown()
    """
)


def test_each_program_is_compiled_once_by_its_owner_and_loaded_by_the_other(tmp_path):
    share = tmp_path / "share"
    share.mkdir()
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE", "XLA_FLAGS"))
    }
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT), PJRT_NPROC="1")
    env[compile_share.ENV_DIR] = str(share)
    address = processes.local_address()
    outputs = processes.run_together(
        [[sys.executable, "-c", PROCESS, address, str(k)] for k in range(2)], env, timeout=300
    )
    first, other = (json.loads(out.strip().splitlines()[-1]) for out in outputs)
    assert first["enabled"] and other["enabled"]
    assert first["device"] != other["device"]  # the key names no device, the run does
    assert first["cache_hits"] == 0  # process 0 compiled f
    assert other["cache_hits"] == 1  # process 1 loaded it, once
    assert other["bits"] == first["bits"] and first["again"] and other["again"]
    assert (share / "cache").is_dir() and (share / "program-1.compiled").exists()
    # A program process 1 owns: compiled ahead by process 1, which wrote the cache as
    # process 0 would; loaded by process 0 at its call; the call after the compilation
    # finds it in memory.
    assert first["owners"] == other["owners"] == [1, 0]  # no process 2: process 0
    assert first["ahead_hits"] == 1 and other["ahead_hits"] == 0
    assert first["ahead_compiles"] == [0, 1] and other["ahead_compiles"] == [1, 1]
    assert first["ahead_doubles"] and other["ahead_doubles"]
    assert (share / "program-2.compiled").exists()
    assert {p.name for p in share.glob("process-*.pid")} == {"process-0.pid", "process-1.pid"}


def test_a_process_that_was_not_placed_compiles_as_before(monkeypatch):
    monkeypatch.setenv(compile_share.ENV_DIR, "/nonexistent")
    assert not compile_share.enable()  # one process: nothing to share
    assert not compile_share.active()
    fn = jax.jit(lambda x: x + 1)
    assert compile_share.compiled_once(fn) is fn
    assert compile_share.compiled_once(fn, by=1) is fn
    assert compile_share.ENV_DIR == workers.SHARE_DIR_ENV


def test_a_process_stops_waiting_for_an_owner_that_has_exited(tmp_path, monkeypatch):
    exited = subprocess.Popen([sys.executable, "-c", "pass"])
    while not _is_zombie(exited.pid):  # exited, not yet reaped: the worker process 0 holds
        time.sleep(0.01)
    monkeypatch.setitem(compile_share._state, "dir", tmp_path)
    (tmp_path / "process-1.pid").write_text(str(exited.pid))
    (tmp_path / "process-2.pid").write_text(str(os.getpid()))
    assert not compile_share._running(1)
    assert compile_share._running(2)
    start = time.monotonic()
    compile_share._wait_for(tmp_path / "never.compiled", owner=1)  # returns: it compiles
    assert time.monotonic() - start < 5.0
    exited.wait()
    assert not compile_share._running(1)  # reaped: no such process


def _is_zombie(pid: int) -> bool:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
