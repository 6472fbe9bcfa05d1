"""Tasks of the user's own code (latent_envs.register_task) on a catalogue family."""

import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import latent_envs
from latent_envs.envs import catalogue
from latent_envs.optim.optimize import optimize


def x_velocity(features, terminated):
    """The x-velocity itself: the same reward as the catalogue kind ``feature``, as a function."""
    return features["x_velocity"] * 1.0


DEFINITIONS = {
    "test/HopperBackUpright-v0": {"description": "upright while moving backward", "terminates_when": "unhealthy",
                                  "reward": {"kind": "indicator", "feature": "x_velocity", "below": -0.2}},
    "test/HopperVelocity-v0": {"reward": x_velocity, "terminates_when": "unhealthy"},
    "test/HopperVelocityEntry-v0": {"reward": {"kind": "feature", "feature": "x_velocity"},
                                    "terminates_when": "unhealthy"},
}


@pytest.fixture(scope="module", autouse=True)
def tasks():
    """The tasks of this module, registered for its tests only (the others see the catalogue alone)."""
    specs = [latent_envs.register_task(task_id, "hopper", **d) for task_id, d in DEFINITIONS.items()]
    yield specs
    for spec in specs:
        catalogue._USER_TASKS.pop(spec.id)
        for env_id in (spec.env_id, spec.latent_env_id):
            gym.registry.pop(env_id)


def gym_returns(env_id: str, params: np.ndarray, seed: int, family: str = "hopper") -> list[float]:
    """One episode per policy through ``env_id`` as the policies see it (the family's ``make_env``),
    policy ``i`` reset with ``seed + i``."""
    env, returns = latent_envs.load_family(family).make_env(env_id), []
    family = latent_envs.policy_family(family, "medium")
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


def test_a_task_of_ones_own_has_its_ids_and_runs_in_the_engine_as_in_its_env(tasks):
    back, by_function, _ = tasks
    assert (back.env_id, back.latent_env_id) == ("test/HopperBackUpright-v0", "test/LatentHopperBackUpright-v0")
    assert "test/HopperBackUpright-v0" in latent_envs.list_tasks("hopper")
    assert "test/LatentHopperBackUpright-v0" in latent_envs.list_tasks("hopper", latent=True)
    family = latent_envs.policy_family("hopper", "medium")
    params = family.init(0, range(4))
    result = latent_envs.evaluate([back.env_id, by_function.env_id, "HopperForward-v0"], params, seed=7,
                                  progress=False)
    for task in (back, by_function):  # an indicator and a continuous reward, equal step for step
        assert result.returns[task.env_id][:, 0].tolist() == gym_returns(task.env_id, params, 7)
    assert np.abs(result.returns[by_function.env_id]).max() > 0


def test_a_reward_function_scores_as_its_catalogue_entry(tasks):
    _, by_function, by_entry = tasks
    params = latent_envs.policy_family("hopper", "medium").init(1, range(16))
    result = latent_envs.evaluate([by_function.env_id, by_entry.env_id], params, seed=0, progress=False)
    np.testing.assert_array_equal(result.returns[by_function.env_id], result.returns[by_entry.env_id])
    assert np.abs(result.returns[by_function.env_id]).max() > 0


def test_its_latent_twin_steps_searches_and_pickles(tmp_path, tasks):
    back = tasks[0]
    env = gym.make(back.latent_env_id)
    env.reset(seed=0)
    _, reward, *_, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert reward == info["task_returns"][back.id]
    for mode in ("sync", "async"):
        envs = gym.make_vec(back.latent_env_id, num_envs=2, vectorization_mode=mode)
        envs.reset(seed=0)
        rewards = envs.step(np.zeros((2, *envs.single_action_space.shape), dtype=np.float32))[1]
        envs.close()
        assert rewards.shape == (2,) and np.isfinite(rewards).all()
    run = optimize(back.latent_env_id, seed=0, out=tmp_path / "run", generations=2, warm_start=8,
                   final_episodes=2, curve_episodes=0, progress=False)
    assert np.isfinite(run.final_return) and run.env_steps > 0
    assert pickle.loads(pickle.dumps(back)) is back


