"""One XLA compilation for the worker processes of a run on one host.

The workers of the default placement (:mod:`train.workers`) run the same programs, each
on its one CPU device. Compiled in every process at once, each compilation has one core
where alone it has them all, and took longer than one process's (docs/benchmarks.md,
"Both cores"). Here
process 0 compiles each program and writes it to JAX's persistent compilation cache;
the other processes trace and lower it meanwhile, wait for process 0's mark and load it.

JAX's cache key on a CPU names the device (the compile options' device assignment and
the topology's fingerprint), so process ``k``'s key differs from process 0's for the
same program. :func:`enable` keys on neither, as JAX itself does for the processes of a
GPU run; the executable does not depend on which CPU device runs it (the default
placement's numbers equal one process's, tested). Correctness never rests on the
sharing: a program that is not in the cache is compiled where it is needed.

The placement asks for the sharing with :data:`ENV_DIR`, a directory it creates and
removes; a run started by hand with ``--coordinator`` does not share.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax

from train.workers import SHARE_DIR_ENV as ENV_DIR  # the marks' (and cache's) directory

#: How long a worker waits for process 0's program before it compiles the program itself.
WAIT_S = 3600.0

_state = {"dir": None, "parent": None, "programs": 0}


def enable() -> bool:
    """Share compilations in this process if its placement asked for it.

    Call it after ``jax.distributed.initialize`` and before anything is compiled.
    Returns whether sharing is on: it needs :data:`ENV_DIR`, several processes with one
    local device each, and a JAX whose cache key this module knows how to make the same
    on every process.
    """
    directory = os.environ.get(ENV_DIR)
    if not directory or jax.process_count() < 2 or jax.local_device_count() != 1:
        return False
    if not _process_invariant_keys():
        return False
    if not jax.config.jax_compilation_cache_dir:  # a cache the user set is kept
        jax.config.update("jax_compilation_cache_dir", str(Path(directory) / "cache"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    _state.update(dir=Path(directory), parent=os.getppid())
    return True


def active() -> bool:
    return _state["dir"] is not None


def compiled_first_by_process_0(fn):
    """``fn`` (a jitted function) whose first call compiles it once for every process.

    Process 0 compiles it (the compilation writes the cache) and then marks it done;
    another process lowers it, waits for the mark and compiles it, which loads process
    0's executable. Later calls are ``fn``'s own. Without sharing, ``fn`` itself.
    The returned :class:`SharedProgram` can also be compiled ahead of its first call,
    from abstract arguments.
    """
    if not active():
        return fn
    _state["programs"] += 1
    # Every process wraps the same programs in the same order, so the count names them.
    return SharedProgram(fn, _state["dir"] / f"program-{_state['programs']}.compiled")


class SharedProgram:
    """A jitted function that every process of the placement compiles once, on process 0."""

    def __init__(self, fn, mark: Path):
        self._fn, self._mark, self._compiled = fn, mark, False

    def compile(self, *args) -> None:
        """Compile for ``args`` (arrays, or ``jax.ShapeDtypeStruct``s with their shardings).

        A process other than 0 waits here for process 0's executable. Compiled from
        abstract arguments equal to a later call's, the call finds the executable in
        memory; from others, that call compiles (or loads) its own, and nothing else
        changes.
        """
        if self._compiled:
            return
        lowered = self._fn.lower(*args)
        if jax.process_index() == 0:
            lowered.compile()
            self._mark.touch()
        else:
            _wait_for(self._mark)
            lowered.compile()
        self._compiled = True

    def __call__(self, *args):
        self.compile(*args)
        return self._fn(*args)  # finds the executable in memory


def _wait_for(mark: Path) -> None:
    """Until ``mark`` exists; gives up (and the caller compiles) if process 0 is gone."""
    deadline = time.monotonic() + WAIT_S
    while not mark.exists():
        if os.getppid() != _state["parent"] or time.monotonic() > deadline:
            return
        time.sleep(0.01)


def _process_invariant_keys() -> bool:
    """Make JAX's cache keys name no device; ``False`` if this JAX has no such hooks."""
    try:
        from jax._src import cache_key
    except ImportError:
        return False
    hooks = ("_hash_serialized_compile_options", "_hash_accelerator_config", "_hash_devices")
    if not all(callable(getattr(cache_key, name, None)) for name in hooks):
        return False
    if getattr(cache_key, "_jaxuav_invariant", False):
        return True
    options, kinds = cache_key._hash_serialized_compile_options, cache_key._hash_devices

    def compile_options(hash_obj, compile_options_obj, strip_device_assignment=False):
        # JAX strips the device assignment for GPU processes for this same reason.
        return options(hash_obj, compile_options_obj, strip_device_assignment=True)

    def accelerator_config(hash_obj, accelerators):
        # The topology's fingerprint differs per device; the device kind is what counts.
        kinds(hash_obj, accelerators)

    cache_key._hash_serialized_compile_options = compile_options
    cache_key._hash_accelerator_config = accelerator_config
    cache_key._jaxuav_invariant = True
    return True
