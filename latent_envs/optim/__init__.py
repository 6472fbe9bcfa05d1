"""Optimizers for latent (and parameter) behaviour optimization."""

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from ..envs.catalogue import FAMILY_NAMES, load_family
from .pgpe import PGPE
from .settings import ALGOS, SETTINGS, SearchSettings, search_settings

#: The paper's Latent PGPE settings per family (appendix "(Latent) PGPE"), from each family's
#: catalogue entry ``pgpe``; the families the paper does not optimize take Reacher's (Point Maze with
#: 100 generations).
PAPER_SETTINGS: Mapping[str, Mapping[str, Any]] = MappingProxyType({f: load_family(f).pgpe for f in FAMILY_NAMES})

__all__ = ["ALGOS", "PAPER_SETTINGS", "PGPE", "SETTINGS", "SearchSettings", "search_settings"]
