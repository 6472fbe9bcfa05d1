"""Reward kinds: vectorized functions of a batch of per-step features.

A task's reward is a catalogue entry such as ``{"kind": "indicator", "feature": "x_velocity",
"above": 1.0}``; :func:`make_reward` turns it into ``reward(features, terminated) -> (n,)``
float64. The same function scores a batch of one (the Gymnasium env) and a batch of
thousands (the engine).

Kinds:

``goal``       ``bonus * terminated - action_cost * sum(action**2)`` (Gymnasium's Mountain Car).
``square``     ``feature**2`` where ``feature >= min`` (default: everywhere), else 0.
``indicator``  1 where ``feature > above``, ``feature < below`` or ``lo <= feature <= hi``
               (``between: [lo, hi]``), else 0.
``feature``    the feature itself (a feature that is already a per-step reward, e.g. a flip count).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

Features = Mapping[str, np.ndarray]
Reward = Callable[[Features, np.ndarray], np.ndarray]


def _feature(features: Features, name: str) -> np.ndarray:
    try:
        return features[name]
    except KeyError:
        raise KeyError(f"reward needs feature {name!r}; this family measures {sorted(features)}") from None


def make_reward(spec: Mapping[str, Any]) -> Reward:
    """Build the vectorized reward function a catalogue entry describes."""
    kind = spec.get("kind")
    if kind == "goal":
        bonus, cost = float(spec["bonus"]), float(spec["action_cost"])

        def goal(features: Features, terminated: np.ndarray) -> np.ndarray:
            action = _feature(features, "action").astype(np.float64)
            return np.where(terminated, bonus, 0.0) - np.square(action).sum(axis=-1) * cost

        return goal
    if kind == "square":
        name, low = spec["feature"], spec.get("min")

        def square(features: Features, terminated: np.ndarray) -> np.ndarray:
            value = _feature(features, name).astype(np.float64)
            out = np.square(value)
            return out if low is None else np.where(value >= low, out, 0.0)

        return square
    if kind == "indicator":
        name = spec["feature"]
        bounds = [key for key in ("above", "below", "between") if key in spec]
        if len(bounds) != 1:
            raise ValueError(f"indicator reward needs exactly one of above/below/between, got {dict(spec)}")
        if "above" in spec:
            above = float(spec["above"])
            test: Callable[[np.ndarray], np.ndarray] = lambda v: v > above  # noqa: E731
        elif "below" in spec:
            below = float(spec["below"])
            test = lambda v: v < below  # noqa: E731
        else:
            lo, hi = (float(x) for x in spec["between"])
            test = lambda v: (v >= lo) & (v <= hi)  # noqa: E731

        def indicator(features: Features, terminated: np.ndarray) -> np.ndarray:
            return test(_feature(features, name)).astype(np.float64)

        return indicator
    if kind == "feature":
        name = spec["feature"]

        def feature(features: Features, terminated: np.ndarray) -> np.ndarray:
            return _feature(features, name).astype(np.float64)

        return feature
    raise ValueError(f"unknown reward kind {kind!r} in {dict(spec)}; known: goal, square, indicator, feature")
