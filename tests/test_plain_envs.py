"""The plain task envs' edges: action checks, stepping before reset, a quiet terminal and folder."""

import gymnasium as gym
import numpy as np
import pytest

import latent_envs

ONE_PER_FAMILY = [latent_envs.list_tasks(family)[0] for family in latent_envs.FAMILY_NAMES]


@pytest.mark.parametrize("env_id", ONE_PER_FAMILY)
def test_actions_of_another_shape_get_one_clear_message(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    dim = env.action_space.shape[0]
    for bad in (np.zeros(dim + 1), np.zeros((1, dim)), np.float32(0.0) if dim > 1 else np.zeros(2)):
        with pytest.raises(ValueError, match=rf"action must have shape \({dim},\)"):
            env.step(bad)
    obs, *_ = env.step(np.zeros(dim, dtype=np.float32))  # a right one still steps
    assert env.observation_space.contains(obs) or not np.isfinite(env.observation_space.high).all()


def test_mountain_car_refuses_a_nan_push():
    env = gym.make("latent_envs/MountainCarStandard-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan], dtype=np.float32))


@pytest.mark.parametrize("env_id", ONE_PER_FAMILY)
def test_stepping_before_reset_says_to_reset(env_id):
    env = gym.make(env_id).unwrapped
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        env.step(env.action_space.sample())


def test_mujoco_asset_warnings_reach_neither_the_terminal_nor_the_folder(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    env = gym.make("latent_envs/HalfCheetahForward-v0")  # Gymnasium's model sets the deprecated settotalmass
    env.reset(seed=0)
    out, err = capfd.readouterr()
    assert "settotalmass" not in out + err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_mujoco_keywords_are_honoured_or_refused():
    with pytest.raises(TypeError, match=r"not \['healthy_z_range'\]"):
        gym.make("latent_envs/HopperJump-v0", healthy_z_range=(0.5, 2.0))
    with pytest.raises(TypeError, match="frame_skip"):
        gym.make("latent_envs/ReacherSpeed-v0", frame_skip=5)
    env = gym.make("latent_envs/ReacherSpeed-v0", width=64, height=48)  # rendering keywords pass through
    assert env.unwrapped.width == 64 and env.unwrapped.height == 48


def test_a_task_env_with_the_gymnasium_env_first_is_refused_at_class_creation():
    from gymnasium.envs.mujoco.hopper_v5 import HopperEnv

    from latent_envs.envs.mujoco import MujocoTaskEnv

    with pytest.raises(TypeError, match="must subclass MujocoTaskEnv before a Gymnasium MuJoCo env"):
        type("Wrong", (HopperEnv, MujocoTaskEnv), {"family": "hopper"})
    with pytest.raises(TypeError, match="must subclass MujocoTaskEnv before"):
        type("NoMujoco", (MujocoTaskEnv,), {"family": "hopper"})
