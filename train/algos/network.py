"""The paper's Q-network: one hidden layer of ReLU units over a one-hot (or feature) state.

Beyond the paper, a dueling head (Wang et al. 2016) on the same hidden layer.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


class OneHotDense(nn.Module):
    """``Dense(one_hot(index))`` computed as a row gather ``kernel[index] + bias``.

    Same parameters (names, shapes, initialisers) as ``nn.Dense(features)`` on a
    ``num_inputs``-wide one-hot input, hence the same function; the gather reads
    one row instead of multiplying a mostly-zero vector by the whole matrix.
    """

    num_inputs: int
    features: int

    @nn.compact
    def __call__(self, index: jax.Array) -> jax.Array:
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(), (self.num_inputs, self.features)
        )
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return jnp.take(kernel, index, axis=0) + bias


class QNetwork(nn.Module):
    """``state -> hidden (ReLU) -> Q-value per action``.

    Attributes:
      num_actions: outputs.
      hidden_size: hidden units (500 in the paper).
      num_states: size of the one-hot state for integer observations, or ``None``
        for float feature vectors (then the first layer is a plain ``Dense``).
      dueling: ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')`` from two heads on the
        hidden layer (``"value"``, one output, beside ``"output"``, the advantages),
        float observations only; ``False`` is the paper's single head.
    """

    num_actions: int
    hidden_size: int = 500
    num_states: int | None = None
    dueling: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        if self.num_states is not None:
            hidden = OneHotDense(self.num_states, self.hidden_size, name="input")(obs)
        else:
            hidden = nn.Dense(self.hidden_size, name="input")(obs)
        hidden = nn.relu(hidden)
        head = nn.Dense(self.num_actions, name="output")(hidden)
        if not self.dueling:
            return head  # the Q-values
        # ``head`` holds the advantages. Their mean is taken out so that V is the state's
        # value and the two heads are identifiable (Wang et al. 2016, eq. 9); the greedy
        # action is the advantages' argmax.
        value = nn.Dense(1, name="value")(hidden)
        return value + head - jnp.mean(head, axis=-1, keepdims=True)


def q_from_input_rows(params, input_rows: jax.Array) -> jax.Array:
    """``QNetwork.apply(params, index)`` given the gathered rows ``kernel[index]`` ``[..., H]``.

    The same function, written out so that a gradient can be taken with respect
    to the gathered rows alone (the opt-in sparse optimiser never forms the dense
    ``[num_states, H]`` gradient of the one-hot layer).
    """
    p = params["params"]
    hidden = nn.relu(input_rows + p["input"]["bias"])
    return hidden @ p["output"]["kernel"] + p["output"]["bias"]
