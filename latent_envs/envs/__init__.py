"""The task environments, one module per family, and their registration with Gymnasium.

A family's module (named by its catalogue entry's ``module``) is a :class:`FamilyModule`: it
defines ``ENV``, its Gymnasium env class, and ``simulator(capacity, threads)``, its batched
simulator for the engine. Nothing outside a family's module and its catalogue file names it.
"""

from __future__ import annotations

import functools
import importlib
from typing import Protocol, cast

import gymnasium as gym

from .base import Simulator, Task
from .catalogue import FAMILY_NAMES, load_family
from .registration import register_with_gymnasium


class FamilyModule(Protocol):
    """What a family's module defines."""

    #: the Gymnasium env: ``ENV(task=<task id>, render_mode=...)``
    ENV: type[gym.Env]

    @staticmethod
    def simulator(capacity: int, threads: int) -> Simulator:
        """``capacity`` episode slots stepped together, on at most ``threads`` threads."""


@functools.cache
def family_module(family: str) -> FamilyModule:
    """The (imported) module that defines ``family``'s env and simulator."""
    return cast(FamilyModule, importlib.import_module(load_family(family).module))


def make_simulator(family: str, capacity: int, threads: int = 1) -> Simulator:
    """A batched simulator of ``family`` for up to ``capacity`` episodes at once."""
    return family_module(family).simulator(capacity, threads)


#: the latent env of any Gymnasium env: ``gym.make(LATENT_ID, env="Pendulum-v1", decoder=DIR)``
LATENT_ID = "latent_envs/Latent-v0"


def register_tasks() -> None:
    """Register every catalogue task as ``latent_envs/<Task>-v0`` and its latent twin
    ``latent_envs/Latent<Task>-v0`` (decoder: the family's bundled one), and :data:`LATENT_ID`
    (idempotent)."""
    if LATENT_ID not in gym.registry:
        gym.register(id=LATENT_ID, entry_point="latent_envs.latent.latent_env:LatentActionEnv",
                     vector_entry_point="latent_envs.latent.latent_env:LatentVectorEnv")
    for family in FAMILY_NAMES:
        for task in load_family(family).tasks.values():
            register_with_gymnasium(task)


__all__ = ["LATENT_ID", "FamilyModule", "Simulator", "Task", "family_module", "make_simulator", "register_tasks"]
