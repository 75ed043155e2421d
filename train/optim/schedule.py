"""When the trainer takes an Adam step, and the optimiser bound to one step of a run.

An optimiser of :mod:`train.optim.interface` takes the Adam step count and a static phase
in every call (the lazy optimiser's code differs by phase). An algorithm never handles
either. It holds a :class:`Phase` (the code of one phase, or of the run-time branch),
asks it for the optimiser :meth:`Phase.at` an environment step, and calls that
(:class:`At`: ``q_values``, ``learn``, ``up_to_date`` without count or phase). A
:class:`Plan` (the phases one program compiles) plays an episode's steps, each in its
phase's code (:meth:`Plan.play`).

The counts (:class:`LearnSchedule`): learning starts at the environment step whose
transition fills the memory to one batch, step ``batch_size - 1``, and from there takes an
Adam step every ``every`` environment steps (``DQNConfig.train_every``). Step numbers are
unbatched under a vmap over seeds, so the lazy optimiser's phase branches stay branches.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def learn_count(step_number, batch_size: int, every: int = 1):
    """Adam steps taken before environment step ``step_number`` (0-based) of a run.

    From step ``batch_size - 1`` on, a step every ``every`` environment steps
    (:func:`learns_at`).
    """
    started = jnp.maximum(jnp.asarray(step_number, jnp.int32) - (batch_size - 1), 0)
    if every == 1:
        return started
    return (started + (every - 1)) // every


def learns_at(step_number, batch_size: int, every: int):
    """Whether environment step ``step_number`` takes an Adam step: the steps
    ``batch_size - 1 + j * every``, ``j = 0, 1, …``, that :func:`learn_count` counts."""
    since = jnp.asarray(step_number, jnp.int32) - (batch_size - 1)
    return (since >= 0) & (since % every == 0)


def first_step_of_count(count: int, batch_size: int, every: int = 1) -> int:
    """The first environment step whose :func:`learn_count` is ``count`` (Python ints)."""
    return 0 if count <= 0 else (batch_size - 1) + (count - 1) * every + 1


@dataclasses.dataclass(frozen=True)
class LearnSchedule:
    """Which environment steps take an Adam step (a config's ``batch_size``, ``train_every``)."""

    batch_size: int
    every: int = 1

    def count(self, step_number):
        """:func:`learn_count`: the Adam steps before ``step_number``."""
        return learn_count(step_number, self.batch_size, self.every)

    def due(self, step_number):
        """:func:`learns_at`: whether ``step_number`` takes one."""
        return learns_at(step_number, self.batch_size, self.every)

    def first_step(self, count: int) -> int:
        """:func:`first_step_of_count`."""
        return first_step_of_count(count, self.batch_size, self.every)


@dataclasses.dataclass(frozen=True)
class At:
    """An optimiser bound to one environment step: its Adam count and compiled phase.

    Works on one agent, as the optimiser does (vmap it over agents); the bound count is
    unbatched.
    """

    optimizer: Any
    count: Any  # [] int32 Adam steps before this environment step
    phase: Any  # static: the optimiser phase whose code runs
    due: Any = True  # whether this environment step takes an Adam step (train_every)

    @property
    def loss(self):
        """The loss the optimiser minimises (its ``network``, Double DQN, …)."""
        return self.optimizer.loss

    def q_values(self, params, state, obs):
        """Q ``[actions]`` at one observation, as the current parameters give it."""
        return self.optimizer.q_values(params, state, obs, self.count, self.phase)

    def learn(self, params, target_params, state, batch, discount, enabled):
        """``(params, state, loss)`` after one step on the loss (a no-op unless ``enabled``)."""
        return self.optimizer.learn(
            params, target_params, state, batch, discount, enabled, self.count, self.phase
        )

    def up_to_date(self, params, state):
        """``(params, state)`` with every parameter current (a sync's, a checkpoint's)."""
        return self.optimizer.up_to_date(params, state, self.count, self.phase)


@dataclasses.dataclass(frozen=True)
class Phase:
    """The code of one optimiser phase (``None``: the one that branches at run time)."""

    optimizer: Any
    schedule: LearnSchedule
    phase: Any = None

    @property
    def steady(self) -> bool:
        """Whether this is the steady phase (the memory is long full there)."""
        return self.phase == "steady"

    def at(self, step_number) -> At:
        """The optimiser at environment step ``step_number`` (before its Adam step)."""
        schedule = self.schedule
        due = True if schedule.every == 1 else schedule.due(step_number)
        return At(self.optimizer, schedule.count(step_number), self.phase, due)


def phase_step_spans(optimizer, schedule: LearnSchedule) -> tuple:
    """``((phase, first step, end step or None), ...)``: the environment steps of each phase.

    From ``optimizer.phase_starts()`` through :meth:`LearnSchedule.first_step` (Python ints);
    a phase ends where the next begins, the last one never (``None``).
    """
    firsts = [(phase, schedule.first_step(count)) for phase, count in optimizer.phase_starts()]
    ends = [first for _, first in firsts[1:]] + [None]
    return tuple((phase, first, end) for (phase, first), end in zip(firsts, ends, strict=True))


@dataclasses.dataclass(frozen=True)
class Plan:
    """The optimiser phases one program compiles, in the optimiser's order (static)."""

    optimizer: Any
    schedule: LearnSchedule
    phases: tuple

    @classmethod
    def reaching(cls, optimizer, schedule: LearnSchedule, first_step: int, last_step: int):
        """The phases whose steps meet ``[first_step, last_step]``: a program that only plays
        those steps compiles only their code (a short run compiles one phase of three)."""
        phases = tuple(
            phase
            for phase, start, stop in phase_step_spans(optimizer, schedule)
            if start <= last_step and (stop is None or first_step < stop)
        )
        return cls(optimizer, schedule, phases)

    @property
    def segmented(self) -> bool:
        """Whether the optimiser has several phases (an episode plays one loop per phase)."""
        return len(self.optimizer.phases) > 1

    @property
    def first(self) -> Phase:
        """The first compiled phase (its shapes are every phase's)."""
        return Phase(self.optimizer, self.schedule, self.phases[0])

    @property
    def any(self) -> Phase:
        """The one compiled phase, or the run-time branch over them."""
        return self.first if len(self.phases) == 1 else Phase(self.optimizer, self.schedule)

    def play(self, loop, first_step, end_step, play: Callable, settle: Callable):
        """Steps ``[first_step, end_step)``, each in the code of its optimiser phase.

        ``play(phase, lower, upper, loop) -> loop`` plays steps ``[lower, upper)`` in
        ``phase``'s code; ``settle(at, carry) -> carry`` brings every parameter up to date
        (``loop[0]`` is the carry). One loop per phase over the steps it holds (none for
        most episodes), so no step branches over the whole kernel: a ``lax.cond`` whose
        branches return the kernel and its moments can copy them on every step, at the
        cost of a dense Adam step. The bounds are unbatched under a vmap over seeds.
        """
        for phase, start, stop in phase_step_spans(self.optimizer, self.schedule):
            if phase not in self.phases:
                continue
            code = Phase(self.optimizer, self.schedule, phase)
            lower = jnp.clip(start, first_step, end_step)
            upper = end_step if stop is None else jnp.clip(stop, first_step, end_step)
            loop = play(code, lower, upper, loop)
            if stop is not None and self.optimizer.up_to_date_after(phase):
                # The phase's last step was this episode's: bring every parameter up to date.
                left = (first_step < stop) & (stop <= end_step)
                settled = functools.partial(settle, code.at(stop))
                loop = (jax.lax.cond(left, settled, lambda c: c, loop[0]), loop[1])
        return loop
