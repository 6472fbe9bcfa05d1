"""The Point Maze family: the Gymnasium-Robotics env it stands on, its features, its picture."""

import gymnasium as gym
import numpy as np
import pytest

import latent_envs
from latent_envs.envs.point_maze import GOAL_CELL, START_CELL, PointMazeTaskEnv, maze_env


def test_the_task_env_is_gymnasium_robotics_point_maze_step_for_step(no_temp_leftovers):
    ours = gym.make("latent_envs/PointMazeTopLeft-v0")
    theirs = maze_env()
    rng = np.random.default_rng(0)
    for seed in range(3):
        obs, _ = ours.reset(seed=seed)
        ref, _ = theirs.reset(seed=seed, options={"reset_cell": START_CELL, "goal_cell": GOAL_CELL})
        np.testing.assert_array_equal(obs, ref["observation"])
        for action in rng.uniform(-1.5, 1.5, (300, 2)).astype(np.float32):  # beyond the box: both clip
            a, b = ours.step(action), theirs.step(action)
            np.testing.assert_array_equal(a[0], b[0]["observation"])
            assert a[3] == b[3]


def test_features_measure_what_the_rewards_mean():
    env = PointMazeTaskEnv("PointMazeStill-v0")
    obs, _ = env.reset(seed=1)
    assert np.abs(obs[:2] - (-1.0, -1.0)).max() <= 0.25 and np.all(obs[2:] == 0)  # at rest in the start cell
    total = 0.0
    for _ in range(300):  # pushing nowhere keeps it still
        obs, reward, _, _, info = env.step(np.zeros(2, np.float32))
        total += reward
    assert total == 300
    assert info["distance_from_start"] == pytest.approx(np.hypot(obs[0] + 1, obs[1] + 1))
    assert info["distance_top_left"] == pytest.approx(np.hypot(obs[0] + 1, obs[1] - 1))
    assert info["speed"] == pytest.approx(np.hypot(obs[2], obs[3]))


def test_pushing_right_reaches_the_bottom_right_cell_and_not_the_far_end():
    scores = {}
    for task in ("PointMazeBottomRight-v0", "PointMazeTopLeft-v0"):
        env = gym.make(f"latent_envs/{task}")
        env.reset(seed=0)
        scores[task] = sum(env.step(np.array([1.0, 0.0], np.float32))[1] for _ in range(300))
    assert scores["PointMazeBottomRight-v0"] > 100 and scores["PointMazeTopLeft-v0"] == 0


def test_keywords_that_change_the_maze_are_refused():
    with pytest.raises(TypeError, match="maze_map"):
        PointMazeTaskEnv(maze_map=[[1]])


def test_the_family_is_in_the_catalogue_with_its_bundled_decoder():
    assert len(latent_envs.list_tasks("pointmaze")) == 5
    assert "pointmaze-medium-2d" in latent_envs.list_pretrained()
