"""Reacher with the target removed from the observation and four behavioural tasks."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features


def _components(x: np.ndarray) -> tuple[np.ndarray, ...] | list[float]:
    """The entries of the last axis of ``x``: ``(n,)`` arrays for a batch, Python floats for
    one vector (the same float64 arithmetic, without numpy's per-call cost)."""
    return x.tolist() if x.ndim == 1 else tuple(x[..., i] for i in range(x.shape[-1]))


class ReacherTaskEnv(MujocoTaskEnv, ReacherEnv):
    """Reacher (two-jointed planar arm) with a behavioural task.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: torques on the two hinges (Reacher-v5).

    ## Observation Space
    ``Box(-inf, inf, (6,), float64)``: ``cos q1, cos q2, sin q1, sin q2, omega1, omega2``
    (Reacher-v5's observation without the target and the fingertip-target vector).

    ## Rewards
    1 per step while the condition holds, else 0. The fingertip's linear velocity ``v`` is
    the world-frame velocity of the ``fingertip`` body (as ``mj_objectVelocity`` gives it,
    from MuJoCo's last substep, when Gymnasium's Reacher reads its fingertip position too);
    with ``r`` the fingertip's planar offset from the arm's base, ``fingertip_speed = |v|``,
    ``radial_velocity = v . r / |r|`` and ``tangential_velocity = (r x v)_z / |r|`` (positive
    is counter-clockwise seen from above). ``ReacherSpeed-v0`` ``fingertip_speed > 6``;
    ``ReacherClockwise-v0`` ``tangential_velocity < -1``; ``ReacherCounterClockwise-v0``
    ``tangential_velocity > 1``; ``ReacherRadial-v0`` ``radial_velocity > 3``.

    ## Starting State
    Reacher-v5's (the target is still placed, with its random draws, but is never observed).

    ## Episode End
    No termination; truncation at 50 steps.

    ## Arguments
    ``task``: a Reacher task id (default ``"ReacherSpeed-v0"``); the rendering keywords of
    Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords
    that would change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/ReacherClockwise-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "reacher"
    derived_fields = ("cvel", "xpos", "subtree_com")
    before_fields = ()

    def __init__(self, task: str = "ReacherSpeed-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    @classmethod
    def feature_params(cls, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
        tip = model.body("fingertip").id
        return {
            **super().feature_params(model, dt),
            "tip": tip,
            "root": int(model.body_rootid[tip]),
            "base": model.body("body0").id,
        }

    @staticmethod
    def observe(state: State) -> np.ndarray:
        theta = state["qpos"][..., :2]
        return np.concatenate([np.cos(theta), np.sin(theta), state["qvel"][..., :2]], axis=-1)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        tip, root = params["tip"], params["root"]
        cvel = after["cvel"][..., tip, :]  # angular, linear at the root's subtree com
        pos = after["xpos"][..., tip, :]
        ox, oy, oz = _components(pos - after["subtree_com"][..., root, :])
        wx, wy, wz, lx, ly, lz = _components(cvel)
        # the linear velocity shifted to the body origin: lin - offset x omega (written out:
        # np.cross and np.linalg.norm cost microseconds each on a single state)
        vx = lx - (oy * wz - oz * wy)
        vy = ly - (oz * wx - ox * wz)
        vz = lz - (ox * wy - oy * wx)
        rx, ry, _ = _components(pos - after["xpos"][..., params["base"], :])
        radius = np.sqrt(rx * rx + ry * ry)
        features = {
            "fingertip_x": pos[..., 0] * 1.0,  # copies (numpy scalars for one state)
            "fingertip_y": pos[..., 1] * 1.0,
            "fingertip_speed": np.sqrt(vx * vx + vy * vy + vz * vz),
            "radial_velocity": (rx * vx + ry * vy) / radius,
            "tangential_velocity": (rx * vy - ry * vx) / radius,
        }
        return features, memory


ENV = ReacherTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, ReacherTaskEnv)
