"""The minibatch rows of the one-hot layer: the summed gradient of a row drawn more than once."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp


def sum_duplicate_rows(rows: jax.Array, row_grads: jax.Array) -> jax.Array:
    """``out[b] = Σ_{b' : rows[b'] = rows[b]} row_grads[b']``, ``[B, H]``.

    A row drawn twice in a minibatch gets its summed gradient, at both places, as the
    dense gradient ``zeros.at[rows].add(row_grads)`` holds it. The sum is a chain of
    ``B`` selects and adds in sample order, not a one-hot matmul, because:

    * it is exact float32 on every backend: a matmul runs in TF32 by default on recent
      NVIDIA GPUs (inputs rounded to 10 mantissa bits), where the lazy optimiser would
      then drift from dense Adam;
    * a non-finite gradient stays in its own row: a matmul multiplies it by the zeros of
      every other row, and ``0 · inf`` is NaN;
    * on the CPU it gives the bits of the matmul it replaced (the same order of adds),
      so CPU results do not move (tested).

    Args:
      rows: ``[B]`` int row indices (repeats allowed).
      row_grads: ``[B, H]`` gradient with respect to ``kernel[rows]``, per sample.
    """
    chex.assert_rank([rows, row_grads], [1, 2])
    chex.assert_equal_shape_prefix([rows, row_grads], 1)
    same = rows[:, None] == rows[None, :]  # [B, B]
    summed = jnp.zeros_like(row_grads)
    for b in range(rows.shape[0]):  # static, small (the batch)
        summed = summed + jnp.where(same[:, b, None], row_grads[b][None, :], 0.0)
    return summed
