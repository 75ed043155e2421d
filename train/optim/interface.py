"""The trainer's view of an optimiser: one small interface over dense, sparse and lazy Adam.

The learner (:mod:`train.algos.dqn`) holds one of these and never asks which; it never
sees ``count`` or ``phase`` either, but calls the optimiser bound to a step
(:mod:`train.optim.schedule`). Each works on
**one agent** (the learner vmaps it) and has:

* ``phases``: the static phases code can be compiled for (``(None,)`` but for the lazy
  optimiser, whose ``None`` branches at run time); ``phase_starts()``, the first Adam step
  count of each static phase, in order; ``up_to_date_after(phase)``, whether every
  parameter must be brought up to date after a phase's last step; ``span_phase(first,
  end)``, the index into ``phases`` of the Adam steps ``[first, end)``; ``is_steady(count)``,
  whether a chunk from ``count`` on may be compiled for the steady phase alone;
* ``init(params) -> state``;
* ``q_values(params, state, obs, count, phase)``: Q ``[actions]`` at one observation, as
  the current parameters give it (the lazy optimiser brings the row up to date);
* ``learn(params, target_params, state, batch, discount, enabled, count, phase)`` →
  ``(params, state, loss)``: one step on the TD loss, a no-op where ``enabled`` is False;
* ``up_to_date(params, state, count, phase)`` → ``(params, state)`` with every parameter
  current (what a target sync or a checkpoint hands out).

``count`` is the Adam step count before the step, unbatched under a vmap over seeds;
``phase`` is static. Each minimises a loss object with the interface of
:class:`train.algos.td.TDLoss` (``network``, ``of_params``, ``q_of_rows``,
``rows_value_and_grads``), which it is given and never inspects.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax

from train.optim.lazy_adam import PHASES, LazyAdam, LazyAdamState, gated
from train.optim.sparse_adam import SparseAdam


class _SinglePhase:
    """An optimiser with one phase: every chunk compiles the same code."""

    phases = (None,)

    def phase_starts(self) -> tuple:
        return ((None, 0),)

    def up_to_date_after(self, phase) -> bool:
        return False

    def span_phase(self, first_count, end_count):
        return 0

    def is_steady(self, count) -> bool:
        return False


@dataclasses.dataclass(frozen=True)
class DenseAdam(_SinglePhase):
    """``optax`` Adam over the dense gradient of every weight (``adam_dense``, features)."""

    tx: Any
    loss: Any  # train.algos.td.TDLoss

    def init(self, params):
        return self.tx.init(params)

    def q_values(self, params, state, obs, count, phase):
        return self.loss.network.apply(params, obs)

    def learn(self, params, target_params, state, batch, discount, enabled, count, phase):
        loss, grads = jax.value_and_grad(self.loss.of_params)(
            params, target_params, batch, discount
        )
        updates, new_state = self.tx.update(grads, state, params)
        # Before the memory holds a batch the step is computed and discarded: under vmap
        # over seeds a cond would become this select anyway.
        new_params = gated(enabled, optax.apply_updates(params, updates), params)
        return new_params, gated(enabled, new_state, state), loss

    def up_to_date(self, params, state, count, phase):
        return params, state


@dataclasses.dataclass(frozen=True)
class SparseRows(_SinglePhase):
    """``sparse_adam``: Adam on the minibatch's rows of the one-hot layer only (opt-in)."""

    opt: SparseAdam
    loss: Any  # train.algos.td.TDLoss

    def init(self, params):
        return self.opt.init(params)

    def q_values(self, params, state, obs, count, phase):
        return self.loss.network.apply(params, obs)

    def learn(self, params, target_params, state, batch, discount, enabled, count, phase):
        kernel = params["params"]["input"]["kernel"]
        loss, row_grads, head_grads = self.loss.rows_value_and_grads(
            params,
            target_params,
            kernel[batch.obs],
            lambda: kernel[batch.next_obs],
            batch,
            discount,
        )
        params, state = self.opt.apply(params, state, batch.obs, row_grads, head_grads, enabled)
        return params, state, loss

    def up_to_date(self, params, state, count, phase):
        return params, state


