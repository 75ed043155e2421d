"""investigations/stage_floor.py's hand-written backward pass is the TD loss's gradient, in both layouts."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import stage_floor  # noqa: E402


def _one_step_draws():
    return jax.tree.map(lambda a: jnp.asarray(a[0]), stage_floor.draws(1, seed=3))


def _autodiff_grads(carry, x, kernel_axes):
    def loss(rows, head):
        hidden = jax.nn.relu(rows + head["in_bias"][:, None])
        q = stage_floor.q_of(head, hidden, kernel_axes)
        q_taken = jnp.take_along_axis(q, x["action"][..., None], axis=-1)[..., 0]
        next_hidden = jax.nn.relu(
            stage_floor.gather(carry["target_kernel"], x["next_rows"])
            + carry["target_head"]["in_bias"][:, None]
        )
        q_next = jnp.max(stage_floor.q_of(carry["target_head"], next_hidden, kernel_axes), -1)
        target = jax.lax.stop_gradient(x["reward"] + stage_floor.DISCOUNT * q_next)
        return jnp.sum(jnp.mean((q_taken - target) ** 2, axis=-1))  # a sum over the drones

    rows = stage_floor.gather(carry["kernel"], x["rows"])
    return jax.grad(loss, argnums=(0, 1))(rows, carry["head"])


@pytest.mark.parametrize("kernel_axes", ["akh", "ahk"])
def test_the_floor_gradient_is_the_td_loss_gradient(kernel_axes):
    carry = stage_floor.init_carry(jax.random.key(1), kernel_axes)
    # A nonzero input bias, so that the bias gradient passes through the ReLU mask.
    carry["head"]["in_bias"] = 0.01 * jnp.arange(stage_floor.HIDDEN, dtype=jnp.float32)[None]
    carry["head"]["in_bias"] = jnp.repeat(carry["head"]["in_bias"], stage_floor.AGENTS, 0)
    x = _one_step_draws()
    _, current, d_rows, head_grads = stage_floor.td_grads(carry, x, kernel_axes)
    want_rows, want_head = _autodiff_grads(carry, x, kernel_axes)
    np.testing.assert_allclose(current, stage_floor.gather(carry["kernel"], x["rows"]))
    np.testing.assert_allclose(d_rows, want_rows, rtol=1e-5, atol=1e-7)
    for name in ("out_kernel", "out_bias"):
        np.testing.assert_allclose(head_grads[name], want_head[name], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(head_grads["in_bias"], want_head["in_bias"], rtol=1e-5, atol=1e-7)
