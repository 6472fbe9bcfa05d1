"""Mountain Car (continuous) with four behavioural tasks.

The Gymnasium env is ``MountainCarContinuous-v0`` itself with a task's reward and termination;
:func:`dynamics` is its physics over a batch of cars for the engine, reproducing its
float32/float64 arithmetic so that trajectories are bit-identical (tested step for step).
:func:`measure` and the rewards are written once for both: arrays for a batch, scalars for one.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv

from .base import Simulator, Slots, Task, TaskEnv, action_error
from .catalogue import load_family
from .rewards import Features

MIN_POSITION, MAX_POSITION, MAX_SPEED, POWER = -1.2, 0.6, 0.07, 0.0015
FAMILY = "mountaincar"
_FLOAT32 = np.dtype(np.float32)


def initial_position(rng: np.random.Generator) -> float:
    """The starting position Gymnasium draws at reset: U(-0.6, -0.4), velocity 0."""
    return rng.uniform(low=-0.6, high=-0.4)


def dynamics(position: np.ndarray, velocity: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``n`` cars: ``(n,)`` position and velocity, ``(n,)`` float32 action.

    The state is float64 before the first step (as Gymnasium's reset leaves it) and float32
    after; both are handled, and the result is float32, as in Gymnasium.
    """
    clipped = (action < -1.0) | (action > 1.0)
    slope = np.cos((3 * position).astype(np.float64)) * 0.0025
    # Gymnasium computes an in-range push in float32 and a clipped one (a Python float) in float64.
    push = (action * np.float32(POWER) - slope.astype(np.float32)).astype(np.float64)
    if clipped.any():  # never for the policies' tanh actions
        push = np.where(clipped, np.where(action > 0, POWER, -POWER) - slope, push)
    # np.clip's bounds, as two ufuncs (np.clip's wrapper costs more than the arithmetic on a few cars)
    velocity = np.minimum(np.maximum(velocity + push.astype(velocity.dtype), -MAX_SPEED), MAX_SPEED)
    position = np.minimum(np.maximum(position + velocity, MIN_POSITION), MAX_POSITION)
    velocity = np.where((position == MIN_POSITION) & (velocity < 0), 0, velocity)
    return position.astype(np.float32), velocity.astype(np.float32)


def goal_parameters() -> dict[str, float]:
    """The family's goal thresholds (catalogue ``parameters``) rounded to float32, as Gymnasium
    compares its float32 state with them: one car's Python floats and a batch's float32 arrays
    then reach a goal at the same positions."""
    return {name: float(np.float32(value)) for name, value in load_family(FAMILY).parameters.items()}


def measure(position: np.ndarray, velocity: np.ndarray, action: np.ndarray, params: Mapping[str, float]) -> Features:
    """The features the rewards and terminations of the catalogue read, after a step.

    ``(n,)`` arrays for a batch of cars, or numpy scalars for one car (the Gymnasium env):
    only operators and ufuncs, which numpy applies to both alike.
    """
    return {
        "position": position,
        "velocity": velocity,
        "height": np.sin(3.0 * np.float64(position)) * 0.45 + 0.55,
        "action": action,
        "at_right_goal": (position >= params["right_goal_position"]) & (velocity >= params["right_goal_velocity"]),
        "at_left_goal": position <= params["left_goal_position"],
    }


