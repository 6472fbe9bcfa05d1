"""InvertedDoublePendulum with four balancing tasks (Gymnasium's InvertedDoublePendulum-v5 dynamics
and observation)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.envs.mujoco.inverted_double_pendulum_v5 import InvertedDoublePendulumEnv

from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features


class InvertedDoublePendulumTaskEnv(MujocoTaskEnv, InvertedDoublePendulumEnv):
    """InvertedDoublePendulum (a cart with two stacked poles, 1 actuator) with a balancing task.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: the force on the cart (InvertedDoublePendulum-v5).

    ## Observation Space
    ``Box(-inf, inf, (9,), float64)``: InvertedDoublePendulum-v5's: cart position, sin and cos of
    the two pole angles, ``clip(qvel, -10, 10)`` and the cart's clipped constraint force.

    ## Rewards
    ``tip_x``, ``tip_y``: the upper pole's tip (the ``tip`` site). ``InvertedDoublePendulumStandard-v0``
    is InvertedDoublePendulum-v5's reward: ``10`` while balanced ``- 0.01 tip_x**2 - (tip_y - 2)**2
    - 1e-3 omega1**2 - 5e-3 omega2**2``. The others give 1 per step while the cart
    (``slider_pos``, ``slider_vel``) is where the task asks, until the pendulum falls:
    ``InvertedDoublePendulumLeft-v0``
    ``slider_pos < -0.3``; ``InvertedDoublePendulumRight-v0`` ``slider_pos > 0.3``;
    ``InvertedDoublePendulumStill-v0`` ``-0.05 <= slider_vel <= 0.05``.

    ## Starting State
    InvertedDoublePendulum-v5's: ``init_qpos`` plus U(-0.1, 0.1), ``init_qvel`` plus 0.1 N(0, 1).

    ## Episode End
    Termination: when the tip falls to ``tip_y <= 1`` (``fallen``), as InvertedDoublePendulum-v5.
    Truncation: 1000 steps.

    ## Arguments
    ``task``: an InvertedDoublePendulum task id (default ``"InvertedDoublePendulumStandard-v0"``);
    the rendering keywords of Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``,
    ``camera_id``, ...). Keywords that would change the model, reward or observation raise
    ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/InvertedDoublePendulumLeft-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "inverteddoublependulum"
    derived_fields = ("site_xpos", "qfrc_constraint")
    before_fields = ()

    def __init__(self, task: str = "InvertedDoublePendulumStandard-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    @staticmethod
    def observe(state: State) -> np.ndarray:
        qpos, qvel = state["qpos"], state["qvel"]
        return np.concatenate([qpos[..., :1], np.sin(qpos[..., 1:]), np.cos(qpos[..., 1:]), np.clip(qvel, -10, 10),
                               np.clip(state["qfrc_constraint"], -10, 10)[..., :1]], axis=-1)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        tip, qvel = after["site_xpos"][..., 0, :], after["qvel"]
        x, y = tip[..., 0] * 1.0, tip[..., 2] * 1.0  # copies (numpy scalars for one state)
        v1, v2 = qvel[..., 1], qvel[..., 2]
        fallen = y <= params["fallen_below"]
        features = {
            "tip_x": x,
            "tip_y": y,
            "fallen": fallen,
            "reward": params["healthy_reward"] * ~fallen - (0.01 * x**2 + (y - 2) ** 2)
            - (1e-3 * v1**2 + 5e-3 * v2**2),
        }
        return features, memory


ENV = InvertedDoublePendulumTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, InvertedDoublePendulumTaskEnv)
