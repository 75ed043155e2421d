"""Shared fixtures: float32/float64 switching and the docs/model.md §7 reference geometry."""

import atexit
import os
import shutil
import tempfile

# One compilation cache for the whole suite, its xdist workers and subprocesses included:
# many tests compile the same tiny programs, and a cached executable computes the same
# bits. A fresh directory per session, made by the first process (workers inherit its
# environment) and removed by it at the end, so nothing stale is ever read.
if "JAXUAV_TEST_CACHE" not in os.environ:
    os.environ["JAXUAV_TEST_CACHE"] = tempfile.mkdtemp(prefix="jaxuav-test-cache-")
    atexit.register(shutil.rmtree, os.environ["JAXUAV_TEST_CACHE"], ignore_errors=True)
_CACHE = os.environ["JAXUAV_TEST_CACHE"]
os.environ.update(
    JAX_COMPILATION_CACHE_DIR=_CACHE,
    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
    JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
)

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
# Start the backend now. train.dqn's default placement starts a worker process per core
# only in an interpreter whose backend has not started; without this, whichever test
# first calls the CLI in a fresh xdist worker would turn that worker into a two-process
# jax.distributed run. The placement's own tests start fresh interpreters.
jax.devices()

try:  # the [figures] extra; the tests that draw skip without it
    import matplotlib

    matplotlib.use("agg")
except ImportError:
    pass

# Few examples in the default suite, many more under -m slow (or HYPOTHESIS_PROFILE=slow).
settings.register_profile("default", max_examples=8, deadline=None)
settings.register_profile("slow", max_examples=100, deadline=None)


def pytest_configure(config):
    marks = config.getoption("-m") or ""
    wanted = "slow" if "slow" in marks and "not slow" not in marks else "default"
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", wanted))


def x64(enabled: bool):
    """Context manager enabling float64 for the duration of a test."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(enabled)
    from jax.experimental import disable_x64, enable_x64  # jax before the top-level alias

    return enable_x64() if enabled else disable_x64()


@pytest.fixture(params=["float32", "float64"])
def precision(request):
    """Run a test once in float32 and once in float64; yields the relative tolerance."""
    with x64(request.param == "float64"):
        yield {"float32": 2e-5, "float64": 1e-6}[request.param]


def tree_index(tree, i):
    """The ``i``-th slice of every leaf of a stacked pytree."""
    return jax.tree.map(lambda x: x[i], tree)
