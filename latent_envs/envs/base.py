"""What every task env shares: the compiled task (reward + termination) and the simulator protocol.

A family's physics and features are written once as functions over a batch of states.
:class:`TaskEnv` envs call them with a batch of one; :mod:`latent_envs.rollout.engine` drives a
:class:`Simulator` that calls the same functions on thousands of episodes at once.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.error import ResetNeeded

from .catalogue import TaskSpec, find_task, load_family
from .rewards import Features, Reward, make_reward

Slots = np.ndarray | slice


@dataclass(frozen=True)
class Task:
    """A catalogue task compiled into its vectorized reward and termination."""

    spec: TaskSpec
    reward: Reward = field(repr=False)

    @classmethod
    def from_id(cls, task_id: str, family: str | None = None) -> Task:
        spec = find_task(task_id)
        if family is not None and spec.family != family:
            family_tasks = ", ".join(load_family(family).tasks)
            raise ValueError(f"task {task_id!r} belongs to {spec.family}, not {family} ({family_tasks})")
        return cls.of(spec)

    @classmethod
    def of(cls, spec: TaskSpec) -> Task:
        """``spec`` compiled (a user's reward function as it is)."""
        return cls(spec, spec.reward if callable(spec.reward) else make_reward(spec.reward))

    def __reduce__(self) -> tuple[Any, tuple[TaskSpec]]:
        """Pickle (and copy) as its spec (a catalogue task by reference, a user's by value)."""
        return Task.of, (self.spec,)

    def terminated(self, features: Features) -> np.ndarray:
        """``(n,)`` bool: the episodes this step ends (a scalar for the features of one step)."""
        name = self.spec.terminates_when
        if name is None:
            first = next(iter(features.values()))
            return np.zeros(first.shape[:1], dtype=bool) if getattr(first, "ndim", 0) else np.False_
        return features[name]

    def score(self, features: Features) -> tuple[np.ndarray, np.ndarray]:
        """``(reward (n,) float64, terminated (n,) bool)`` of one step (scalars for scalar features)."""
        terminated = self.terminated(features)
        return self.reward(features, terminated), terminated


def action_error(action: Any, space: Any) -> str:
    """The message for an action a task env cannot take: wrong shape, or not finite."""
    shape = np.shape(action)
    if shape != space.shape:
        return f"action must have shape {space.shape} (the action space {space}), got shape {shape}: {action!r}"
    return f"action must be finite, got {action!r}"


class TaskEnv:
    """The step every task env shares: check the action, advance the family's physics, score the
    step's features with the task (one definition of reward and termination for the env and the
    engine). A family's env provides :attr:`started`, :meth:`advance` and, where it checks more
    than the action's shape, :meth:`check_action`; it lists ``TaskEnv`` before its Gymnasium base,
    whose ``step`` it replaces."""

    task: Task
    action_space: Any

    @property
    def started(self) -> bool:
        """Whether ``reset`` was called."""
        raise NotImplementedError

    def advance(self, action: np.ndarray) -> tuple[np.ndarray, Features]:
        """Apply ``action``: the next observation and the step's features."""
        raise NotImplementedError

    def check_action(self, action: Any) -> np.ndarray:
        """``action``, checked: a ValueError unless it has the action space's shape."""
        if np.shape(action) != self.action_space.shape:
            raise ValueError(action_error(action, self.action_space))
        return action

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = self.check_action(action)
        if not self.started:
            raise ResetNeeded("call reset() before step()")
        obs, features = self.advance(action)
        reward, terminated = self.task.score(features)
        return obs, float(reward), bool(terminated), False, features


class Simulator(ABC):
    """A fixed number of episode *slots* of one family, stepped together.

    The engine starts an episode in a free slot as soon as another ends (continuous batching),
    so the batch stays full until the queue of episodes runs dry. Every call names the slots
    it acts on: a sorted int array of distinct slot indices, or ``slice(None)`` for all.
    """

    family: str
    capacity: int
    #: torch threads for the policy forward while this simulator runs (None: leave as set)
    torch_threads: int | None = None

    @abstractmethod
    def start(self, slots: Slots, seeds: np.ndarray) -> None:
        """Begin an episode in each slot, slot ``k`` where ``env.reset(seed=seeds[k])`` would."""

    @abstractmethod
    def observe(self, slots: Slots) -> np.ndarray:
        """``(len(slots), S)`` observations."""

    @abstractmethod
    def step(self, slots: Slots, actions: np.ndarray) -> Features:
        """Apply ``(len(slots), A)`` actions in ``[-1, 1]``, the policies' (mapped onto the env's
        action box where it is another: :mod:`latent_envs.envs.wrappers`); return the step's
        features of those slots."""

    def close(self) -> None:  # noqa: B027 - most simulators hold nothing to release
        """Release what it holds (worker processes, sub-envs)."""
