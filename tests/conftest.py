"""Shared fixtures: float32/float64 switching and the docs/model.md §7 reference geometry."""

import jax
import matplotlib
import pytest

matplotlib.use("agg")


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
