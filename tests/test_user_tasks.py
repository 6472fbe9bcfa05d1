"""Tasks of the user's own code (latent_envs.register_task) on a catalogue family."""

import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import latent_envs
from latent_envs.optimize import optimize

BACK = latent_envs.register_task(
    "test/HopperBackUpright-v0", family="hopper", description="upright while moving backward",
    reward={"kind": "indicator", "feature": "x_velocity", "below": -0.2}, terminates_when="unhealthy")


def x_velocity(features, terminated):
    """The x-velocity itself: the same reward as the catalogue kind ``feature``, as a function."""
    return features["x_velocity"] * 1.0


BY_FUNCTION = latent_envs.register_task("test/HopperVelocity-v0", family="hopper", reward=x_velocity,
                                        terminates_when="unhealthy")
BY_ENTRY = latent_envs.register_task("test/HopperVelocityEntry-v0", family="hopper",
                                     reward={"kind": "feature", "feature": "x_velocity"}, terminates_when="unhealthy")


def gym_returns(env_id: str, params: np.ndarray, seed: int) -> list[float]:
    """One episode per policy through ``gym.make(env_id)``, policy ``i`` reset with ``seed + i``."""
    family = latent_envs.policy_family("hopper", "medium")
    env, returns = gym.make(env_id), []
    for i, p in enumerate(params):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            with torch.inference_mode():
                action = family.actions(torch.from_numpy(p[None]), torch.from_numpy(obs[None].astype(np.float32)))
            obs, reward, terminated, truncated, _ = env.step(action[0, 0].numpy().astype(np.float64))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return returns


def test_a_task_of_ones_own_has_its_ids_and_runs_in_the_engine_as_in_its_env():
    assert (BACK.env_id, BACK.latent_env_id) == ("test/HopperBackUpright-v0", "test/LatentHopperBackUpright-v0")
    assert "test/HopperBackUpright-v0" in latent_envs.list_tasks("hopper")
    assert "test/LatentHopperBackUpright-v0" in latent_envs.list_tasks("hopper", latent=True)
    family = latent_envs.policy_family("hopper", "medium")
    params = family.init(0, range(4))
    result = latent_envs.evaluate([BACK.env_id, BY_FUNCTION.env_id, "HopperForward-v0"], params, seed=7,
                                  progress=False)
    for task in (BACK, BY_FUNCTION):  # an indicator and a continuous reward, equal step for step
        assert result.returns[task.env_id][:, 0].tolist() == gym_returns(task.env_id, params, 7)
    assert np.abs(result.returns[BY_FUNCTION.env_id]).max() > 0


def test_a_reward_function_scores_as_its_catalogue_entry():
    params = latent_envs.policy_family("hopper", "medium").init(1, range(16))
    result = latent_envs.evaluate([BY_FUNCTION.env_id, BY_ENTRY.env_id], params, seed=0, progress=False)
    np.testing.assert_array_equal(result.returns[BY_FUNCTION.env_id], result.returns[BY_ENTRY.env_id])
    assert np.abs(result.returns[BY_FUNCTION.env_id]).max() > 0


def test_its_latent_twin_steps_searches_and_pickles(tmp_path):
    env = gym.make(BACK.latent_env_id)
    env.reset(seed=0)
    _, reward, *_, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert reward == info["task_returns"][BACK.id]
    for mode in ("sync", "async"):
        envs = gym.make_vec(BACK.latent_env_id, num_envs=2, vectorization_mode=mode)
        envs.reset(seed=0)
        rewards = envs.step(np.zeros((2, *envs.single_action_space.shape), dtype=np.float32))[1]
        envs.close()
        assert rewards.shape == (2,) and np.isfinite(rewards).all()
    run = optimize(BACK.latent_env_id, seed=0, out=tmp_path / "run", generations=2, warm_start=8,
                   final_episodes=2, curve_episodes=0, progress=False)
    assert np.isfinite(run.final_return) and run.env_steps > 0
    assert pickle.loads(pickle.dumps(BACK)) is BACK


def test_a_pickled_task_registers_itself_in_a_fresh_process():
    code = ("import pickle, sys, gymnasium as gym; spec = pickle.loads(sys.stdin.buffer.read()); "
            "env = gym.make(spec.env_id); env.reset(seed=0); print(spec.id, env.unwrapped.task.spec.description)")
    out = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(BACK), capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr.decode()
    assert out.stdout.decode().strip() == "test/HopperBackUpright-v0 upright while moving backward"


@pytest.mark.parametrize(("task_id", "kwargs", "message"), [
    ("HopperX-v0", {}, "a namespace of your own"),
    ("latent_envs/HopperX-v0", {}, "a namespace of your own"),
    ("test/LatentHopperX-v0", {}, "not starting with 'Latent'"),
    ("test/HopperX", {}, "a namespace of your own"),
    ("test/HopperX-v0", {"family": "swimmer"}, "unknown environment family 'swimmer'"),
    ("test/HopperX-v0", {"reward": {"kind": "cubic", "feature": "x_velocity"}}, "unknown reward kind 'cubic'"),
    ("test/HopperBackUpright-v0", {"reward": {"kind": "feature", "feature": "x_velocity"}},
     "already registered with another definition"),
    ("test/HopperX-v0", {"terminates_when": 3}, "terminates_when must name a boolean feature"),
])
def test_bad_task_definitions_are_refused_by_name(task_id, kwargs, message):
    args = {"family": "hopper", "reward": {"kind": "feature", "feature": "x_velocity"}, **kwargs}
    with pytest.raises(ValueError, match=message):
        latent_envs.register_task(task_id, **args)
    assert latent_envs.register_task(BACK.id, "hopper", dict(BACK.reward), BACK.terminates_when,
                                     description=BACK.description) is BACK  # the same definition: a no-op
