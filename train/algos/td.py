"""The TD loss of one agent's Q-network: targets, the loss, and its gradients.

:class:`TDLoss` is what an optimiser of :mod:`train.optim.interface` minimises: the loss of
every online weight (:meth:`TDLoss.of_params`, the dense gradient's) or, for the one-hot
layer, of the gathered rows and the head (:meth:`TDLoss.rows_value_and_grads`). The
optimisers call it and never ask which network or target it holds.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax

from train.algos import replay
from train.algos.network import q_from_input_rows


def td_target(batch: replay.Transition, q_next_target, discount, q_next_online=None):
    """``r + γ (1 - terminated) V(s')`` per sample ``[B]``.

    ``V(s') = max_a' Q_target(s', a')``, or with ``q_next_online`` (Double DQN)
    ``Q_target(s', argmax_a' Q_online(s', a'))``. ``discount`` is γ, or ``[B]`` of
    ``γ^m`` for n-step returns (:func:`train.algos.replay.sample_n_step`).
    """
    if q_next_online is None:
        next_value = jnp.max(q_next_target, axis=1)
    else:
        best = jnp.argmax(q_next_online, axis=1)
        next_value = jnp.take_along_axis(q_next_target, best[:, None], axis=1)[:, 0]
    not_terminal = 1.0 - batch.terminated.astype(q_next_target.dtype)
    return batch.reward + discount * not_terminal * next_value


def td_loss_of_q(
    q,
    q_next_target,
    batch: replay.Transition,
    discount,
    q_next_online=None,
    loss: str = "squared",
    huber_delta: float = 1.0,
) -> jax.Array:
    """Mean TD loss of ``q [B, actions]`` against :func:`td_target`.

    ``loss="squared"``: ``mean (Q(s, a) - y)^2`` (the paper's); ``"huber"``:
    ``mean optax.huber_loss(Q(s, a), y, huber_delta)``.
    """
    q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=1)[:, 0]
    target = jax.lax.stop_gradient(td_target(batch, q_next_target, discount, q_next_online))
    if loss == "huber":
        return jnp.mean(optax.losses.huber_loss(q_taken, target, delta=huber_delta))
    return jnp.mean((q_taken - target) ** 2)


@dataclasses.dataclass(frozen=True)
class TDLoss:
    """The config's TD loss for one agent's network: the one wrapper every optimiser uses."""

    network: Any
    double_dqn: bool = False
    loss: str = "squared"
    huber_delta: float = 1.0

    def next_q(self, target_params, batch, online_next):
        """``(Q_target(s'), Q_online(s') or None)``; ``online_next()`` computes the latter."""
        q_next = self.network.apply(target_params, batch.next_obs)
        return q_next, (online_next() if self.double_dqn else None)

    def of_q(self, q, q_next, q_next_online, batch, discount):
        return td_loss_of_q(q, q_next, batch, discount, q_next_online, self.loss, self.huber_delta)

    def of_params(self, params, target_params, batch, discount):
        """The loss as a function of every online parameter (the dense gradient's)."""
        online = lambda: self.network.apply(params, batch.next_obs)  # noqa: E731
        q_next, q_next_online = self.next_q(target_params, batch, online)
        return self.of_q(
            self.network.apply(params, batch.obs), q_next, q_next_online, batch, discount
        )

    def q_of_rows(self, params, rows):
        """Q ``[..., actions]`` from the one-hot layer's gathered ``rows`` and the head."""
        return q_from_input_rows(params, rows)

    def rows_value_and_grads(self, params, target_params, rows, next_rows, batch, discount):
        """The TD loss and its gradients with respect to the gathered rows and the head.

        ``next_rows()`` gives the online rows at ``s'`` (Double DQN). The loss never reads
        the dense kernel, so its (zero) gradient is dead code.
        """
        online = lambda: q_from_input_rows(params, next_rows())  # noqa: E731
        q_next, q_next_online = self.next_q(target_params, batch, online)

        def loss_of_rows(rows, params):
            q = q_from_input_rows(params, rows)
            return self.of_q(q, q_next, q_next_online, batch, discount)

        value, (row_grads, head_grads) = jax.value_and_grad(loss_of_rows, argnums=(0, 1))(
            rows, params
        )
        return value, row_grads, head_grads
