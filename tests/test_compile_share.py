"""Two processes of a run on one host compile a program once: process 1 loads process 0's.

The default placement's bit-identity with one process is tests/test_sharding.py's.
"""

import json
import os
import sys
import textwrap
from pathlib import Path

import jax

from tests import processes
from train import compile_share, workers

ROOT = Path(__file__).resolve().parents[1]

PROCESS = textwrap.dedent(
    """
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from train import compile_share, sharding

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

    fn = compile_share.compiled_first_by_process_0(jax.jit(f))
    first, second = fn(x), fn(x)
    hits_of_fn = len(hits)

    # Compiled ahead from abstract arguments, then called: one compilation (or load).
    compiles = []

    def on_duration(event, _, **__):
        if event.endswith("backend_compile_duration"):
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    ahead = compile_share.compiled_first_by_process_0(jax.jit(lambda c: f(c) * 2.0))
    single = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    ahead.compile(jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=single))
    compiled_ahead = len(compiles)
    doubled = ahead(jax.device_put(x, single))  # committed, as the driver's carry is
    print(json.dumps({
        "enabled": enabled,
        "device": jax.local_devices()[0].id,
        "cache_hits": hits_of_fn,
        "ahead_hits": len(hits) - hits_of_fn,
        "ahead_compiles": [compiled_ahead, len(compiles)],
        "ahead_doubles": bool(np.array_equal(doubled, 2.0 * first)),
        "bits": np.asarray(first).tobytes().hex(),
        "again": bool(np.array_equal(first, second)),
    }))
    jax.distributed.shutdown()
    """
)


def test_process_1_loads_the_programs_process_0_compiled(tmp_path):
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
    # A program compiled ahead: compiled by process 0, loaded by process 1, each once,
    # and the call after it finds it in memory.
    assert first["ahead_hits"] == 0 and other["ahead_hits"] == 1
    # (JAX times a load from the cache as a backend compile too.)
    assert first["ahead_compiles"] == [1, 1] and other["ahead_compiles"] == [1, 1]
    assert first["ahead_doubles"] and other["ahead_doubles"]
    assert (share / "program-2.compiled").exists()


def test_a_process_that_was_not_placed_compiles_as_before(monkeypatch):
    monkeypatch.setenv(compile_share.ENV_DIR, "/nonexistent")
    assert not compile_share.enable()  # one process: nothing to share
    assert not compile_share.active()
    fn = jax.jit(lambda x: x + 1)
    assert compile_share.compiled_first_by_process_0(fn) is fn
    assert compile_share.ENV_DIR == workers.SHARE_DIR_ENV
