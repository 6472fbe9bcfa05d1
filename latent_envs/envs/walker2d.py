"""Walker2d with five behavioural tasks (Gymnasium's Walker2d-v5 dynamics and observation)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

from .features import planar_walker, planar_walker_observation, squared_action
from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features


class Walker2dTaskEnv(MujocoTaskEnv, Walker2dEnv):
    """Walker2d (planar biped, 6 actuated joints) with a behavioural task.

    ## Action Space
    ``Box(-1, 1, (6,), float32)``: torques on the thigh, leg and foot hinges of both legs (Walker2d-v5).

    ## Observation Space
    ``Box(-inf, inf, (17,), float64)``: Walker2d-v5's ``qpos[1:]`` (z, torso angle, 6 joint
    angles) and ``clip(qvel, -10, 10)``.

    ## Rewards
    ``x_velocity = dx / dt`` of the torso, as Walker2d-v5 computes it. ``Walker2dStandard-v0`` is
    Walker2d-v5's reward, ``x_velocity + healthy - 1e-3 * sum(action**2)``; the others give 1 per
    step while the condition holds: ``Walker2dForward-v0`` ``x_velocity > 1``;
    ``Walker2dBackward-v0`` ``x_velocity < -1``; ``Walker2dStandstill-v0``
    ``-0.05 <= x_velocity <= 0.05``; ``Walker2dJump-v0`` torso ``z > 1.4``.

    ## Starting State
    Walker2d-v5's: ``init_qpos``/``init_qvel`` plus U(-0.005, 0.005) noise.

    ## Episode End
    Termination: when unhealthy, as Walker2d-v5 (z outside (0.8, 2), or torso angle outside (-1, 1);
    ranges in ``tasks/walker2d.json``). Truncation: 1000 steps.

    ## Arguments
    ``task``: a Walker2d task id (default ``"Walker2dForward-v0"``); the rendering keywords of
    Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords
    that would change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/Walker2dForward-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "walker2d"

    def __init__(self, task: str = "Walker2dForward-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    observe = staticmethod(planar_walker_observation)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        features = planar_walker(before, after, params)
        healthy = ~features["unhealthy"]
        reward = (params["forward_reward_weight"] * features["x_velocity"] + healthy * params["healthy_reward"]
                  - params["ctrl_cost_weight"] * squared_action(after))
        return {**features, "reward": reward}, memory


ENV = Walker2dTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, Walker2dTaskEnv)
