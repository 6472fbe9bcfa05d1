"""Tasks of the user's own (latent_envs.register_task) on Gymnasium envs outside the catalogue."""

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import latent_envs
from latent_envs import LatentActionEnv
from latent_envs.cli import main
from latent_envs.envs import catalogue
from latent_envs.pretraining.probes import profile_env


def upright(features, terminated):
    """Pendulum-v1 kept up: cos(theta), from the observation, minus a tenth of the env's own cost."""
    return features["observation"][..., 0] * 1.0 + 0.1 * features["reward"]


def forward(features, terminated):
    """Hopper-v5's own x-velocity, from its info."""
    return features["x_velocity"] * 1.0


@pytest.fixture(scope="module")
def tasks():
    specs = [latent_envs.register_task("any/PendulumUpright-v0", "Pendulum-v1", upright, reward_threshold=150.0),
             latent_envs.register_task("any/HopperGymForward-v0", "Hopper-v5", forward)]
    yield specs
    for spec in specs:
        catalogue._USER_TASKS.pop(spec.id)
        for env_id in (spec.env_id, spec.latent_env_id):
            gym.registry.pop(env_id)


@pytest.fixture(scope="module")
def run(tmp_path_factory, tasks):
    """A tiny pretrain --env run on Pendulum-v1 (its folder)."""
    out = tmp_path_factory.mktemp("pendulum")
    assert main(["pretrain", "--env", "Pendulum-v1", "--n", "60", "--epochs", "1", "--latent-dim", "2",
                 "--out", str(out), "--quiet"]) == 0
    return out


def test_the_task_env_rescores_the_env_passes_both_checkers_and_pickles(tasks):
    env = gym.make("any/HopperGymForward-v0")
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    own = gym.make("Hopper-v5")
    assert env.spec.max_episode_steps == own.spec.max_episode_steps == 1000
    env.reset(seed=4)
    own.reset(seed=4)
    for action in np.random.default_rng(0).uniform(-1, 1, (30, 3)).astype(np.float32):
        obs, reward, terminated, truncated, info = env.step(action)
        own_obs, own_reward, *ends, own_info = own.step(action)
        np.testing.assert_array_equal(obs, own_obs)
        assert [terminated, truncated] == ends and reward == own_info["x_velocity"]
        assert info["reward"] == own_reward and info["x_position"] == own_info["x_position"]
    copy = pickle.loads(pickle.dumps(env.unwrapped))
    assert copy.task.spec is tasks[1]


def test_engine_rollouts_equal_the_task_env_step_for_step(tasks, replay):
    family, _ = profile_env("Pendulum-v1", seed=0)
    assert family.task_ids == ("Pendulum-v1", "any/PendulumUpright-v0")
    policy = latent_envs.policy_family(family, "small")
    params = policy.init(1, range(5))
    ids = ["Pendulum-v1", "any/PendulumUpright-v0"]
    result = latent_envs.evaluate(ids, params, policy=policy, episodes=2, seed=30, chunk_size=4)
    task = "any/PendulumUpright-v0"
    for i in range(5):
        for j in range(2):
            returns = result.returns[task][i, j], result.lengths[task][i, j]
            assert replay(gym.make(task), policy, params[i], 30 + 2 * i + j) == pytest.approx(returns)
    own = result.returns["Pendulum-v1"]
    assert not np.allclose(own, result.returns["any/PendulumUpright-v0"])
    with pytest.raises(ValueError, match="a task on a Gymnasium env outside the catalogue: pass its policy family"):
        latent_envs.evaluate("any/PendulumUpright-v0", params)