@dataclasses.dataclass(frozen=True)
class LazyRows:
    """The paper's Adam, exact and lazy on the one-hot layer (:mod:`train.optim.lazy_adam`)."""

    opt: LazyAdam
    loss: Any  # train.algos.td.TDLoss
    train_every: int = 1  # environment steps per Adam step (bounds the rows drawn)
    phases = PHASES

    def phase_starts(self) -> tuple:
        return self.opt.phase_starts()

    def up_to_date_after(self, phase) -> bool:
        # Leaving the bias-corrected steps, every row is brought up to date once, so that
        # the table (which assumes no bias correction) never reaches back into them.
        return phase == "middle"

    def span_phase(self, first_count, end_count):
        return self.opt.span_phase(first_count, end_count)

    def is_steady(self, count):
        return self.opt.is_steady(count)

    def init(self, params):
        return self.opt.init(params)

    def q_values(self, params, state, obs, count, phase):
        rows = self.opt.read(params, state, obs[None], count, phase).kernel
        return self.loss.q_of_rows(params, rows)[0]

    def learn(self, params, target_params, state, batch, discount, enabled, count, phase):
        current = self.opt.read(params, state, batch.obs, count, phase)
        next_rows = lambda: self.opt.read(params, state, batch.next_obs, count, phase).kernel  # noqa: E731
        loss, row_grads, head_grads = self.loss.rows_value_and_grads(
            params, target_params, current.kernel, next_rows, batch, discount
        )
        params, state = self.opt.apply(
            params,
            state,
            batch.obs,
            current,
            row_grads,
            head_grads,
            enabled,
            count,
            phase,
            rows_bound=self.rows_bound(count, batch.obs.shape[0], self.train_every),
        )
        return params, state, loss

    @staticmethod
    def rows_bound(count, batch_size: int, train_every: int = 1):
        """The most distinct rows the minibatches up to Adam step ``count`` can have drawn.

        The trainer stores one transition per step and learns every ``train_every``
        steps from the one whose transition fills the memory to a batch
        (``train.optim.schedule.learn_count``), so a minibatch at count ``c`` draws from at most
        ``c · train_every + batch_size`` transitions ever stored. Unbatched, as ``count``
        is. A carry moved to a later count (``train.algos.dqn.continue_at``) only loosens it.
        """
        return count * train_every + batch_size

    def up_to_date(self, params, state, count, phase):
        return self.opt.materialize(params, state, count, phase)


def make_optimizer(config, one_hot: bool):
    """The optimiser a config names (``optax`` or :mod:`train.optim.lazy_adam`'s own), unwrapped.

    ``"adam"`` is the paper's Adam: lazy and exact (:class:`train.optim.lazy_adam.LazyAdam`)
    on a one-hot input layer, ``optax.adam`` on a feature input (every weight has a
    gradient there). ``"adam_dense"`` is ``optax.adam`` everywhere, the reference.
    """
    if config.optimizer == "sparse_adam":
        return SparseAdam(config.learning_rate)
    if config.optimizer == "adam" and one_hot:
        return LazyAdam(config.learning_rate)
    return optax.adam(config.learning_rate)


def for_loss(config, loss, one_hot: bool):
    """The trainer's optimiser (this module's interface) that minimises ``loss``."""
    opt = make_optimizer(config, one_hot)
    if isinstance(opt, LazyAdam):
        return LazyRows(opt, loss, config.train_every)
    if isinstance(opt, SparseAdam):
        return SparseRows(opt, loss)
    return DenseAdam(opt, loss)


def with_adam_count(opt_state, count: int):
    """An optimiser state (any of this module's) with every Adam step count set to ``count``.

    Moments and weights are kept; for benchmarks and tests of a later phase (see
    :func:`train.algos.dqn.with_adam_count`).
    """
    is_adam = lambda s: isinstance(s, optax.ScaleByAdamState)  # noqa: E731

    def set_count(state):
        if is_adam(state):
            return state._replace(count=jnp.full_like(state.count, count))
        return state

    if isinstance(opt_state, LazyAdamState):
        head = jax.tree.map(set_count, opt_state.head, is_leaf=is_adam)
        rows = opt_state.rows._replace(last=jnp.full_like(opt_state.rows.last, count))
        return opt_state._replace(count=jnp.full_like(opt_state.count, count), rows=rows, head=head)
    return jax.tree.map(set_count, opt_state, is_leaf=is_adam)
