"""Which module trains a config's learner: one line per learner family.

A family module provides what the run machinery (:mod:`train.run.driver`) calls, and
nothing of placement, processes or checkpoints (docs/layout.md, "What a new learner
provides"):

* ``make_chunk(config) -> (init, run)``: ``init(key) -> carry`` for one seed, and
  ``run(carry, num_episodes, first_episode, episodes=(first, end)) -> (carry, metrics)``,
  ``first_episode`` unbatched; ``carry.params`` is the policy a run saves;
* ``make_train(config) -> train(key)``: the whole run as one program, the same chunks;
* ``seed_keys(base_seed, num_seeds)``: the per-seed keys of a run.
"""

from __future__ import annotations

from train.algos import dqn

#: ``DQNConfig.learner`` -> the module of its family.
FAMILIES = {"iql": dqn, "vdn": dqn}


def family(config):
    """The module that trains ``config``'s learner (:data:`FAMILIES`)."""
    return FAMILIES[config.learner]
