"""The task environments, one module per family, and their registration with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from ..catalogue import FAMILY_NAMES, load_family
from .base import Simulator, Task
from .half_cheetah import HalfCheetahTaskEnv
from .hopper import HopperTaskEnv
from .mountain_car import MountainCarEnv, MountainCarSimulator
from .mujoco import MujocoSimulator, MujocoTaskEnv
from .reacher import ReacherTaskEnv

ENV_CLASSES: dict[str, type[gym.Env]] = {
    "mountaincar": MountainCarEnv,
    "reacher": ReacherTaskEnv,
    "hopper": HopperTaskEnv,
    "halfcheetah": HalfCheetahTaskEnv,
}


def make_simulator(family: str, capacity: int, threads: int = 0) -> Simulator:
    """A batched simulator of ``family`` for up to ``capacity`` episodes at once."""
    if family == "mountaincar":
        return MountainCarSimulator(capacity)
    return MujocoSimulator(ENV_CLASSES[family], capacity, threads)


def register_tasks() -> None:
    """Register every catalogue task as ``latent_envs/<Task>-v0`` and its latent twin
    ``latent_envs/Latent<Task>-v0`` (decoder: the family's bundled one; idempotent)."""
    for family in FAMILY_NAMES:
        env_cls = ENV_CLASSES[family]
        spec = load_family(family)
        for task in spec.tasks.values():
            if task.env_id not in gym.registry:
                gym.register(
                    id=task.env_id,
                    entry_point=f"{env_cls.__module__}:{env_cls.__name__}",
                    kwargs={"task": task.id},
                    max_episode_steps=spec.max_episode_steps,
                )
            if task.latent_env_id not in gym.registry:
                gym.register(
                    id=task.latent_env_id,
                    entry_point="latent_envs.latent_env:LatentActionEnv",
                    vector_entry_point="latent_envs.latent_env:LatentVectorEnv",
                    kwargs={"env": task.env_id, "decoder": spec.latent_decoder},
                )


__all__ = [
    "ENV_CLASSES", "HalfCheetahTaskEnv", "HopperTaskEnv", "MountainCarEnv", "MujocoSimulator",
    "MujocoTaskEnv", "ReacherTaskEnv", "Simulator", "Task", "make_simulator", "register_tasks",
]
