"""The learning algorithms: what a learner does with a step, with no knowledge of where it runs.

A learner family is one module here (``dqn``: independent DQN and VDN). Beside them, the
pieces every family may share: the Q-network (``network``), the replay memory
(``replay``), potential-based shaping (``shaping``) and the TD update over each
optimiser (``td``). Nothing here imports :mod:`train.run` (placement, processes,
checkpoints); docs/layout.md says what a new learner provides.
"""
