"""How policies see an env: they act in ``[-1, 1]``, whatever the env's action box.

Every family's policies end in ``tanh``. Where an env's action box is not ``[-1, 1]`` (Pusher's
is ``[-2, 2]``), a policy's action is mapped onto it by Gymnasium's own ``RescaleAction`` in a
single env, and by the same map (:func:`unit_action_map`, Gymnasium's ``rescale_box``) over a
batch in a simulator, so both paths send the env the same numbers.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import FlattenObservation, RescaleAction
from gymnasium.wrappers.utils import rescale_box


class _Rebuilt:
    """A Gymnasium wrapper that pickles (and copies) by its constructor arguments: Gymnasium's
    transform wrappers hold local functions, which do not pickle."""

    def __reduce__(self) -> tuple[Any, tuple[gym.Env]]:
        return functools.partial(type(self), **self._saved_kwargs), (self.env,)


class Flattened(_Rebuilt, FlattenObservation):
    """Gymnasium's ``FlattenObservation``, picklable."""


class Rescaled(_Rebuilt, RescaleAction):
    """Gymnasium's ``RescaleAction``, picklable."""


def is_unit_box(space: spaces.Box) -> bool:
    """Whether ``space`` is ``[-1, 1]`` in every dimension."""
    return bool(np.all(space.low == -1.0) and np.all(space.high == 1.0))


def unit_action_map(space: spaces.Box) -> Callable[[np.ndarray], np.ndarray] | None:
    """The map of ``[-1, 1]`` actions (of any leading batch shape) onto the bounded box
    ``space``, as ``RescaleAction`` applies it; None where ``space`` is ``[-1, 1]``."""
    if is_unit_box(space):
        return None
    return rescale_box(space, np.full(space.shape, -1, space.dtype), np.full(space.shape, 1, space.dtype))[2]


def act_in_unit_box(env: gym.Env) -> gym.Env:
    """``env`` with a ``[-1, 1]`` action box: wrapped in ``RescaleAction`` where its bounded
    ``Box`` is another."""
    act = env.action_space
    if is_unit_box(act):
        return env
    return Rescaled(env, np.full(act.shape, -1, act.dtype), np.full(act.shape, 1, act.dtype))
