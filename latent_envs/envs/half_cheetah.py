"""HalfCheetah with four behavioural tasks (Gymnasium's HalfCheetah-v5 dynamics and observation)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from .mujoco import Memory, MujocoSimulator, MujocoTaskEnv, State
from .rewards import Features

TURN = 2 * np.pi


class HalfCheetahTaskEnv(MujocoTaskEnv, HalfCheetahEnv):
    """HalfCheetah (planar two-legged runner, 6 actuated joints) with a behavioural task.

    ## Action Space
    ``Box(-1, 1, (6,), float32)``: torques on the six leg hinges (HalfCheetah-v5).

    ## Observation Space
    ``Box(-inf, inf, (17,), float64)``: HalfCheetah-v5's ``qpos[1:]`` and ``qvel``.

    ## Rewards
    ``HalfCheetahForward-v0`` ``x_velocity > 2`` and ``HalfCheetahBackward-v0``
    ``x_velocity < -2``: 1 per step while the condition holds. ``HalfCheetahFrontflip-v0`` /
    ``HalfCheetahBackflip-v0``:
    1 on each step at which the pitch ``rooty`` (``qpos[2]``, a hinge that keeps counting past
    one turn), measured from its value at reset, completes one more full turn than ever before
    in the episode, forward (positive, nose down) or backward (negative).

    ## Starting State
    HalfCheetah-v5's: ``init_qpos`` plus U(-0.1, 0.1), ``init_qvel`` plus 0.1 N(0, 1).

    ## Episode End
    No termination; truncation at 1000 steps.

    ## Arguments
    ``task``: a HalfCheetah task id (default ``"HalfCheetahForward-v0"``); the rendering keywords of
    Gymnasium's MuJoCo envs (``render_mode``, ``width``, ``height``, ``camera_id``, ...). Keywords
    that would change the model, reward or observation raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/HalfCheetahBackflip-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    family = "halfcheetah"

    def __init__(self, task: str = "HalfCheetahForward-v0", **kwargs: Any):
        super().__init__(task, **kwargs)

    @classmethod
    def feature_params(cls, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
        # the torso's height is its body's z plus the rootz slide's displacement from qpos0
        return {**super().feature_params(model, dt), "torso_z": float(model.body("torso").pos[2] - model.qpos0[1])}

    @staticmethod
    def observe(state: State) -> np.ndarray:
        return np.concatenate([state["qpos"][..., 1:], state["qvel"]], axis=-1)

    @staticmethod
    def start_memory(state: State) -> Memory:
        qpos = state["qpos"]
        zeros = np.zeros(qpos.shape[:-1])
        return {"pitch0": qpos[..., 2].copy(), "front_turns": zeros, "back_turns": zeros.copy()}

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        qpos = after["qpos"]
        turns = (qpos[..., 2] - memory["pitch0"]) / TURN
        front, back = turns // 1.0, -turns // 1.0  # floor, as operators: cheap on scalars too
        dt = params["dt"]
        features = {
            "x_velocity": (qpos[..., 0] - before["qpos"][..., 0]) / dt,
            "z_velocity": (qpos[..., 1] - before["qpos"][..., 1]) / dt,
            "z": qpos[..., 1] + params["torso_z"],
            "pitch": qpos[..., 2] * 1.0,  # a copy (a numpy scalar for one state)
            "pitch_turns": turns,
            "new_front_flip": (front > memory["front_turns"]) * 1.0,
            "new_back_flip": (back > memory["back_turns"]) * 1.0,
        }
        memory = {
            "pitch0": memory["pitch0"],
            "front_turns": np.maximum(memory["front_turns"], front),
            "back_turns": np.maximum(memory["back_turns"], back),
        }
        return features, memory


ENV = HalfCheetahTaskEnv
#: ``simulator(capacity, threads)``: episodes of this family on one ``mujoco.batch.Batch``
simulator = functools.partial(MujocoSimulator, HalfCheetahTaskEnv)
