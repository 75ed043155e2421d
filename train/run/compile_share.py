"""One XLA compilation for the worker processes of a run on one host.

The workers of the default placement (:mod:`train.run.workers`) run the same programs, each
on its one CPU device. Compiled in every process at once, each compilation has one core
where alone it has them all, and took longer than one process's (docs/benchmarks.md,
"Both cores"). Here one process compiles each program and writes it to JAX's
persistent compilation cache; the others trace and lower it, wait for its mark and load
it. Process 0 compiles the chunk program; a worker compiles the smaller init program
meanwhile, on the core that would otherwise wait (:func:`compiled_once`'s ``by``).

JAX's cache key on a CPU names the device (the compile options' device assignment and
the topology's fingerprint), so process ``k``'s key differs from process 0's for the
same program. :func:`enable` keys on neither, as JAX itself does for the processes of a
GPU run; the executable does not depend on which CPU device runs it (the default
placement's numbers equal one process's, tested). JAX writes the cache from process 0
only; a worker that compiles a program for all writes it as process 0 would. Correctness
never rests on the sharing: a program that is not in the cache is compiled where it is
needed.

The placement asks for the sharing with :data:`ENV_DIR`, a directory it creates and
removes; a run started by hand with ``--coordinator`` does not share.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import jax

from train.run.workers import SHARE_DIR_ENV as ENV_DIR  # the marks' (and cache's) directory

#: How long a process waits for another's program before it compiles the program itself.
WAIT_S = 3600.0

_state = {"dir": None, "parent": None, "programs": 0, "owners": False}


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
    _state.update(dir=Path(directory), parent=os.getppid(), owners=_cache_writable_by_workers())
    # Who waits for this process's programs can tell whether it is still running.
    _pid_file(Path(directory), jax.process_index()).write_text(str(os.getpid()))
    return True


def active() -> bool:
    return _state["dir"] is not None


def compiled_once(fn, by: int = 0):
    """``fn`` (a jitted function) compiled once for every process, by process ``by``.

    Process ``by`` compiles it (the compilation writes the cache) and then marks it done;
    another process lowers it, waits for the mark and compiles it, which loads the
    executable. Later calls are ``fn``'s own. ``by`` falls back to process 0 where the
    run has no such process or this JAX lets no worker write the cache. Without
    sharing, ``fn`` itself.
    """
    if not active():
        return fn
    _state["programs"] += 1
    owner = by if 0 <= by < jax.process_count() and _state["owners"] else 0
    # Every process wraps the same programs in the same order, so the count names them.
    return SharedProgram(fn, _state["dir"] / f"program-{_state['programs']}.compiled", owner)


class SharedProgram:
    """A jitted function that every process of the placement compiles once, on ``owner``."""

    def __init__(self, fn, mark: Path, owner: int):
        self._fn, self._mark, self.owner, self._compiled = fn, mark, owner, False

    def compile(self, *args) -> None:
        """Compile for ``args`` (arrays, or ``jax.ShapeDtypeStruct``s with their shardings).

        A process other than the owner waits here for the owner's executable. Compiled
        from abstract arguments equal to a later call's, the call finds the executable in
        memory; from others, that call compiles (or loads) its own, and nothing else
        changes.
        """
        if self._compiled:
            return
        lowered = self._fn.lower(*args)
        if jax.process_index() == self.owner:
            with _writing_the_cache():
                lowered.compile()
            self._mark.touch()
        else:
            _wait_for(self._mark, self.owner)
            lowered.compile()
        self._compiled = True

    def compile_if_owner(self, *args) -> None:
        """:meth:`compile` now in the owner; the others wait for it at their first call."""
        if jax.process_index() == self.owner:
            self.compile(*args)

    def __call__(self, *args):
        self.compile(*args)
        return self._fn(*args)  # finds the executable in memory


def _wait_for(mark: Path, owner: int) -> None:
    """Until ``mark`` exists; gives up (and the caller compiles) if ``owner`` is gone."""
    deadline = time.monotonic() + WAIT_S
    while not mark.exists():
        if not _running(owner) or time.monotonic() > deadline:
            return
        time.sleep(0.01)


def _running(process: int) -> bool:
    """Whether process ``process`` of the placement still runs."""
    if process == 0:  # the workers' parent: a worker whose parent changed lost it
        return os.getppid() == _state["parent"]
    try:
        pid = int(_pid_file(_state["dir"], process).read_text())
    except (OSError, ValueError):
        return True  # not started sharing yet; the deadline still holds
    try:  # a worker that exited stays a zombie until process 0 reaps it
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in "ZX"
    except OSError:
        return False


def _pid_file(directory: Path, process: int) -> Path:
    return directory / f"process-{process}.pid"


@contextlib.contextmanager
def _writing_the_cache():
    """A context in which this process writes JAX's persistent cache, as process 0 does."""
    from jax._src import distributed

    state = distributed.global_state
    real = state.process_id
    if real == 0:  # process 0 writes the cache as it is
        yield
        return
    state.process_id = 0  # the one check (jax._src.compiler._cache_write) that reads it
    try:
        yield
    finally:
        state.process_id = real


def _cache_writable_by_workers() -> bool:
    """Whether this JAX's cache write is what :func:`_writing_the_cache` expects."""
    try:
        import inspect

        from jax._src import compiler, distributed
    except ImportError:
        return False
    write = getattr(compiler, "_cache_write", None)
    if not callable(write) or not hasattr(distributed.global_state, "process_id"):
        return False
    try:
        return "global_state.process_id != 0" in inspect.getsource(write)
    except (OSError, TypeError):
        return False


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
