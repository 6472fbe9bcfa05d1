"""Features (and an observation) that several MuJoCo families measure alike, written once over a batch of states.

Each takes :data:`~latent_envs.envs.mujoco.State` mappings with any leading batch shape, as a
family's ``measure`` does, and gives arrays for a batch, numpy scalars for one state.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .mujoco import State
from .rewards import Features


def squared_action(after: State) -> np.ndarray:
    """``sum(action**2)`` of the step: the control cost of Gymnasium's MuJoCo envs, before its weight."""
    return np.sum(np.square(after["action"]), axis=-1)


def planar_walker_observation(state: State) -> np.ndarray:
    """A planar walker's observation (Hopper, Walker2d): ``qpos`` without ``rootx``, then ``qvel``
    clipped to ``[-10, 10]``, as their Gymnasium envs observe it."""
    return np.concatenate([state["qpos"][..., 1:], np.clip(state["qvel"], -10, 10)], axis=-1)


def planar_walker(before: State, after: State, params: Mapping[str, Any]) -> Features:
    """A planar walker's features (Hopper, Walker2d: ``qpos`` starts with the torso's ``rootx``,
    ``rootz`` and ``rooty``), as their Gymnasium envs measure them: ``x_velocity`` and
    ``z_velocity`` (the step's displacement / dt), ``z``, ``pitch`` and ``unhealthy``.

    Healthy means ``healthy_z_range`` and ``healthy_angle_range`` (open intervals; a z upper
    bound of None is none) and, where ``params`` has ``healthy_state_range`` (Hopper), every entry of
    ``qpos[2:]`` and ``qvel`` inside it.
    """
    qpos, dt = after["qpos"], params["dt"]
    z, angle = qpos[..., 1], qpos[..., 2]
    (z_lo, z_hi), (a_lo, a_hi) = params["healthy_z_range"], params["healthy_angle_range"]
    healthy = (z_lo < z) & (z < (np.inf if z_hi is None else z_hi)) & (a_lo < angle) & (angle < a_hi)
    if "healthy_state_range" in params:
        s_lo, s_hi = params["healthy_state_range"]
        state = np.concatenate([qpos[..., 2:], after["qvel"]], axis=-1)
        healthy = healthy & np.all((s_lo < state) & (state < s_hi), axis=-1)
    return {
        "x_velocity": (qpos[..., 0] - before["qpos"][..., 0]) / dt,
        "z_velocity": (z - before["qpos"][..., 1]) / dt,
        "z": z * 1.0,  # copies (numpy scalars for one state)
        "pitch": angle * 1.0,
        "unhealthy": ~healthy,
    }
