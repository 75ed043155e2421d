"""Opt-in SparseAdam: Adam whose one-hot-layer update touches only the rows a batch used.

This is **not** the paper's optimiser. Dense Adam moves every row of the
one-hot layer on every step (its moments keep decaying and its update
``m̂ / (√v̂ + ε)`` is non-zero long after a row's last gradient); like
PyTorch's ``torch.optim.SparseAdam``, this variant updates the moments and the
weights of the touched rows only, with the global step count for bias
correction. Every other parameter gets ordinary dense Adam. It is selected
with ``DQNConfig(optimizer="sparse_adam")`` and needs integer observations.

The update works on rows end to end: the caller passes the gradient with
respect to the gathered rows ``kernel[rows]`` (``[batch, H]``, one per sample),
duplicates are summed, and weights and moments are read and written at those
rows only, in place. Per step it costs ``O(batch · H)``, not ``O(states · H)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from train.optim.lazy_adam import adam_step, gated
from train.optim.rows import sum_duplicate_rows


class SparseAdamState(NamedTuple):
    count: jax.Array  # [] int32, steps applied
    mu: optax.Params  # first moments, shaped like the params
    nu: optax.Params  # second moments


class SparseAdam(NamedTuple):
    """``init(params)``; ``apply(params, state, rows, row_grads, head_grads, enabled)``."""

    learning_rate: float
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8

    def init(self, params) -> SparseAdamState:
        zeros = lambda: jax.tree.map(jnp.zeros_like, params)  # noqa: E731
        return SparseAdamState(jnp.zeros((), jnp.int32), zeros(), zeros())

    def apply(self, params, state: SparseAdamState, rows, row_grads, head_grads, enabled):
        """One step; returns ``(params, state)``, both unchanged where ``enabled`` is False.

        Args:
          params: flax params with a one-hot layer at ``params["params"]["input"]["kernel"]``.
          state: :class:`SparseAdamState`.
          rows: ``[B]`` int row indices of the batch.
          row_grads: ``[B, H]`` gradient with respect to ``kernel[rows]``, per sample.
          head_grads: gradient for every other leaf; the kernel entry is ignored.
          enabled: scalar bool; False leaves everything as it was (no count increment).
        """
        count = state.count + enabled.astype(jnp.int32)

        def adam(p, g, m, v):
            return adam_step(p, g, m, v, count, self.learning_rate, self.b1, self.b2, self.eps)

        kernel = params["params"]["input"]["kernel"]
        mu_k, nu_k = state.mu["params"]["input"]["kernel"], state.nu["params"]["input"]["kernel"]
        summed = sum_duplicate_rows(rows, row_grads)
        old_rows = (kernel[rows], mu_k[rows], nu_k[rows])
        new_rows = gated(enabled, adam(*old_rows[:1], summed, *old_rows[1:]), old_rows)
        kernel, mu_k, nu_k = (
            full.at[rows].set(r) for full, r in zip((kernel, mu_k, nu_k), new_rows, strict=True)
        )

        # The small layers: ordinary dense Adam on the head (and the input bias).
        def dense_leaf(path, p, g, m, v):
            if _is_one_hot_kernel(path):
                return p, m, v
            return gated(enabled, adam(p, g, m, v), (p, m, v))

        out = jax.tree_util.tree_map_with_path(dense_leaf, params, head_grads, state.mu, state.nu)
        is_triple = lambda x: isinstance(x, tuple)  # noqa: E731
        part = lambda i: jax.tree.map(lambda x: x[i], out, is_leaf=is_triple)  # noqa: E731
        new_params, mu, nu = part(0), part(1), part(2)
        new_params = _set_kernel(new_params, kernel)
        mu, nu = _set_kernel(mu, mu_k), _set_kernel(nu, nu_k)
        return new_params, SparseAdamState(count, mu, nu)


def _is_one_hot_kernel(path) -> bool:
    keys = tuple(getattr(p, "key", None) for p in path)
    return keys[-3:] == ("params", "input", "kernel")


def _set_kernel(tree, kernel):
    inner = dict(tree["params"])
    inner["input"] = dict(inner["input"], kernel=kernel)
    return dict(tree, params=inner)


def sparse_adam(learning_rate: float) -> SparseAdam:
    return SparseAdam(learning_rate)
