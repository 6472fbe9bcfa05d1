"""Argument checks shared by the public API: one message per kind of bad value."""

from __future__ import annotations

import numpy as np


def check_integer(name: str, value: object, low: int = 1, high: int | None = None) -> int:
    """``int(value)``, or a ValueError naming ``name`` unless ``value`` is an integer (a Python or
    NumPy one, not a bool) in ``[low, high)``."""
    if (not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low
            or (high is not None and value >= high)):
        if high is not None:
            kind = f"an integer in [{low}, {high})"
        else:
            kind = {0: "a non-negative integer", 1: "a positive integer"}.get(low, f"an integer >= {low}")
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return int(value)
