import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import latent_envs
from latent_envs.envs import Task, make_simulator

ALL_TASKS = latent_envs.list_tasks()
FAMILIES = latent_envs.FAMILY_NAMES


def test_every_catalogue_task_is_registered_and_listed():
    assert len(ALL_TASKS) == 45
    assert all(t.startswith("latent_envs/") and t in gym.registry for t in ALL_TASKS)
    assert latent_envs.list_tasks("reacher") == [
        "latent_envs/ReacherSpeed-v0", "latent_envs/ReacherClockwise-v0",
        "latent_envs/ReacherCounterClockwise-v0", "latent_envs/ReacherRadial-v0"]


def test_registration_is_idempotent():
    before = len(gym.registry)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        latent_envs.register_tasks()
    assert len(gym.registry) == before


@pytest.mark.parametrize("task_id", ALL_TASKS)
def test_env_checkers_pass(task_id):
    env = gym.make(task_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    spec = latent_envs.find_task(task_id)
    assert env.spec.max_episode_steps == latent_envs.load_family(spec.family).max_episode_steps
    env.close()


def test_module_prefixed_id_and_spawned_workers_find_the_tasks():
    env = gym.make("latent_envs:latent_envs/HopperJump-v0")
    assert env.unwrapped.task.spec.id == "HopperJump-v0"
    vec = gym.make_vec("latent_envs:latent_envs/MountainCarLeft-v0", num_envs=2,
                       vectorization_mode="async", vector_kwargs={"context": "spawn"})
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (2, 2)
    vec.close()


def test_unknown_task_names_close_matches():
    with pytest.raises(ValueError, match="Did you mean HopperJump-v0"):
        latent_envs.find_task("HoperJump-v0")
    with pytest.raises(ValueError, match="belongs to hopper, not reacher"):
        Task.from_id("HopperJump-v0", "reacher")


def test_mountain_car_standard_is_gymnasiums_mountain_car_bit_for_bit():
    ref = gym.make("MountainCarContinuous-v0")
    ours = gym.make("latent_envs/MountainCarStandard-v0")
    for trial in range(6):
        a, _ = ref.reset(seed=trial)
        b, _ = ours.reset(seed=trial)
        assert np.array_equal(a, b)
        rng = np.random.default_rng(trial)
        actions = rng.uniform(-1.5, 1.5, (999, 1)).astype(np.float32)  # out-of-range pushes too
        if trial % 2:  # smooth pushes, which reach the goal
            actions = np.tanh(np.cumsum(actions, axis=0) * 3).astype(np.float32)
        for action in actions:
            ra, rb = ref.step(action), ours.step(action)
            assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]
            if ra[2] or ra[3]:
                break


def test_a_car_that_lands_on_the_goal_reaches_it_as_in_gymnasium():
    """A step from this state ends exactly at float32(0.45), Gymnasium's goal as its float32 state sees it."""
    from latent_envs.envs.mountain_car import simulator

    state = np.array([0.4, 0.05090586096048355], np.float32)
    ref, ours = (gym.make(i).unwrapped for i in ("MountainCarContinuous-v0", "latent_envs/MountainCarStandard-v0"))
    for env in (ref, ours):
        env.reset(seed=0)
        env.state = state.copy()
    ra, rb = ref.step(np.zeros(1, np.float32)), ours.step(np.zeros(1, np.float32))
    assert ra[0][0] == np.float32(0.45) and ra[2] and ra[1] == 100.0
    assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]
    cars = simulator(1)
    cars.start(np.array([0]), np.array([0]))
    cars._fresh[:], cars._position[:], cars._velocity[:] = False, state[0], state[1]
    assert cars.step(np.array([0]), np.zeros((1, 1), np.float32))["at_right_goal"].all()