class MountainCarEnv(TaskEnv, Continuous_MountainCarEnv):
    """Mountain Car (continuous) with a behavioural task.

    ## Description
    A car in a sinusoidal valley (Moore, 1990): Gymnasium's ``MountainCarContinuous-v0`` (its
    physics, reset and rendering, inherited), with a behavioural task deciding what is rewarded
    and where the episode ends. :func:`dynamics` is the same physics over a batch of cars, for
    the engine; the features and rewards are one definition for both.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: the push. Actions are cast to float32; values outside
    ``[-1, 1]`` are clipped by the physics, as in Gymnasium. An action of another shape, or a
    NaN, raises ``ValueError``.

    ## Observation Space
    ``Box([-1.2, -0.07], [0.6, 0.07], (2,), float32)``: position and velocity.

    ## Rewards
    - ``MountainCarStandard-v0``: ``-0.1 a^2`` per step, ``+100`` on reaching ``p >= 0.45``.
    - ``MountainCarLeft-v0``: the same with the goal on the left hill top, ``p <= -1.1``.
    - ``MountainCarSpeed-v0``: ``v^2`` per step.
    - ``MountainCarHeight-v0``: ``h^2`` per step where ``h = 0.45 sin(3p) + 0.55 >= 0.2``.

    ## Starting State
    Position ``U(-0.6, -0.4)``, velocity 0 (Gymnasium's reset).

    ## Episode End
    Termination: the right goal (``p >= 0.45`` and ``v >= 0``) for standard, speed and height;
    the left goal (``p <= -1.1``) for left. Truncation: 999 steps (``gym.make``'s ``TimeLimit``).

    ## Arguments
    ``task``: a Mountain Car task id (default ``"MountainCarStandard-v0"``); ``render_mode``:
    ``"human"`` or ``"rgb_array"`` (Gymnasium's renderer; needs ``pygame``:
    ``pip install "latent-envs[render]"``).

    ## Info
    The step's features as numpy scalars: ``position``, ``velocity``, ``height``, ``action``,
    ``at_right_goal``, ``at_left_goal``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/MountainCarSpeed-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    def __init__(self, task: str = "MountainCarStandard-v0", render_mode: str | None = None):
        super().__init__(render_mode=render_mode)
        self.state: np.ndarray | None = None
        self.task = Task.from_id(task, FAMILY)
        self._params = goal_parameters()

    @property
    def started(self) -> bool:
        return self.state is not None

    def check_action(self, action: Any) -> np.ndarray:
        """``action`` as float32, a ValueError unless it is one finite push."""
        if type(action) is not np.ndarray or action.dtype is not _FLOAT32:
            action = np.asarray(action, dtype=np.float32)
        if action.shape != (1,) or action[0] != action[0]:
            raise ValueError(action_error(action, self.action_space))
        return action

    def advance(self, action: np.ndarray) -> tuple[np.ndarray, Features]:
        obs = Continuous_MountainCarEnv.step(self, action)[0]  # Gymnasium's physics, without its reward
        position, velocity = obs.tolist()  # Python floats: the same values, scalar arithmetic
        return obs, measure(position, velocity, action.item(), self._params)


class MountainCarSimulator(Simulator):
    """Vectorized numpy Mountain Car: ``capacity`` cars stepped by :func:`dynamics`."""

    family = FAMILY

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._params = goal_parameters()
        # Gymnasium's state is float64 until the first step, float32 after: keep both.
        self._start = np.zeros(capacity)
        self._fresh = np.zeros(capacity, dtype=bool)
        self._position = np.zeros(capacity, dtype=np.float32)
        self._velocity = np.zeros(capacity, dtype=np.float32)

    def start(self, slots: Slots, seeds: np.ndarray) -> None:
        self._start[slots] = [initial_position(np.random.default_rng(int(s))) for s in seeds]
        self._fresh[slots] = True

    def observe(self, slots: Slots) -> np.ndarray:
        fresh = self._fresh[slots]
        obs = np.empty((fresh.size, 2), dtype=np.float32)
        obs[:, 0], obs[:, 1] = self._position[slots], self._velocity[slots]
        if fresh.any():
            obs[fresh] = np.stack([self._start[slots][fresh], np.zeros(fresh.sum())], axis=1)
        return obs

    def step(self, slots: Slots, actions: np.ndarray) -> Features:
        action = np.asarray(actions, dtype=np.float32).reshape(-1)
        fresh = self._fresh[slots]
        position, velocity = dynamics(self._position[slots], self._velocity[slots], action)
        if fresh.any():
            where = np.flatnonzero(fresh)
            position[where], velocity[where] = dynamics(self._start[slots][where], np.zeros(where.size), action[where])
            self._fresh[slots] = False
        self._position[slots], self._velocity[slots] = position, velocity
        return measure(position, velocity, action, self._params)


ENV = MountainCarEnv


def simulator(capacity: int, threads: int = 1) -> MountainCarSimulator:
    """``capacity`` cars stepped by :func:`dynamics` (numpy on one thread: ``threads`` is unused)."""
    return MountainCarSimulator(capacity)
