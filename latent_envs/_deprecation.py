"""Old spellings kept for one release, with a ``DeprecationWarning`` that names the new one."""

from __future__ import annotations

import warnings


def deprecated(old: str, new: str) -> None:
    """Warn (at the caller's caller) that ``old`` is deprecated in favour of ``new``."""
    warnings.warn(f"{old} is deprecated and will be removed in the next release: use {new}", DeprecationWarning,
                  stacklevel=3)
