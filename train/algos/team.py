"""How the drones learn together: independent learners (the paper's) or value decomposition.

``learner="iql"`` (the default): each drone is its own DQN on its own reward, with its
own minibatch (Tampuu et al. 2017's independent Q-learning; the paper's learner). With
``team_spirit`` τ > 0 the reward each drone stores is mixed with the team's mean,
``r_i' = (1 - τ) r_i + τ r_team / |A|`` (the "team spirit" of OpenAI Five, Berner et al.
2019): τ = 0 is the drone's own reward, τ = 1 an equal share of the team's.

``learner="vdn"``: value decomposition (Sunehag et al. 2018). The team's value is the
sum of the drones' ``Q_tot(s, a) = Σ_i Q_i(o_i, a_i)``, trained on the **team reward**
with one TD target per joint transition::

    y = r_team + γ^m (1 - terminated) Σ_i V_i(o_i'),   L = mean_b (Σ_i Q_i(o_i, a_i) - y)²

with ``V_i`` the target network's ``max_a' Q_i`` (Double DQN: its value at the online
argmax). Execution stays decentralised: each drone takes the argmax of its own ``Q_i``.

The gradient of ``L`` with respect to drone ``i``'s weights is that of its own TD loss
``(Q_i(o_i, a_i) - y_i)²`` with the other drones' terms held fixed:
``y_i = y - Σ_{j≠i} Q_j(o_j, a_j)``. So VDN is computed as every drone's ordinary step
(any optimiser of :mod:`train.optim.interface`, the lazy row path included) on a batch whose
reward is replaced by the one that makes its own target ``y_i`` (:func:`shared_rewards`).
Every drone samples the same slots, so the batch is one batch of joint transitions. The
Huber loss of the joint TD error has the same per-drone identity.
"""

from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp

from train.algos import replay


@dataclasses.dataclass(frozen=True)
class Independent:
    """``iql``: every drone on its own reward (mixed by ``team_spirit``), its own minibatch."""

    team_spirit: float = 0.0
    joint_sample = False

    def stored_reward(self, reward: jax.Array, info: dict) -> jax.Array:
        """``reward [A]`` as each drone stores it: ``(1 - τ) r_i + τ r_team / A``."""
        if not self.team_spirit:
            return reward  # the paper's: the same values, not a rounding of them
        chex.assert_rank(reward, 1)
        share = info["team_reward"].astype(reward.dtype) / reward.shape[0]
        return (1.0 - self.team_spirit) * reward + self.team_spirit * share

    def batch(self, opt, carry, batch, discount) -> replay.Transition:
        return batch


@dataclasses.dataclass(frozen=True)
class ValueDecomposition:
    """``vdn``: the team reward, one joint minibatch, the summed TD target shared out."""

    joint_sample = True

    def stored_reward(self, reward: jax.Array, info: dict) -> jax.Array:
        return jnp.broadcast_to(info["team_reward"], reward.shape).astype(reward.dtype)

    def batch(self, opt, carry, batch, discount) -> replay.Transition:
        """``batch`` with each drone's reward the one whose own target is its share of VDN's.

        ``opt``: the optimiser at this step (:class:`train.optim.schedule.At`).
        """
        q_taken, next_value = jax.vmap(functools.partial(agent_terms, opt))(
            carry.params, carry.target_params, carry.opt_state, batch
        )
        return batch.replace(reward=shared_rewards(batch, discount, q_taken, next_value))


def agent_terms(opt, params, target_params, opt_state, batch):
    """One drone's ``Q_i(o_i, a_i) [B]`` (current weights) and ``V_i(o_i') [B]`` (target)."""
    q_values = jax.vmap(lambda obs: opt.q_values(params, opt_state, obs))
    q = q_values(batch.obs)
    q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=1)[:, 0]
    q_next = opt.loss.network.apply(target_params, batch.next_obs)
    if opt.loss.double_dqn:
        best = jnp.argmax(q_values(batch.next_obs), axis=1)
        next_value = jnp.take_along_axis(q_next, best[:, None], axis=1)[:, 0]
    else:
        next_value = jnp.max(q_next, axis=1)
    return q_taken, next_value


def shared_rewards(batch: replay.Transition, discount, q_taken, next_value) -> jax.Array:
    """Each drone's reward ``[A, B]`` whose own TD target is its share ``y_i`` of VDN's.

    ``batch.reward [A, B]`` holds the team's (n-step) return on every row and
    ``discount`` its bootstrap factor (``[A]`` or ``[A, B]``); ``q_taken`` and
    ``next_value`` are :func:`agent_terms` ``[A, B]``. Drone ``i``'s target
    ``r_i + γ^m (1 - t) V_i`` then equals ``y - Σ_{j≠i} Q_j``.
    """
    chex.assert_equal_shape([batch.reward, q_taken, next_value])
    discount = jnp.broadcast_to(
        jnp.reshape(discount, discount.shape + (1,) * (2 - discount.ndim)), batch.reward.shape
    )
    bootstrap = discount * (1.0 - batch.terminated.astype(next_value.dtype))
    others_q = jnp.sum(q_taken, axis=0) - q_taken
    others_value = jnp.sum(bootstrap * next_value, axis=0) - bootstrap * next_value
    return jax.lax.stop_gradient(batch.reward + others_value - others_q)


def make_team(config):
    """The team learner ``config.learner`` names."""
    if config.learner == "iql":
        return Independent(config.team_spirit)
    assert config.learner == "vdn", config.learner  # DQNConfig validates the choice
    return ValueDecomposition()
