"""Any Gymnasium env: profiling, rollouts through vector envs, the pipeline and the latent env."""

import json
import os
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import latent_envs
from latent_envs import LatentActionEnv, LatentVectorEnv
from latent_envs.cli import main
from latent_envs.envs.gym_family import GymFamily, adapt
from latent_envs.pretraining.probes import PROBES, profile_env


class DictReach(gym.Env):
    """A point pushed towards the origin: a Dict observation and a [0, 2] action box."""

    observation_space = spaces.Dict({"position": spaces.Box(-np.inf, np.inf, (2,)),
                                     "velocity": spaces.Box(-1.0, 1.0, (1,))})
    action_space = spaces.Box(0.0, 2.0, (2,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 2)
        return self._obs(), {}

    def step(self, action):
        self.x = self.x + 0.1 * (np.asarray(action) - 1.0)
        done = bool(np.linalg.norm(self.x) > 3)
        return self._obs(), -float(np.linalg.norm(self.x)), done, False, {}

    def _obs(self):
        return {"position": self.x.astype(np.float32), "velocity": np.zeros(1, np.float32)}


gym.register("test/DictReach-v0", entry_point=DictReach, max_episode_steps=30)


@pytest.fixture(scope="module")
def pendulum():
    return profile_env("Pendulum-v1", seed=0)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny pretrain --env run on Pendulum-v1 (its folder)."""
    out = tmp_path_factory.mktemp("pendulum")
    assert main(["pretrain", "--env", "Pendulum-v1", "--n", "80", "--epochs", "1", "--latent-dim", "2",
                 "--out", str(out), "--quiet"]) == 0
    return out


def test_a_bounded_observation_box_standardises_as_is_and_probes_come_from_visits(pendulum):
    family, probes = pendulum
    box = gym.make("Pendulum-v1").observation_space
    np.testing.assert_array_equal(family.observation_low, box.low)
    np.testing.assert_array_equal(family.observation_high, box.high)
    np.testing.assert_array_equal(family.action_low, [-2.0])
    assert family.max_episode_steps == 200 and family.task_ids == ("Pendulum-v1",)
    assert probes.shape == (PROBES, 3) and probes.dtype == np.float32
    np.testing.assert_allclose(np.hypot(probes[:, 0], probes[:, 1]), 1.0, atol=1e-5)  # (cos, sin): visited states
    again, probes2 = profile_env("Pendulum-v1", seed=0)
    assert again == family and hash(again) == hash(family)
    np.testing.assert_array_equal(probes2, probes)
    assert not np.array_equal(profile_env("Pendulum-v1", seed=1)[1], probes)


def test_unbounded_dimensions_standardise_from_random_visits_and_dicts_flatten():
    family, probes = profile_env("test/DictReach-v0", size="small", seed=3)
    assert family.observation_dim == 3 and family.action_dim == 2
    np.testing.assert_array_equal(family.observation_low[2:], [-1.0])  # the bounded velocity keeps its box
    assert np.isfinite(family.observation_low).all() and (family.observation_high > family.observation_low).all()
    assert (family.observation_high[:2] - family.observation_low[:2] < 10).all()  # from visits, not +-inf
    np.testing.assert_array_equal(family.action_low, [0.0, 0.0])
    assert 0 < len(probes) <= PROBES
    env = family.make_env()
    assert env.observation_space.shape == (3,)
    assert env.action_space == spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "InvertedPendulum-v5", "test/DictReach-v0"])
def test_rollouts_equal_gymnasiums_loop_step_for_step(env_id, replay):
    family, _ = profile_env(env_id, size="small", seed=0) if env_id != "Pendulum-v1" else profile_env(env_id)
    policy = latent_envs.policy_family(family, "small")
    params = policy.init(2, range(9))
    result = latent_envs.evaluate(env_id, params, policy=policy, episodes=2, seed=40, chunk_size=4)
    for i in range(9):
        for j in range(2):
            assert replay(family.make_env(), policy, params[i], 40 + 2 * i + j) == (
                result.returns[env_id][i, j], result.lengths[env_id][i, j])


def test_async_workers_give_the_sync_returns():
    family, _ = profile_env("InvertedPendulum-v5", size="small", seed=0)
    policy = latent_envs.policy_family(family, "small")
    params = policy.init(0, range(6))
    sync = latent_envs.evaluate(family.env_id, params, policy=policy)
    asynchronous = latent_envs.evaluate(family.env_id, params, policy=policy, vectorization="async", chunk_size=2)
    np.testing.assert_array_equal(sync.returns[family.env_id], asynchronous.returns[family.env_id])
    np.testing.assert_array_equal(sync.lengths[family.env_id], asynchronous.lengths[family.env_id])


def test_envs_the_method_cannot_drive_are_refused_naming_the_reason():
    with pytest.raises(ValueError, match="action space must be a 1-D Box"):
        profile_env("CartPole-v1")
    with pytest.raises(ValueError, match="not a registered Gymnasium env.*--gym-packages"):
        profile_env("NoSuchEnv-v9")
    gym.register("test/Endless-v0", entry_point=DictReach)
    with pytest.raises(ValueError, match="no time limit"):
        profile_env("test/Endless-v0")
    with pytest.raises(ValueError, match="outside the catalogue: pass its policy family"):
        latent_envs.evaluate("Pendulum-v1", np.zeros((1, 4481), np.float32))
    with pytest.raises(ValueError, match="a latent task id where a task id is wanted"):  # registered, yet ours
        latent_envs.evaluate("latent_envs/LatentHopperJump-v0", np.zeros((1, 1539), np.float32))
    with pytest.raises(ValueError, match="bounded"):
        adapt(_unbounded_actions())


def _unbounded_actions():
    env = DictReach()
    env.action_space = spaces.Box(-np.inf, np.inf, (2,))
    return env


def test_pretrain_env_writes_a_profile_a_dataset_and_a_decoder_that_loads(run):
    decoder = latent_envs.load_decoder(run)
    assert isinstance(decoder.family.spec, GymFamily) and decoder.family.family == "Pendulum-v1"
    assert decoder.card["env"]["env_id"] == "Pendulum-v1"
    dataset = latent_envs.PolicyDataset.load(run / "dataset.npz")
    assert dataset.family == decoder.family.spec and dataset.policy_family is decoder.family
    assert np.load(run / "probes.npy").shape == (PROBES, 3)
    before = (run / "decoder.json").read_bytes()
    assert main(["pretrain", "--env", "Pendulum-v1", "--n", "80", "--epochs", "1", "--latent-dim", "2",
                 "--out", str(run), "--quiet"]) == 0  # finished: left as it is
    assert (run / "decoder.json").read_bytes() == before


def test_another_env_in_the_same_folder_is_refused(run, capsys):
    assert main(["pretrain", "--env", "InvertedPendulum-v5", "--n", "80", "--epochs", "1", "--out", str(run),
                 "--quiet"]) == 2
    assert "holds a run of Pendulum-v1, not InvertedPendulum-v5" in capsys.readouterr().err
    assert main(["pretrain", "--env", "Pendulum-v1", "--family", "reacher", "--out", str(run)]) == 2


def test_evaluate_then_optimize_from_the_command_line(run, tmp_path, capsys):
    assert main(["evaluate", str(run), "--out", str(tmp_path / "ev"), "--quiet"]) == 0
    recovery = latent_envs.load_decoder(tmp_path / "ev").card["recovery"]["tasks"]
    assert set(recovery) == {"Pendulum-v1"} and np.isfinite(recovery["Pendulum-v1"])
    assert main(["optimize", "Pendulum-v1", "--decoder", str(run), "--generations", "2", "--final-episodes", "3",
                 "--out", str(tmp_path / "opt"), "--quiet"]) == 0
    assert "cma on Pendulum-v1" in capsys.readouterr().out  # the default search of an env outside the catalogue
    assert (tmp_path / "opt" / "summary.json").exists()
    assert main(["optimize", "InvertedPendulum-v5", "--decoder", str(run), "--quiet"]) == 2
    assert "is for Pendulum-v1, not InvertedPendulum-v5" in capsys.readouterr().err


def test_the_latent_env_of_any_env_passes_both_checkers_and_pickles(run):
    env = LatentActionEnv(gym.make("Pendulum-v1"), run)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env)
    made = gym.make(latent_envs.envs.LATENT_ID, env="Pendulum-v1", decoder=str(run))
    gym_check_env(made.unwrapped, skip_render_check=True)
    env.reset(seed=3)
    _, reward, _, _, info = env.step(np.full(2, 0.3, np.float32))
    assert info["task_returns"] == {"Pendulum-v1": reward}
    copy = pickle.loads(pickle.dumps(env))
    copy.reset(seed=3)
    assert copy.step(np.full(2, 0.3, np.float32))[1] == reward
    with pytest.raises(ValueError, match="the decoder's policies are for Pendulum-v1"):
        LatentActionEnv(gym.make("InvertedPendulum-v5"), run)


def test_the_vector_form_equals_separate_single_envs(run):
    n = 5
    fast = gym.make_vec(latent_envs.envs.LATENT_ID, num_envs=n, env="Pendulum-v1", decoder=str(run))
    assert isinstance(fast.unwrapped, LatentVectorEnv)
    slow = SyncVectorEnv([lambda: LatentActionEnv("Pendulum-v1", run) for _ in range(n)],
                         autoreset_mode=AutoresetMode.SAME_STEP)
    fast.reset(seed=11)
    slow.reset(seed=11)
    actions = np.random.default_rng(0).uniform(-1, 1, (2, n, 2)).astype(np.float32)
    for a in actions:
        np.testing.assert_array_equal(fast.step(a)[1], slow.step(a)[1])


def test_a_gymnasium_robotics_env_pretrains_without_naming_its_package(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(latent_envs.pretraining.probes, "PROFILE_EPISODES", 1)
    monkeypatch.setattr(latent_envs.pretraining.probes, "PROBE_POLICIES", 2)
    out = tmp_path / "maze"
    assert main(["pretrain", "--env", "PointMaze_Medium-v3", "--size", "small", "--n", "40", "--epochs", "1",
                 "--latent-dim", "2", "--out", str(out), "--quiet"]) in (0, None)
    decoder = latent_envs.load_decoder(out)
    assert decoder.family.family == "PointMaze_Medium-v3" and decoder.family.observation_dim == 8  # a flat Dict
    env = gym.make("latent_envs/Latent-v0", env="PointMaze_Medium-v3", decoder=decoder)
    assert np.isfinite(env.unwrapped.step(np.zeros(2, np.float32))[1])


USER_ENV_MODULE = '''
"""A user's own env module: a point pushed toward (1, 1)."""
import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointGoal(gym.Env):
    def __init__(self):
        self.observation_space = spaces.Box(-5.0, 5.0, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1.0, 1.0, 2)
        return self.x.copy(), {}

    def step(self, action):
        self.x = np.clip(self.x + 0.1 * np.asarray(action, dtype=np.float64), -5.0, 5.0)
        return self.x.copy(), float(-np.abs(self.x - 1.0).sum()), False, False, {}


gym.register("mypoint/PointGoal-v0", entry_point=PointGoal, max_episode_steps=50)
'''


def test_a_users_env_module_goes_through_every_command_by_gym_packages(tmp_path):
    (tmp_path / "mypoint.py").write_text(USER_ENV_MODULE)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}

    def cli(*args):
        proc = subprocess.run([sys.executable, "-m", "latent_envs", *args, "--gym-packages", "mypoint", "--quiet"],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    cli("pretrain", "--env", "mypoint/PointGoal-v0", "--size", "small", "--n", "60", "--epochs", "1",
        "--latent-dim", "2", "--out", "run")
    assert "mypoint/PointGoal-v0" in cli("evaluate", "run")
    assert (tmp_path / "run" / "plots" / "mypoint_PointGoal.png").stat().st_size > 0
    search = ("--generations", "2", "--warm-start", "4", "--final-episodes", "2")
    cli("optimize", "mypoint/PointGoal-v0", "--decoder", "run", *search, "--out", "opt")
    alone = json.loads((tmp_path / "opt" / "summary.json").read_text())["final_return_mean"]
    grid = cli("grid", "--tasks", "mypoint/PointGoal-v0", "--decoder", "run", "--algorithms", "cma", "--seeds", "0",
               *search, "--out", "grid", "--num-cpus", "1")
    assert "finished" in grid and f"{alone:.2f}" in grid  # the same run, in a Ray worker
    proc = subprocess.run([sys.executable, "-c", """if True:
        import gymnasium as gym, numpy as np, mypoint, latent_envs
        single = latent_envs.LatentActionEnv(gym.make("mypoint/PointGoal-v0"), "run")
        single.reset(seed=0)
        envs = gym.make_vec("latent_envs/Latent-v0", num_envs=2, env="mypoint/PointGoal-v0", decoder="run")
        envs.reset(seed=0)
        print(single.step(np.zeros(2, np.float32))[1], envs.step(np.zeros((2, 2), np.float32))[1][0])
        """], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    one, batched = map(float, proc.stdout.split())
    assert one == batched  # the same code, the same first episode seed: the loop and the engine agree