#: each family's task whose reward is its Gymnasium env's own, and that env (with the family's fixed keywords)
STANDARD = [
    ("SwimmerStandard-v0", "Swimmer-v5", {}),
    ("Walker2dStandard-v0", "Walker2d-v5", {}),
    ("AntStandard-v0", "Ant-v5", {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}),
    ("InvertedDoublePendulumStandard-v0", "InvertedDoublePendulum-v5", {}),
    ("PusherStandard-v0", "Pusher-v5", {}),
]


@pytest.mark.parametrize("task,reference,kwargs", STANDARD)
def test_standard_task_is_its_gymnasium_env_step_for_step(task, reference, kwargs):
    """Observation, reward, termination and x-velocity equal Gymnasium's own env's, exactly."""
    ours, ref = gym.make(f"latent_envs/{task}"), gym.make(reference, **kwargs)
    for seed in range(2):
        a, _ = ours.reset(seed=seed)
        b, _ = ref.reset(seed=seed)
        assert np.array_equal(a, b)
        rng = np.random.default_rng(seed)
        for _ in range(300):
            action = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
            sa, sb = ours.step(action), ref.step(action)
            assert np.array_equal(sa[0], sb[0]) and sa[1:4] == sb[1:4]
            assert sa[4].get("x_velocity") == sb[4].get("x_velocity")
            if sa[2] or sa[3]:
                break


@pytest.mark.parametrize("family", FAMILIES)
def test_simulator_equals_gymnasium_env_step_for_step(family):
    """Same resets, same actions: observations, every task's reward and termination agree exactly."""
    tasks = [Task.from_id(t) for t in latent_envs.load_family(family).tasks]
    n, seeds = 5, np.arange(40, 45)
    sim = make_simulator(family, capacity=8, threads=2)
    slots = np.array([0, 2, 3, 6, 7])  # not all slots: exercises the indexed path
    sim.start(slots, seeds)
    spec = latent_envs.load_family(family)  # its envs as the policies see them: actions in [-1, 1]
    envs = [[spec.wrap_env(gym.make(t.spec.env_id).unwrapped) for t in tasks] for _ in range(n)]
    for row, seed in zip(envs, seeds, strict=False):
        for env in row:
            env.reset(seed=int(seed))
    rng = np.random.default_rng(0)
    running = np.ones(n, dtype=bool)
    for _ in range(120):
        idx = np.flatnonzero(running)
        obs = sim.observe(slots[idx])
        actions = rng.uniform(-1, 1, (idx.size, envs[0][0].action_space.shape[0])).astype(np.float32)
        features = sim.step(slots[idx], actions)
        for k, i in enumerate(idx):
            for _j, (task, env) in enumerate(zip(tasks, envs[i], strict=False)):
                own = env.unwrapped
                assert np.array_equal(obs[k], own._get_obs() if family != "mountaincar" else np.float32(own.state))
                o, r, term, trunc, info = env.step(actions[k])
                done = task.terminated(features)[k]
                assert r == task.reward(features, task.terminated(features))[k]
                assert term == done
                for name, value in info.items():
                    assert np.array_equal(features[name][k], value), name
        ended = np.array([envs[i][0].unwrapped.task.terminated({k: v[[n_]] for k, v in features.items()})[0]
                          for n_, i in enumerate(idx)])
        running[idx[ended]] = False
        if not running.any():
            break


@pytest.mark.parametrize("family", FAMILIES)
def test_policies_act_in_the_unit_box_mapped_onto_the_whole_action_box(family):
    """A policy's tanh action in [-1, 1] reaches the env's whole box (Pusher's is [-2, 2]), in
    the env as the policies see it and in the simulator alike."""
    spec = latent_envs.load_family(family)
    env = spec.make_env(spec.task_ids[0])
    own = env.unwrapped.action_space
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    sim = make_simulator(family, capacity=2)
    sim.start(np.arange(2), np.array([0, 1]))
    features = sim.step(np.arange(2), np.array([[-1.0] * own.shape[0], [1.0] * own.shape[0]], dtype=np.float32))
    if "action" in features:
        assert np.array_equal(np.reshape(features["action"], (2, -1)), np.stack([own.low, own.high]))
    assert (family == "pusher") == (own.high[0] == 2)