def effort(features, terminated):
    """A reward of one's own that charges for control: minus the squared action (every MuJoCo family's ``action``)."""
    action = np.float64(features["action"])  # float64 arithmetic whatever the dtype the action came in
    return -(action * action).sum(axis=-1)


@pytest.mark.parametrize("family", ["swimmer", "walker2d", "ant", "inverteddoublependulum", "pusher"])
def test_a_task_of_ones_own_on_a_zoo_robot_runs_in_the_engine_as_in_its_env_and_its_latent_twin(family):
    ends = latent_envs.load_family(family).tasks
    spec = latent_envs.register_task(f"zoo/{family}Effort-v0", family, reward=effort,
                                     terminates_when=next(iter(ends.values())).terminates_when)
    try:
        params = latent_envs.policy_family(family, "medium").init(0, range(2))
        result = latent_envs.evaluate(spec.env_id, params, seed=3, progress=False)
        assert result.returns[spec.env_id][:, 0].tolist() == gym_returns(spec.env_id, params, 3, family)
        assert result.returns[spec.env_id].max() < 0
        env = gym.make(spec.latent_env_id)  # the family's bundled decoder
        env.reset(seed=0)
        _, reward, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        assert reward < 0
    finally:
        catalogue._USER_TASKS.pop(spec.id)
        for env_id in (spec.env_id, spec.latent_env_id):
            gym.registry.pop(env_id)


def test_a_pickled_task_registers_itself_in_a_fresh_process(tasks):
    back = tasks[0]
    code = ("import pickle, sys, gymnasium as gym; spec = pickle.loads(sys.stdin.buffer.read()); "
            "env = gym.make(spec.env_id); env.reset(seed=0); print(spec.id, env.unwrapped.task.spec.description)")
    out = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(back), capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr.decode()
    assert out.stdout.decode().strip() == "test/HopperBackUpright-v0 upright while moving backward"


@pytest.mark.parametrize(("task_id", "kwargs", "message"), [
    ("HopperX-v0", {}, "a namespace of your own"),
    ("latent_envs/HopperX-v0", {}, "a namespace of your own"),
    ("test/LatentHopperX-v0", {}, "not starting with 'Latent'"),
    ("test/HopperX", {}, "a namespace of your own"),
    ("test/HopperX-v0", {"family": "humanoid"}, "unknown environment family 'humanoid'"),
    ("test/HopperX-v0", {"reward": {"kind": "cubic", "feature": "x_velocity"}}, "unknown reward kind 'cubic'"),
    ("test/HopperX-v0", {"reward": {"kind": "square", "feature": "z", "above": 1}},
     "a square reward needs feature, and may take min; got"),
    ("test/HopperX-v0", {"reward": {"kind": "feature"}}, "a feature reward needs feature; got"),
    ("test/HopperX-v0", {"reward": {"kind": "indicator", "feature": "z", "above": "high"}},
     "a malformed indicator reward .could not convert string to float"),
    ("test/HopperBackUpright-v0", {"reward": {"kind": "feature", "feature": "x_velocity"}},
     "already registered with another definition"),
    ("test/HopperX-v0", {"terminates_when": 3}, "terminates_when must name a boolean feature"),
    ("test/HopperX-v0", {"terminates_when": "fallen"}, "got 'fallen'; its boolean features: unhealthy$"),
    ("test/HopperX-v0", {"terminates_when": "z"}, "must name a boolean feature of hopper, got 'z'"),
    ("test/HopperX-v0", {"reward": {"kind": "square", "feature": "tilt"}},
     "hopper has no feature .tilt.; its features: rootx_pos, .*, foot_joint_vel, x_velocity, z_velocity, z, pitch"),
])
def test_bad_task_definitions_are_refused_by_name(task_id, kwargs, message, tasks):
    back = tasks[0]
    args = {"family": "hopper", "reward": {"kind": "feature", "feature": "x_velocity"}, **kwargs}
    with pytest.raises(ValueError, match=message):
        latent_envs.register_task(task_id, **args)
    assert latent_envs.register_task(back.id, "hopper", dict(back.reward), back.terminates_when,
                                     description=back.description) is back  # the same definition: a no-op