def test_its_latent_twin_on_the_envs_decoder_single_vector_and_optimize(tasks, run, tmp_path):
    env = gym.make("any/LatentPendulumUpright-v0", decoder=str(run))
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    env.reset(seed=2)
    _, reward, _, _, info = env.step(np.full(2, 0.2, np.float32))
    assert set(info["task_returns"]) == {"Pendulum-v1", "any/PendulumUpright-v0"}
    assert reward == info["task_returns"]["any/PendulumUpright-v0"]
    looped = LatentActionEnv(gym.make("any/PendulumUpright-v0"), run)  # a made env: a loop over it
    looped.reset(seed=2)
    assert looped.step(np.full(2, 0.2, np.float32))[1] == pytest.approx(reward)
    copy = pickle.loads(pickle.dumps(env.unwrapped))
    copy.reset(seed=2)
    assert copy.step(np.full(2, 0.2, np.float32))[1] == reward
    n = 3
    fast = gym.make_vec("any/LatentPendulumUpright-v0", num_envs=n, decoder=str(run))
    slow = SyncVectorEnv([lambda: LatentActionEnv("any/PendulumUpright-v0", run) for _ in range(n)],
                         autoreset_mode=AutoresetMode.SAME_STEP)
    fast.reset(seed=5)
    slow.reset(seed=5)
    action = np.random.default_rng(1).uniform(-1, 1, (n, 2)).astype(np.float32)
    np.testing.assert_array_equal(fast.step(action)[1], slow.step(action)[1])
    result = latent_envs.optimize("any/LatentPendulumUpright-v0", decoder=run, generations=2, final_episodes=3,
                                  out=tmp_path / "opt", progress=False, warm_start=8)
    assert result.final_returns.shape == (3,) and result.env_steps > 0
    with pytest.raises(ValueError, match="a task on Pendulum-v1, an env outside the catalogue: pass the decoder"):
        latent_envs.optimize("any/LatentPendulumUpright-v0")
    with pytest.raises(ValueError, match="the decoder's policies are for Pendulum-v1"):
        gym.make("any/LatentHopperGymForward-v0", decoder=str(run))


def test_a_task_file_on_an_env_goes_through_evaluate_and_optimize(run, tmp_path, capsys):
    path = tmp_path / "tasks.json"
    path.write_text(json.dumps({"tasks": {"file/PendulumCost-v0": {
        "family": "Pendulum-v1", "reward": {"kind": "feature", "feature": "reward"}}}}))
    try:
        assert main(["evaluate", str(run), "--task-file", str(path), "--out", str(tmp_path / "ev"), "--quiet"]) == 0
        recovery = latent_envs.load_decoder(tmp_path / "ev").card["recovery"]["tasks"]
        assert {"Pendulum-v1", "file/PendulumCost-v0", "any/PendulumUpright-v0"} == set(recovery)
        assert recovery["file/PendulumCost-v0"] == pytest.approx(recovery["Pendulum-v1"])  # the same reward
        assert main(["optimize", "file/LatentPendulumCost-v0", "--task-file", str(path), "--decoder", str(run),
                     "--generations", "1", "--final-episodes", "2", "--out", str(tmp_path / "opt"), "--quiet"]) == 0
    finally:
        spec = catalogue._USER_TASKS.pop("file/PendulumCost-v0")
        for env_id in (spec.env_id, spec.latent_env_id):
            gym.registry.pop(env_id)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"family": "Pendulum-v1", "terminates_when": "terminated"}, "ends its episodes itself"),
    ({"family": "Pendulum-v1", "reward": {"kind": "feature", "feature": "height"}},
     "Pendulum-v1 has no feature 'height'; its features: reward, terminated, ended, observation"),
    ({"family": "mymod:Pendulum-v1"}, "import mymod yourself and pass 'Pendulum-v1'"),
    ({"family": "latent_envs/HopperJump-v0"}, "unknown environment family"),
    ({"family": "nowhere/Env-v0"}, "is not a registered Gymnasium env: import the module that registers it"),
])
def test_bad_tasks_on_an_env_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        latent_envs.register_task("any/Bad-v0", **{"reward": upright, **kwargs})
    assert "any/Bad-v0" not in gym.registry
