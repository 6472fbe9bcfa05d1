"""What the pipeline knows of a family of policies' env: the :class:`Family` protocol.

Two implementations: a catalogue family (:class:`~latent_envs.envs.catalogue.FamilySpec`, its tasks
written once in its module and simulated in one batch) and any Gymnasium env
(:class:`~latent_envs.envs.gym_family.GymFamily`, its own reward its one task, stepped through
Gymnasium's vector envs). A family is resolved once, where the user names it
(:func:`resolve_family`), and passed down as the object; nothing below asks which kind it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from .base import Simulator
from .catalogue import FamilySpec, TaskSpec, load_family
from .gym_family import GymFamily


@runtime_checkable
class Family(Protocol):
    """An env family as the policies, the engine, pre-training and the optimizers see it."""

    name: str  #: a catalogue family's name, or the Gymnasium id
    observation_low: np.ndarray  #: the box that standardises policy inputs
    observation_high: np.ndarray
    action_dim: int
    max_episode_steps: int  #: the horizon
    policy_sizes: Mapping[str, tuple[int, ...]]  #: hidden widths per size name
    autoencoder_lr: float  #: the Adam rate of its autoencoders by default
    pgpe: Mapping[str, Any]  #: the paper's Latent PGPE settings (``"paper"``)
    search: Mapping[str, Any]  #: the package's default search (``"default"``)

    @property
    def observation_dim(self) -> int: ...

    @property
    def task_ids(self) -> tuple[str, ...]:
        """The ids of its tasks."""

    def find_tasks(self, ids: Sequence[str]) -> list[TaskSpec]:
        """Its tasks named ``ids``; a ValueError for any other."""

    def probe_states(self) -> np.ndarray:
        """``(M, S)`` float32 states on which behaviours are compared (a ValueError where they are measured)."""

    def default_chunk(self, vectorization: str = "sync") -> int:
        """Episodes the engine steps together by default."""

    def simulator(self, capacity: int, threads: int = 1, vectorization: str = "sync") -> Simulator:
        """``capacity`` episode slots stepped together (:class:`~latent_envs.envs.Simulator`)."""

    def make_env(self, env_id: str, **kwargs: Any) -> gym.Env:
        """``gym.make`` of its task ``env_id``, as its policies see it; a ValueError for another env."""

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """``env`` as its policies see it (checked to be its env where that is known)."""

    def to_json(self) -> str | dict[str, Any]:
        """Its form in datasets and decoder cards (read back by :func:`resolve_family`)."""


def resolve_family(family: str | Mapping[str, Any] | Family) -> Family:
    """The :class:`Family` ``family`` names: a catalogue name's entry, the
    :class:`~latent_envs.envs.gym_family.GymFamily` of a JSON form (as datasets and cards store it; nothing
    is imported), or the family itself. An env id outside the catalogue is measured first
    (:func:`latent_envs.pretraining.probes.profile_env`)."""
    if isinstance(family, str):
        return load_family(family)
    if isinstance(family, Mapping):
        return GymFamily.from_json(family)
    if not isinstance(family, Family):
        raise ValueError(f"not a family: a {type(family).__name__} (a catalogue name, a GymFamily or its JSON)")
    return family


__all__ = ["Family", "FamilySpec", "GymFamily", "resolve_family"]
