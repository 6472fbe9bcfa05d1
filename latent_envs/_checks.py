"""Argument checks shared by the public API: one message per kind of bad value."""

from __future__ import annotations

import math
import os

import numpy as np

#: seeds and policy indices are below this (NumPy's and torch's seeds take 64-bit integers)
MAX_SEED = 2**63


def check_integer(name: str, value: object, low: int = 1, high: int | None = None) -> int:
    """``int(value)``, or a ValueError naming ``name`` unless ``value`` is an integer (a Python or
    NumPy one, not a bool) in ``[low, high)``."""
    if (not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low
            or (high is not None and value >= high)):
        if high is not None:
            if high >= 2**31 and high & (high - 1) == 0:
                kind = f"an integer in [{low}, 2**{high.bit_length() - 1})"
            else:
                kind = f"an integer from {low} to {high - 1:,}"
        else:
            kind = {0: "a non-negative integer", 1: "a positive integer"}.get(low, f"an integer >= {low}")
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return int(value)


def check_number(name: str, value: object, low: float = 0.0, high: float = float("inf"),
                 low_inclusive: bool = False) -> float:
    """``float(value)``, or a ValueError naming ``name`` unless ``value`` is a finite real number
    (not a bool, nor a string) above ``low`` (or at it, with ``low_inclusive``) and at most ``high``."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if ok:
        number = float(value)
        ok = math.isfinite(number) and (number >= low if low_inclusive else number > low) and number <= high
    if not ok:
        bound = f"{'>=' if low_inclusive else '>'} {low:g}" + (f" and <= {high:g}" if math.isfinite(high) else "")
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return number


def memory_bytes() -> int:
    """This machine's physical memory in bytes."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(what: str, nbytes: int) -> None:
    """A ValueError before an allocation of ``nbytes`` (holding ``what``) larger than this machine's memory."""
    total = memory_bytes()
    if nbytes > total:
        raise ValueError(f"{what} would need {nbytes / 2**30:,.1f} GiB, more than this machine's "
                         f"{total / 2**30:,.1f} GiB of memory")
