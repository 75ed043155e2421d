"""Opt-in SparseAdam: Adam whose first-layer update touches only the rows a batch used.

This is **not** the paper's optimiser. Dense Adam moves every row of the
one-hot layer on every step (its moments keep decaying and its update
``m̂ / (√v̂ + ε)`` is non-zero long after a row's last gradient); like
PyTorch's ``torch.optim.SparseAdam``, this variant updates the moments and the
weights of the touched rows only, with the global step count for bias
correction. Every other parameter gets ordinary dense Adam. It is selected
with ``DQNConfig(optimizer="sparse_adam")`` and needs integer observations.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

SPARSE_PATH = ("params", "input", "kernel")


class SparseAdamState(NamedTuple):
    count: jax.Array
    mu: optax.Params
    nu: optax.Params


def _is_sparse(path) -> bool:
    keys = tuple(getattr(p, "key", getattr(p, "name", None)) for p in path)
    return keys[-len(SPARSE_PATH) :] == SPARSE_PATH


class SparseAdam(NamedTuple):
    """``init(params)`` and ``update(grads, state, params, rows) -> (updates, state)``.

    ``updates`` is dense for the small layers and, for the one-hot kernel, zero
    except on ``rows`` (so ``optax.apply_updates`` applies it unchanged).
    """

    learning_rate: float
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8

    def init(self, params) -> SparseAdamState:
        zeros = jax.tree.map(jnp.zeros_like, params)
        return SparseAdamState(
            jnp.zeros((), jnp.int32), zeros, jax.tree.map(jnp.zeros_like, params)
        )

    def update(self, grads, state: SparseAdamState, params, rows: jax.Array):
        del params
        count = state.count + 1
        correction1 = 1.0 - self.b1 ** count.astype(jnp.float32)
        correction2 = 1.0 - self.b2 ** count.astype(jnp.float32)

        def adam(g, m, v):
            m = self.b1 * m + (1.0 - self.b1) * g
            v = self.b2 * v + (1.0 - self.b2) * g * g
            step = -self.learning_rate * (m / correction1) / (jnp.sqrt(v / correction2) + self.eps)
            return step, m, v

        def leaf(path, g, m, v):
            if not _is_sparse(path):
                return adam(g, m, v)
            step_rows, m_rows, v_rows = adam(g[rows], m[rows], v[rows])
            # Duplicate rows carry the same summed gradient, hence write the same values.
            return (
                jnp.zeros_like(g).at[rows].set(step_rows),
                m.at[rows].set(m_rows),
                v.at[rows].set(v_rows),
            )

        out = jax.tree_util.tree_map_with_path(leaf, grads, state.mu, state.nu)
        pick = lambda i: jax.tree.map(  # noqa: E731
            lambda t: t[i], out, is_leaf=lambda x: isinstance(x, tuple)
        )
        return pick(0), SparseAdamState(count, pick(1), pick(2))


def sparse_adam(learning_rate: float) -> SparseAdam:
    return SparseAdam(learning_rate)
