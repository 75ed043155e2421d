"""Minimal gymnax-style spaces with ``sample(key)`` and ``contains(x)``."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Discrete:
    """Integers ``0 .. n - 1`` (int32), optionally stacked as ``shape`` (e.g. one per agent)."""

    n: int
    shape: tuple[int, ...] = ()

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.randint(key, self.shape, 0, self.n, dtype=jnp.int32)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.logical_and(
            x.shape == self.shape, jnp.all((x >= 0) & (x < self.n) & (x == jnp.round(x)))
        )


@dataclasses.dataclass(frozen=True)
class Box:
    """Floats in ``[low, high]`` with a fixed ``shape``."""

    low: float
    high: float
    shape: tuple[int, ...]

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.logical_and(x.shape == self.shape, jnp.all((x >= self.low) & (x <= self.high)))
