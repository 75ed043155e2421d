"""A pure FIFO replay memory, one ring per agent, as a pytree.

Transitions are stored explicitly as ``(obs, action, reward, next_obs,
terminated)`` with ``next_obs = info["final_observation"]``, so a time-limit
truncation keeps its real successor state (a (t, t+1) pairing would mix two
episodes there). Every agent adds one transition per environment step, so one
write position and one fill count serve all agents.

For n-step returns (:func:`sample_n_step`) the memory also stores
``episode_end`` (terminated or truncated): consecutive slots are consecutive
steps, and a return must stop at the end of its episode.

Memory: ``agents x capacity x (2 obs + action + reward + flag)``; the paper's
1000 transitions of int32 indices are 20 kB per agent.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One step of every agent: leaves have a leading ``[num_agents]`` axis."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    # Only stored for n-step returns (None keeps the one-step memory, and its
    # checkpoints, as they were).
    episode_end: jax.Array | None = None


@struct.dataclass
class ReplayState:
    """``data`` leaves are ``[num_agents, capacity, ...]``; ``position`` is the next slot."""

    data: Transition
    position: jax.Array  # [] int32
    size: jax.Array  # [] int32, number of valid slots (<= capacity)


def init(example: Transition, capacity: int) -> ReplayState:
    """Empty memory shaped after one ``example`` transition (leaves ``[num_agents, ...]``)."""
    if capacity < 1:
        raise ValueError(f"capacity={capacity} is out of range: allowed >= 1")
    data = jax.tree.map(lambda x: jnp.zeros((x.shape[0], capacity) + x.shape[1:], x.dtype), example)
    return ReplayState(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(state: ReplayState, transition: Transition, slot=None) -> ReplayState:
    """Write one transition per agent, overwriting the oldest when full.

    Without ``slot`` the write goes to ``position`` as a masked select over the whole
    memory: a slot index batched over seeds would make ``.at[].set`` a batched scatter.
    The select costs ``capacity × transition size`` per step, little for the paper's
    1000 one-hot indices and most of the step for 10 000 feature vectors. ``slot`` is
    the write slot as a value that is not batched under a vmap over seeds (the trainer
    passes its step number modulo the capacity): the write is then an update of one
    slot in place, and ``position`` follows it. The ring's valid slots are the ``size``
    slots before ``position`` (:func:`_slots`), so a memory that starts empty at any
    step is read where it was written.
    """
    chex.assert_trees_all_equal_dtypes(transition, jax.tree.map(lambda x: x[:, 0], state.data))
    capacity = state.data.reward.shape[1]
    if slot is None:
        slot = state.position
        hit = jnp.arange(capacity) == slot

        def write(buf, x):
            mask = hit.reshape((1, capacity) + (1,) * (buf.ndim - 2))
            return jnp.where(mask, x[:, None], buf)
    else:

        def write(buf, x):
            return jax.lax.dynamic_update_index_in_dim(buf, x, slot, axis=1)

    data = jax.tree.map(write, state.data, transition)
    return ReplayState(
        data=data,
        position=(jnp.asarray(slot, jnp.int32) + 1) % capacity,
        size=jnp.minimum(state.size + 1, capacity),
    )


def moved_to(state: ReplayState, position) -> ReplayState:
    """The same memory with its ring turned so that the next write goes to ``position``.

    The valid slots keep their order and end just before ``position``; what
    :func:`sample` reads before a full memory is unchanged. For a carry that continues
    at another step number than the one it stopped at (``train.algos.dqn.continue_at``):
    the trainer writes at its step number modulo the capacity.
    """
    shift = (jnp.asarray(position, jnp.int32) - state.position) % state.data.reward.shape[1]
    data = jax.tree.map(lambda buf: jnp.roll(buf, shift, axis=1), state.data)
    return state.replace(data=data, position=jnp.asarray(position, jnp.int32))


def can_sample(state: ReplayState, batch_size: int) -> jax.Array:
    """True once the memory holds at least ``batch_size`` transitions."""
    return state.size >= batch_size


def _slots(state: ReplayState, key: jax.Array, batch_size: int, joint: bool) -> jax.Array:
    """Start slots ``[num_agents, batch_size]``: per agent, or one draw shared by all.

    Uniform over the ``size`` valid slots, which end at ``position``. A memory filled
    from slot 0 (every memory written without ``add``'s ``slot``, and every run from its
    first step) has them at ``0 … size − 1``, and the draw is that index itself.
    """
    num_agents = state.data.reward.shape[0]
    capacity = state.data.reward.shape[1]
    high = jnp.maximum(state.size, 1)
    shape = (batch_size,) if joint else (num_agents, batch_size)
    idx = jax.random.randint(key, shape, 0, high)
    start = jnp.where(state.size < capacity, (state.position - state.size) % capacity, 0)
    idx = (start + idx) % capacity
    return jnp.broadcast_to(idx, (num_agents, batch_size))


def sample(state: ReplayState, key: jax.Array, batch_size: int, joint: bool = False) -> Transition:
    """Uniform minibatch with replacement per agent: leaves ``[num_agents, batch_size, ...]``.

    Indices are drawn from the valid slots only, independently for each agent, or with
    ``joint`` once for all of them (a minibatch of joint transitions, for VDN).
    """
    idx = _slots(state, key, batch_size, joint)
    return jax.tree.map(lambda buf: jax.vmap(lambda b, i: b[i])(buf, idx), state.data)


def sample_n_step(
    state: ReplayState,
    key: jax.Array,
    batch_size: int,
    n_step: int,
    discount: float,
    joint: bool = False,
) -> tuple[Transition, jax.Array]:
    """Minibatch of n-step transitions and their bootstrap discounts ``[num_agents, B]``.

    The start slots are :func:`sample`'s (same key, same ``joint``, same indices). From a start
    slot ``i`` the return sums ``m`` rewards, ``R = sum_{k<m} γ^k r_{i+k}``, with
    ``m <= n_step`` as large as possible such that the slots exist (none is newer
    than the last written one) and no reward after an ``episode_end`` is added.
    The returned ``reward`` is ``R``, ``next_obs`` and ``terminated`` are those of
    slot ``i + m - 1`` (an episode's final observation at a truncation), and the
    bootstrap discount is ``γ^m``: the target is ``R + γ^m (1 - terminated) V(next_obs)``.
    """
    if state.data.episode_end is None:
        raise ValueError("sample_n_step needs a memory that stores episode_end")
    capacity = state.data.reward.shape[1]
    idx = _slots(state, key, batch_size, joint)
    offsets = jnp.arange(n_step, dtype=jnp.int32)
    slots = (idx[..., None] + offsets) % capacity  # [A, B, n]
    # Slots from i up to the newest one, position - 1, in ring order.
    available = (state.position - 1 - idx) % capacity + 1
    take = jax.vmap(lambda buf, i: buf[i])
    reward = take(state.data.reward, slots)
    ended = take(state.data.episode_end, slots).astype(jnp.int32)
    ends_before = jnp.cumsum(ended, axis=-1) - ended
    included = (offsets < available[..., None]) & (ends_before == 0)
    powers = discount ** offsets.astype(reward.dtype)
    n_step_reward = jnp.sum(jnp.where(included, powers * reward, 0.0), axis=-1)
    summed = jnp.sum(included, axis=-1)  # m >= 1: slot i itself is always included
    last = (idx + summed - 1) % capacity
    data = state.data
    batch = Transition(
        obs=take(data.obs, idx),
        action=take(data.action, idx),
        reward=n_step_reward,
        next_obs=take(data.next_obs, last),
        terminated=take(data.terminated, last),
        episode_end=take(data.episode_end, last),
    )
    return batch, discount ** summed.astype(reward.dtype)
