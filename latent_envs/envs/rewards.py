"""Reward kinds: vectorized functions of a batch of per-step features.

A task's reward is a catalogue entry such as ``{"kind": "indicator", "feature": "x_velocity",
"above": 1.0}``; :func:`make_reward` turns it into ``reward(features, terminated) -> (n,)``
float64. The same function scores a batch of thousands (the engine) and a single step (the
Gymnasium env, whose features are numpy scalars): every kind is written with arithmetic
operators, which numpy applies to arrays and scalars alike, so a single step costs a few
scalar operations and not a round of array calls.

Kinds:

``goal``       ``bonus * terminated - action_cost * sum(action**2)`` (Gymnasium's Mountain Car;
               ``action`` is ``(n,)`` for one action dimension, else ``(n, A)``).
``square``     ``feature**2`` where ``feature >= min`` (default: everywhere), else 0.
``indicator``  1 where ``feature > above``, ``feature < below`` or ``lo <= feature <= hi``
               (``between: [lo, hi]``), else 0.
``feature``    the feature itself (a feature that is already a per-step reward, e.g. a flip count).

Each kind is a small frozen dataclass, so a compiled task pickles and compares by value.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

Features = Mapping[str, np.ndarray]
Reward = Callable[[Features, np.ndarray], np.ndarray]


def _feature(features: Features, name: str) -> np.ndarray:
    try:
        return np.float64(features[name])
    except KeyError:
        raise KeyError(f"reward needs feature {name!r}; this family measures {sorted(features)}") from None


@dataclass(frozen=True)
class Goal:
    bonus: float
    action_cost: float

    def __call__(self, features: Features, terminated: np.ndarray) -> np.ndarray:
        action = _feature(features, "action")
        square = action * action
        return terminated * self.bonus - (square if square.ndim < 2 else square.sum(axis=-1)) * self.action_cost


@dataclass(frozen=True)
class Square:
    feature: str
    min: float | None = None

    def __call__(self, features: Features, terminated: np.ndarray) -> np.ndarray:
        value = _feature(features, self.feature)
        return value * value if self.min is None else value * value * (value >= self.min)


@dataclass(frozen=True)
class Indicator:
    feature: str
    above: float | None = None
    below: float | None = None
    between: tuple[float, float] | None = None

    def __call__(self, features: Features, terminated: np.ndarray) -> np.ndarray:
        value = _feature(features, self.feature)
        if self.above is not None:
            return (value > self.above) * 1.0
        if self.below is not None:
            return (value < self.below) * 1.0
        lo, hi = self.between
        return ((value >= lo) & (value <= hi)) * 1.0


@dataclass(frozen=True)
class Feature:
    feature: str

    def __call__(self, features: Features, terminated: np.ndarray) -> np.ndarray:
        return _feature(features, self.feature)


#: the keys each kind of reward needs, and those it may take
_REWARD_KEYS = {"goal": (("bonus", "action_cost"), ()), "square": (("feature",), ("min",)),
                "indicator": (("feature",), ("above", "below", "between")), "feature": (("feature",), ())}


def make_reward(spec: Mapping[str, Any]) -> Reward:
    """Build the vectorized reward function a catalogue entry describes; a ValueError naming a
    missing, unknown or malformed key."""
    kind = spec.get("kind")
    if kind not in _REWARD_KEYS:
        raise ValueError(f"unknown reward kind {kind!r} in {dict(spec)}; known: {', '.join(_REWARD_KEYS)}")
    needed, optional = _REWARD_KEYS[kind]
    if set(needed) - set(spec) or set(spec) - {"kind", *needed, *optional}:
        may = f", and may take {' or '.join(optional)}" if optional else ""
        raise ValueError(f"a {kind} reward needs {' and '.join(needed)}{may}; got {dict(spec)}")
    bounds = [key for key in optional if key in spec]
    if kind == "indicator" and len(bounds) != 1:
        raise ValueError(f"indicator reward needs exactly one of above/below/between, got {dict(spec)}")
    if not isinstance(spec.get("feature", ""), str):
        raise ValueError(f"a malformed {kind} reward (feature must name a feature): {dict(spec)}")
    try:
        if kind == "goal":
            return Goal(float(spec["bonus"]), float(spec["action_cost"]))
        if kind == "square":
            return Square(spec["feature"], None if spec.get("min") is None else float(spec["min"]))
        if kind == "indicator":
            if "between" in spec:
                lo, hi = (float(x) for x in spec["between"])
                return Indicator(spec["feature"], between=(lo, hi))
            return Indicator(spec["feature"], **{bounds[0]: float(spec[bounds[0]])})
        return Feature(spec["feature"])
    except (TypeError, ValueError) as error:
        raise ValueError(f"a malformed {kind} reward ({error}): {dict(spec)}") from None
