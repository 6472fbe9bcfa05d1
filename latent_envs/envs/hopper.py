"""Hopper with four behavioural tasks (Gymnasium's Hopper-v5 dynamics and observation)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from gymnasium.envs.mujoco.hopper_v5 import HopperEnv

from .features import planar_walker, planar_walker_observation
from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features


class HopperTaskEnv(MujocoTaskEnv, HopperEnv):
    """Hopper (one-legged robot, 3 actuated joints) with a behavioural task.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: torques on the thigh, leg and foot hinges (Hopper-v5).

    ## Observation Space
    ``Box(-inf, inf, (11,), float64)``: Hopper-v5's ``qpos[1:]`` (z, torso angle, 3 joint
    angles) and ``clip(qvel, -10, 10)``.

    ## Rewards
    1 per step while the condition holds, else 0 (``x_velocity = dx / dt`` of the torso, as
    Hopper-v5 computes it): ``HopperForward-v0`` ``x_velocity > 1``; ``HopperBackward-v0``
    ``x_velocity < -1``; ``HopperStandstill-v0`` ``-0.05 <= x_velocity <= 0.05``;
    ``HopperJump-v0`` torso ``z > 1.3``.

    ## Starting State
    Hopper-v5's: ``init_qpos``/``init_qvel`` plus U(-0.005, 0.005) noise.

    ## Episode End
    Termination: when unhealthy, as Hopper-v5 (z <= 0.7, |torso angle| >= 0.2, or any of
    ``qpos[2:]``, ``qvel`` outside (-100, 100); ranges in ``tasks/hopper.json``).
    Truncation: 1000 steps.

    ## Arguments
    ``task``: a Hopper task id (default ``"HopperForward-v0"``); the rendering keywords of
    Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords
    that would change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/HopperJump-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "hopper"

    def __init__(self, task: str = "HopperForward-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    observe = staticmethod(planar_walker_observation)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        return planar_walker(before, after, params), memory


ENV = HopperTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, HopperTaskEnv)