def test_ray_workers_see_the_tasks_of_ones_own(tmp_path, tasks):
    ray = pytest.importorskip("ray")
    from latent_envs.distributed import PolicyRecipe, evaluate_sharded, grid, run_grid

    back, _, by_entry = tasks  # a reward function travels if the workers can import it (or by value from __main__)
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        recipe = PolicyRecipe("hopper", "medium", seed=0, indices=range(8))
        sharded = evaluate_sharded([back.env_id, by_entry.env_id], recipe, seed=3, shards=2, progress=False)
        local = latent_envs.evaluate([back.env_id, by_entry.env_id], recipe.params(), seed=3, progress=False)
        for task in (back, by_entry):
            np.testing.assert_array_equal(sharded.returns[task.id], local.returns[task.id])
        (outcome,) = run_grid(grid([back.latent_env_id], ["cma"], [0], generations=1, warm_start=4, final_episodes=1,
                                   curve_episodes=0), tmp_path / "grid", progress=False)
        assert outcome.status == "finished", outcome.error
        assert outcome.summary["env_id"] == back.latent_env_id
    finally:
        ray.shutdown()


@pytest.fixture
def forget_file_tasks():
    """Unregisters the tasks of namespace ``file`` after the test."""
    yield
    for spec in [t for t in catalogue.user_tasks() if t.id.startswith("file/")]:
        catalogue._USER_TASKS.pop(spec.id)
        for env_id in (spec.env_id, spec.latent_env_id):
            gym.registry.pop(env_id)


STILL = {"tasks": {"file/HopperStill-v0": {
    "family": "hopper", "terminates_when": "unhealthy", "description": "standing still",
    "reward": {"kind": "indicator", "feature": "x_velocity", "between": [-0.1, 0.1]}}}}


def test_a_task_file_registers_its_tasks_for_every_command(tmp_path, capsys, forget_file_tasks):
    import json

    from latent_envs.cli import main

    path = tmp_path / "tasks.json"
    path.write_text(json.dumps(STILL))
    assert main(["tasks", "--task-file", str(path)]) == 0
    assert "file/HopperStill-v0" in capsys.readouterr().out
    assert main(["optimize", "file/LatentHopperStill-v0", "--task-file", str(path), "--algo", "cma", "--generations",
                 "1", "--warm-start", "4", "--final-episodes", "1", "--out", str(tmp_path / "run"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["env_id"] == "file/LatentHopperStill-v0"
    assert "file/HopperStill-v0" in latent_envs.load_family("hopper").task_ids  # evaluate's recovery scores it


@pytest.mark.parametrize(("content", "message"), [
    ("{", "task file is corrupt"),
    ('{"tasks": []}', "a task file is"),
    ('{"tasks": {"file/X-v0": {"family": "hopper", "reward": "__import__(\'os\')"}}}', "reward (an object)"),
    ('{"tasks": {"file/X-v0": {"family": "hopper", "reward": {"kind": "feature", "feature": "z"}, "code": 1}}}',
     "at most family"),
    ('{"tasks": {"file/X-v0": {"family": "hopper", "reward": {"kind": "feature"}}}}', "task 'file/X-v0'"),
    ('{"tasks": {"file/X-v0": {"family": "hopper", "reward": {"kind": "feature", "feature": "z"}, '
     '"reward_threshold": "high"}}}', "reward_threshold must be a finite number"),
])
def test_a_malformed_task_file_is_one_line_naming_it(tmp_path, capsys, content, message, forget_file_tasks):
    from latent_envs.cli import main

    path = tmp_path / "tasks.json"
    path.write_text(content)
    assert main(["tasks", "--task-file", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and message in err, err


def test_a_latent_twin_keeps_its_task(tasks):
    with pytest.raises(ValueError, match="latent twin of latent_envs/HopperJump-v0 runs that task"):
        gym.make("latent_envs/LatentHopperJump-v0", env=tasks[0].env_id)
    with pytest.raises(ValueError, match="latent twin of latent_envs/HopperJump-v0 runs that task"):
        gym.make_vec("latent_envs/LatentHopperJump-v0", num_envs=2, env=tasks[0].env_id)
    env = gym.make("latent_envs/Latent-v0", env=tasks[0].env_id, decoder="hopper-medium-8d")  # the way to do it
    assert env.unwrapped.step(np.zeros(8, np.float32))[4]["task_returns"]
