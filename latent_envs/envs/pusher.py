"""Pusher with five behavioural tasks (Gymnasium's Pusher-v5 dynamics and observation)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
from gymnasium.envs.mujoco.pusher_v5 import PusherEnv

from .features import squared_action
from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features

#: body ids in Pusher-v5's model of the arm's tip, the object and the goal (checked by ``feature_params``)
BODIES = {"tips_arm": 10, "object": 11, "goal": 12}


class PusherTaskEnv(MujocoTaskEnv, PusherEnv):
    """Pusher (a 7-joint arm and a cylinder on a table) with a behavioural task.

    ## Action Space
    ``Box(-2, 2, (7,), float32)``: torques on the seven arm joints (Pusher-v5). Policies act in
    ``[-1, 1]``, rescaled onto it (``load_family("pusher").make_env(id)``, the engine alike).

    ## Observation Space
    ``Box(-inf, inf, (23,), float64)``: Pusher-v5's: the arm's 7 joint angles and velocities and
    the positions of the arm's tip, the object and the goal.

    ## Rewards
    ``tip_x``, ``tip_y``, ``tip_z``: the arm's tip (body ``tips_arm``); ``object_x``, ``object_y``:
    the cylinder; ``tip_object_distance``, ``object_goal_distance``: as Pusher-v5 measures them.
    ``PusherStandard-v0`` is Pusher-v5's reward, ``-object_goal_distance - 0.1 * sum(action**2) -
    0.5 * tip_object_distance``. The others give 1 per step while the condition holds:
    ``PusherReachLeft-v0`` ``tip_y > 0``; ``PusherReachRight-v0`` ``tip_y < -1.1``;
    ``PusherReachHigh-v0`` ``tip_z > 0.25``; ``PusherTouch-v0`` ``tip_object_distance < 0.1``.

    ## Starting State
    Pusher-v5's: the arm at rest (velocities plus U(-0.005, 0.005)), the object at a random spot
    at least 0.17 from the goal.

    ## Episode End
    No termination; truncation at 100 steps.

    ## Arguments
    ``task``: a Pusher task id (default ``"PusherStandard-v0"``); the rendering keywords of
    Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords
    that would change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/PusherReachLeft-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "pusher"
    derived_fields = ("xpos",)
    before_fields = ()

    def __init__(self, task: str = "PusherStandard-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    @classmethod
    def feature_params(cls, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
        found = {name: model.body(name).id for name in BODIES}
        if found != BODIES:
            raise ValueError(f"Pusher's model has bodies {found}, this family reads {BODIES}")
        return super().feature_params(model, dt)

    @staticmethod
    def observe(state: State) -> np.ndarray:
        qpos, qvel, xpos = state["qpos"], state["qvel"], state["xpos"]
        return np.concatenate([qpos[..., :7], qvel[..., :7], xpos[..., BODIES["tips_arm"], :],
                               xpos[..., BODIES["object"], :], xpos[..., BODIES["goal"], :]], axis=-1)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        xpos = after["xpos"]
        tip, target = xpos[..., BODIES["tips_arm"], :], xpos[..., BODIES["object"], :]
        near = np.linalg.norm(target - tip, axis=-1)
        dist = np.linalg.norm(target - xpos[..., BODIES["goal"], :], axis=-1)
        features = {
            "tip_x": tip[..., 0] * 1.0,  # copies (numpy scalars for one state)
            "tip_y": tip[..., 1] * 1.0,
            "tip_z": tip[..., 2] * 1.0,
            "object_x": target[..., 0] * 1.0,
            "object_y": target[..., 1] * 1.0,
            "tip_object_distance": near,
            "object_goal_distance": dist,
            "reward": -dist * params["reward_dist_weight"] - squared_action(after) * params["reward_control_weight"]
            - near * params["reward_near_weight"],
        }
        return features, memory


ENV = PusherTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, PusherTaskEnv)
