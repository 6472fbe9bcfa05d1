"""Ant with five behavioural tasks (Gymnasium's Ant-v5 dynamics, its observation without contact forces)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
from gymnasium.envs.mujoco.ant_v5 import AntEnv

from .features import squared_action
from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features


def heading(qpos: np.ndarray) -> np.ndarray:
    """The torso's yaw (radians, counter-clockwise about z) from the free joint's quaternion ``qpos[3:7]``."""
    w, x, y, z = qpos[..., 3], qpos[..., 4], qpos[..., 5], qpos[..., 6]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class AntTaskEnv(MujocoTaskEnv, AntEnv):
    """Ant (quadruped on a free torso, 8 actuated joints) with a behavioural task.

    ## Action Space
    ``Box(-1, 1, (8,), float32)``: torques on the four hips and four ankles (Ant-v5).

    ## Observation Space
    ``Box(-inf, inf, (27,), float64)``: Ant-v5's ``qpos[2:]`` (torso height and orientation
    quaternion, 8 joint angles) and ``qvel``, the observation of
    ``gym.make("Ant-v5", include_cfrc_ext_in_observation=False)`` (and of Ant-v4's default). The
    contact forces are left out: ``mujoco.batch`` does not compute them.

    ## Rewards
    ``x_velocity``, ``y_velocity``: the torso's displacement over the step / dt, as Ant-v5 computes
    it; ``yaw_velocity``: the torso heading's change over the step (wrapped to [-pi, pi)) / dt.
    ``AntStandard-v0`` is Ant-v5's reward without the contact cost, ``x_velocity + healthy - 0.5 *
    sum(action**2)``: that of ``gym.make("Ant-v5", include_cfrc_ext_in_observation=False,
    contact_cost_weight=0)`` and of Ant-v4's default. The others give 1 per step while the
    condition holds: ``AntForward-v0`` ``x_velocity > 1``; ``AntBackward-v0``
    ``x_velocity < -1``; ``AntTurnLeft-v0`` ``yaw_velocity > 1``; ``AntTurnRight-v0``
    ``yaw_velocity < -1``.

    ## Starting State
    Ant-v5's: ``init_qpos`` plus U(-0.1, 0.1), ``init_qvel`` plus 0.1 N(0, 1).

    ## Episode End
    Termination: when unhealthy, as Ant-v5 (torso z outside [0.2, 1], or a non-finite state;
    ranges in ``tasks/ant.json``). Truncation: 1000 steps.

    ## Arguments
    ``task``: an Ant task id (default ``"AntForward-v0"``); the rendering keywords of Gymnasium's
    MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords that would
    change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/AntTurnLeft-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "ant"
    derived_fields = ("xpos",)
    before_fields = ("qpos", "xpos")
    env_kwargs = {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}

    def __init__(self, task: str = "AntForward-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    @classmethod
    def feature_params(cls, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
        return {**super().feature_params(model, dt), "torso": model.body("torso").id}

    @staticmethod
    def observe(state: State) -> np.ndarray:
        return np.concatenate([state["qpos"][..., 2:], state["qvel"]], axis=-1)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        qpos, qvel, dt, torso = after["qpos"], after["qvel"], params["dt"], params["torso"]
        xy, xy_before = after["xpos"][..., torso, :2], before["xpos"][..., torso, :2]
        z_lo, z_hi = params["healthy_z_range"]
        z = qpos[..., 2]
        finite = np.isfinite(qpos).all(axis=-1) & np.isfinite(qvel).all(axis=-1)
        healthy = finite & (z_lo <= z) & (z <= z_hi)
        x_velocity = (xy[..., 0] - xy_before[..., 0]) / dt
        turn = (heading(qpos) - heading(before["qpos"]) + np.pi) % (2 * np.pi) - np.pi
        features = {
            "x_velocity": x_velocity,
            "y_velocity": (xy[..., 1] - xy_before[..., 1]) / dt,
            "z": z * 1.0,  # a copy (a numpy scalar for one state)
            "yaw_velocity": turn / dt,
            "unhealthy": ~healthy,
            "reward": params["forward_reward_weight"] * x_velocity + healthy * params["healthy_reward"]
            - params["ctrl_cost_weight"] * squared_action(after),
        }
        return features, memory


ENV = AntTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, AntTaskEnv)