@pytest.mark.parametrize("task_id", ALL_TASKS)
def test_evaluate_equals_replaying_the_policy_in_the_gymnasium_env(task_id, medium_policies):
    family = latent_envs.find_task(task_id).family
    policies = medium_policies[family][:3]
    seed, episodes = 11, 2
    result = latent_envs.evaluate(task_id, policies, episodes=episodes, seed=seed)
    fam = latent_envs.policy_family(family, "medium")
    env = latent_envs.load_family(family).make_env(task_id)
    for i in range(len(policies)):
        net = fam.to_module(policies[i])
        for j in range(episodes):
            obs, _ = env.reset(seed=seed + i * episodes + j)
            total, steps = 0.0, 0
            with torch.no_grad():
                while True:
                    obs, r, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).numpy())
                    total, steps = total + r, steps + 1
                    if terminated or truncated:
                        break
            assert result.returns[latent_envs.find_task(task_id).id][i, j] == pytest.approx(total, abs=1e-9)
            assert result.lengths[latent_envs.find_task(task_id).id][i, j] == steps


def test_replay_without_no_grad_is_exact_too(medium_policies):
    """The policy module has trainable parameters; its actions must not change under autograd."""
    policies = medium_policies["halfcheetah"][:2]
    result = latent_envs.evaluate("HalfCheetahForward-v0", policies, seed=3)
    fam = latent_envs.policy_family("halfcheetah", "medium")
    env = gym.make("latent_envs/HalfCheetahForward-v0")
    for i in range(2):
        net = fam.to_module(policies[i])
        obs, _ = env.reset(seed=3 + i)
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).detach().numpy())
            total, done = total + r, terminated or truncated
        assert result.returns["HalfCheetahForward-v0"][i, 0] == total


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "mountaincar"])
def test_mujoco_features_read_the_joints_and_the_torso_from_mujoco(family):
    """Every hinge and slide joint by name, the torso's height and pitch, the fingertip: MuJoCo's values."""
    env = latent_envs.load_family(family).make_env(latent_envs.load_family(family).task_ids[0]).unwrapped
    env.reset(seed=3)
    for _ in range(5):
        *_, info = env.step(env.action_space.sample())
    model, data = env.model, env.data
    named = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)  # free and ball joints have no feature
    for j in (j for j in range(model.njnt) if model.jnt_type[j] in named):
        name = model.joint(j).name
        assert info[f"{name}_pos"] == data.qpos[model.jnt_qposadr[j]], name
        assert info[f"{name}_vel"] == data.qvel[model.jnt_dofadr[j]], name
    torso = {"hopper": "torso", "halfcheetah": "torso", "walker2d": "torso"}.get(family)
    if torso is not None:  # the body's origin after the step: its model position moved by the root joints
        height = model.body(torso).pos[2] + data.qpos[1] - model.qpos0[1]
        assert info["z"] == pytest.approx(height) and info["pitch"] == data.qpos[2]
    if family == "reacher":  # where Gymnasium's Reacher reads the fingertip
        assert (info["fingertip_x"], info["fingertip_y"]) == tuple(env.get_body_com("fingertip")[:2])
    if family == "ant":  # the free torso's height
        assert info["z"] == data.qpos[2]
    if family == "pusher":  # where Gymnasium's Pusher reads the tip and the object
        assert (info["tip_x"], info["tip_y"], info["tip_z"]) == tuple(env.get_body_com("tips_arm"))
        assert (info["object_x"], info["object_y"]) == tuple(env.get_body_com("object")[:2])
    if family == "inverteddoublependulum":  # where Gymnasium's pendulum reads its tip
        assert (info["tip_x"], info["tip_y"]) == (data.site_xpos[0][0], data.site_xpos[0][2])
