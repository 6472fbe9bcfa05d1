"""Swimmer with five behavioural tasks (Gymnasium's Swimmer-v5 dynamics and observation)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.envs.mujoco.swimmer_v5 import SwimmerEnv

from .features import squared_action
from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features


class SwimmerTaskEnv(MujocoTaskEnv, SwimmerEnv):
    """Swimmer (three-link planar robot in a viscous fluid, 2 actuated joints) with a behavioural task.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: torques on the two rotors (Swimmer-v5).

    ## Observation Space
    ``Box(-inf, inf, (8,), float64)``: Swimmer-v5's ``qpos[2:]`` (heading, 2 rotor angles) and
    ``qvel`` (x, y and angular velocity of the front tip, 2 rotor velocities).

    ## Rewards
    ``x_velocity``, ``y_velocity``: the front tip's displacement over the step / dt (as Swimmer-v5);
    ``yaw_velocity``: the heading's (``free_body_rot``, positive counter-clockwise) change / dt.
    ``SwimmerStandard-v0`` is Swimmer-v5's reward, ``x_velocity - 1e-4 * sum(action**2)``; the
    others give 1 per step while the condition holds: ``SwimmerForward-v0`` ``x_velocity > 0.2``,
    ``SwimmerBackward-v0`` ``x_velocity < -0.2``, ``SwimmerTurnLeft-v0`` ``yaw_velocity > 0.6``,
    ``SwimmerTurnRight-v0`` ``yaw_velocity < -0.6``.

    ## Starting State
    Swimmer-v5's: ``init_qpos``/``init_qvel`` plus U(-0.1, 0.1) noise.

    ## Episode End
    No termination; truncation at 1000 steps.

    ## Arguments
    ``task``: a Swimmer task id (default ``"SwimmerForward-v0"``); the rendering keywords of
    Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords
    that would change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/SwimmerTurnLeft-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "swimmer"

    def __init__(self, task: str = "SwimmerForward-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    @staticmethod
    def observe(state: State) -> np.ndarray:
        return np.concatenate([state["qpos"][..., 2:], state["qvel"]], axis=-1)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        qpos, old, dt = after["qpos"], before["qpos"], params["dt"]
        x_velocity = (qpos[..., 0] - old[..., 0]) / dt
        features = {
            "x_velocity": x_velocity,
            "y_velocity": (qpos[..., 1] - old[..., 1]) / dt,
            "yaw_velocity": (qpos[..., 2] - old[..., 2]) / dt,
            "reward": params["forward_reward_weight"] * x_velocity
            - params["ctrl_cost_weight"] * squared_action(after),
        }
        return features, memory


ENV = SwimmerTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, SwimmerTaskEnv)
