"""Point Maze: Gymnasium-Robotics' PointMaze U-maze with five goal-free behavioural tasks."""

from __future__ import annotations

import contextlib
import functools
import io
import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces, utils

from .base import Task, TaskEnv
from .catalogue import load_family
from .mujoco import Memory, MujocoDefinition, MujocoSimulator, State, check_render_kwargs, compiler_warnings
from .rewards import Features

FAMILY = "pointmaze"
#: (row, column) of the maze map where every episode starts: the bottom-left end of the U
START_CELL = (3, 1)
#: where Gymnasium-Robotics places its goal (hidden; no task uses it)
GOAL_CELL = (1, 1)
#: PointMaze clips the ball's velocity to this box before every step
MAX_SPEED = 5.0


def maze_env(**kwargs: Any) -> gym.Env:
    """Gymnasium-Robotics' ``PointMaze_UMaze-v3`` through ``gym.make`` (the package is imported on
    first use, without the notice it prints about its Adroit envs). The maze's MJCF file, which
    Gymnasium-Robotics 1.4 writes to the temporary directory and never removes, is removed once
    the model is loaded."""
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics  # noqa: F401  (registers its envs)
    with compiler_warnings():
        env = gym.make(load_family(FAMILY).base_env, **kwargs)
    with contextlib.suppress(FileNotFoundError):
        os.remove(env.unwrapped.tmp_xml_file_path)
    return env


class PointMazeTaskEnv(TaskEnv, MujocoDefinition, gym.Env[np.ndarray, np.ndarray], utils.EzPickle):
    """A force-actuated ball in Gymnasium-Robotics' U-maze, with a behavioural task.

    The maze (``PointMaze_UMaze-v3``, cells of size 1) is a U: the ball starts at the end of its
    bottom arm, (-1, -1); the bottom arm runs right to (1, -1), the bend climbs to (1, 1) and the
    top arm runs back left to (-1, 1), behind the wall from the start.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: the force on the ball along x and y (PointMaze's).

    ## Observation Space
    ``Box(-inf, inf, (4,), float64)``: ``x, y, vx, vy``, PointMaze's ``observation`` entry (its
    goal entries are dropped: the tasks are goal-free).

    ## Rewards
    1 per step while the ball lies within 0.5 of a cell's centre, or is still:
    ``PointMazeBottomRight-v0`` ``distance_bottom_right < 0.5``; ``PointMazeTopRight-v0``
    ``distance_top_right < 0.5``; ``PointMazeTopLeft-v0`` ``distance_top_left < 0.5``;
    ``PointMazeStill-v0`` ``speed < 0.1``. ``PointMazeFar-v0``: the ball's distance from the
    start cell's centre (``distance_from_start``), per step. Each step's features are in ``info``.

    ## Starting State
    At rest in the start cell, at PointMaze's uniform noise of +-0.25 around its centre
    (``reset(options={"reset_cell": (3, 1)})`` of the Gymnasium-Robotics env).

    ## Episode End
    No termination; truncation at 300 steps (``PointMaze_UMaze-v3``'s limit).

    ## Arguments
    ``task``: a Point Maze task id (default ``"PointMazeBottomRight-v0"``); the rendering keywords
    of Gymnasium's MuJoCo envs. Other keywords (a maze map, a reward type) raise ``TypeError``.

    ## Example
    ```python
    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/PointMazeTopLeft-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 100}
    family = FAMILY
    before_fields = ()  # its features read the state after the step only

    def __init__(self, task: str = "PointMazeBottomRight-v0", **kwargs: Any):
        self.task = Task.from_id(task, FAMILY)
        check_render_kwargs(type(self), kwargs)
        self.maze = maze_env(**kwargs).unwrapped
        utils.EzPickle.__init__(self, task, **kwargs)
        self.render_mode = kwargs.get("render_mode")
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.model.site_rgba[self.maze.target_site_id, 3] = 0.0  # hide the goal marker
        self._params = self.feature_params(self.model, self.dt)
        self._started = False

    # -- what the simulator reads ---------------------------------------------------------------
    @property
    def model(self) -> mujoco.MjModel:
        return self.maze.point_env.model

    @property
    def data(self) -> mujoco.MjData:
        return self.maze.point_env.data

    @property
    def dt(self) -> float:
        return self.maze.point_env.dt

    @property
    def frame_skip(self) -> int:
        return self.maze.point_env.frame_skip

    # -- the family's batched definition --------------------------------------------------------
    @staticmethod
    def observe(state: State) -> np.ndarray:
        return np.concatenate([state["qpos"], state["qvel"]], axis=-1)

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        x, y = after["qpos"][..., 0], after["qpos"][..., 1]

        def distance(point: list[float]) -> np.ndarray:
            return np.hypot(x - point[0], y - point[1])

        features = {
            "distance_bottom_right": distance(params["bottom_right"]),
            "distance_top_right": distance(params["top_right"]),
            "distance_top_left": distance(params["top_left"]),
            "distance_from_start": distance(params["start"]),
            "speed": np.hypot(after["qvel"][..., 0], after["qvel"][..., 1]),
        }
        return features, memory

    @staticmethod
    def control(qvel: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What PointMaze's step does before the physics: clip the action and the velocity."""
        return np.clip(qvel, -MAX_SPEED, MAX_SPEED), np.clip(actions, -1.0, 1.0)

    # -- Gymnasium env ----------------------------------------------------------------------------
    def _get_obs(self) -> np.ndarray:
        return self.observe({"qpos": self.data.qpos, "qvel": self.data.qvel})

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.maze.reset(seed=seed, options={"reset_cell": START_CELL, "goal_cell": GOAL_CELL})
        self._started = True
        return self._get_obs(), {}

    @property
    def started(self) -> bool:
        return self._started

    def advance(self, action: np.ndarray) -> tuple[np.ndarray, Features]:
        self.maze.step(action)
        after = {"qpos": self.data.qpos, "qvel": self.data.qvel, "action": np.array(action)}
        features, _ = self.features({}, after, {}, self._params)
        return self._get_obs(), features

    def render(self) -> np.ndarray | None:
        return self.maze.render()

    def close(self) -> None:
        self.maze.close()


ENV = PointMazeTaskEnv
simulator = functools.partial(MujocoSimulator, PointMazeTaskEnv)
