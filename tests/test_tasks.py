"""Behavioural checks of every registered task: scripted controllers and set-state probes.

Each test drives an env made through ``gym.make`` (so registration, the TimeLimit and the
catalogue are exercised) into a state where a task's reward should fire, and into one where
it should not, and asserts the reward, the termination and the underlying ``info`` features.
"""

from __future__ import annotations

import importlib
import re

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import latent_envs  # noqa: F401  (registers the tasks)
from latent_envs.envs.catalogue import FAMILY_NAMES, load_family

TURN = 2 * np.pi


def make(task: str) -> gym.Env:
    return gym.make(f"latent_envs/{task}")


# ----------------------------------------------------------------------------------------
# Mountain Car
# ----------------------------------------------------------------------------------------

def pump(obs: np.ndarray) -> float:
    """Energy pumping: push along the velocity, right when at rest."""
    return 1.0 if obs[1] >= 0 else -1.0


def braked_pump(obs: np.ndarray) -> float:
    """Pump, but never push left once left of -0.5: builds energy without topping the left hill."""
    return 1.0 if (obs[1] >= 0 or obs[0] < -0.5) else -1.0


def run_mc(task: str, controller, seed: int, steps: int = 2000):
    """Run an episode; returns a list of (action, reward, terminated, truncated, info)."""
    env = make(task)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        a = controller(obs)
        obs, r, term, trunc, info = env.step(np.array([a], dtype=np.float32))
        out.append((a, r, term, trunc, info))
        if term or trunc:
            break
    env.close()
    return out


def mc_height(position: float) -> float:
    return 0.45 * np.sin(3.0 * position) + 0.55


@pytest.mark.parametrize("gain", [1.0, 0.8])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mountaincar_standard_pump_reaches_right_goal(seed, gain):
    # Full-effort pumping (gain 1) needs ~106 steps, so it pays more than 10 in action cost and
    # its return is 100 - 0.1 * steps < 90; pumping at 0.8 reaches the goal more cheaply (> 90).
    steps = run_mc("MountainCarStandard-v0", lambda obs: gain * pump(obs), seed)
    *body, (a, r, term, trunc, info) = steps
    assert term and not trunc
    assert len(steps) < 999
    assert info["position"] >= 0.45 and info["velocity"] >= 0 and info["at_right_goal"]
    assert r == pytest.approx(100.0 - 0.1 * a**2)
    for a_k, r_k, term_k, trunc_k, info_k in body:
        assert not term_k and not trunc_k and not info_k["at_right_goal"]
        assert r_k == pytest.approx(-0.1 * a_k**2)
    total = sum(s[1] for s in steps)
    assert total == pytest.approx(100.0 - 0.1 * sum(s[0] ** 2 for s in steps))
    if gain == 1.0:
        assert total == pytest.approx(100.0 - 0.1 * len(steps)) and 85 < total < 90
    else:
        assert total > 90


@pytest.mark.parametrize("task", ["MountainCarSpeed-v0", "MountainCarHeight-v0"])
def test_mountaincar_speed_height_pump_positive_and_terminates_at_right_goal(task):
    steps = run_mc(task, pump, seed=0)
    *body, (_, _, term, trunc, info) = steps
    assert term and not trunc
    assert info["position"] >= 0.45 and info["velocity"] >= 0 and info["at_right_goal"]
    assert not any(s[2] or s[4]["at_right_goal"] for s in body)
    assert sum(s[1] for s in steps) > 0


def test_mountaincar_speed_reward_is_velocity_squared():
    steps = run_mc("MountainCarSpeed-v0", pump, seed=1)
    for _, r, _, _, info in steps:
        assert r == pytest.approx(info["velocity"] ** 2, rel=1e-9, abs=1e-15)
    # the pump builds real speed: late rewards are far above the first ones
    assert max(s[1] for s in steps) > 1e-3 > steps[0][1]


@pytest.mark.parametrize("seed", [0, 3])
def test_mountaincar_height_reward_thresholded_at_02(seed):
    steps = run_mc("MountainCarHeight-v0", pump, seed)
    below = above = 0
    for _, r, _, _, info in steps:
        h = mc_height(float(info["position"]))
        assert info["height"] == pytest.approx(h, abs=1e-9)
        if h < 0.2:
            below += 1
            assert r == 0.0
        else:
            above += 1
            assert r == pytest.approx(h**2, rel=1e-9)
            assert r >= 0.04 - 1e-9
    assert below > 0 and above > 0  # both branches were exercised


def test_mountaincar_left_pump_reaches_left_goal():
    for seed in (0, 1, 2):
        steps = run_mc("MountainCarLeft-v0", pump, seed)
        *body, (a, r, term, trunc, info) = steps
        assert term and not trunc
        assert info["position"] <= -1.1 and info["at_left_goal"]
        assert r == pytest.approx(100.0 - 0.1 * a**2)
        assert not any(s[2] or s[4]["at_left_goal"] for s in body)
        assert sum(s[1] for s in steps) > 90


def test_mountaincar_left_constant_push_cannot_climb():
    # The push (0.0015) is weaker than gravity on the upper left slope: the car never gets
    # to p <= -1.1, so the left task must never terminate nor pay the bonus.
    steps = run_mc("MountainCarLeft-v0", lambda obs: -1.0, seed=0)
    assert len(steps) == 999
    assert steps[-1][3] and not steps[-1][2]
    assert not any(s[2] for s in steps)
    assert min(s[4]["position"] for s in steps) > -1.1
    assert all(r == pytest.approx(-0.1) for _, r, *_ in steps)


@pytest.mark.parametrize("seed", [0, 1])
def test_mountaincar_left_right_hill_is_not_a_goal(seed):
    steps = run_mc("MountainCarLeft-v0", braked_pump, seed)
    hits = [k for k, s in enumerate(steps) if s[4]["at_right_goal"]]
    assert hits, "controller should reach the right hill top"
    k = hits[0]
    a, r, term, trunc, info = steps[k]
    assert info["position"] >= 0.45 and info["velocity"] >= 0
    assert not term and r == pytest.approx(-0.1 * a**2)  # no +100 at the right hill
    # the episode goes on, never pays a bonus, ends only by the time limit
    assert len(steps) == 999 and steps[-1][3] and not any(s[2] for s in steps)
    assert max(s[1] for s in steps) <= 0.0
    assert min(s[4]["position"] for s in steps) > -1.1
    # the right goal also needs v >= 0: rolling back down from the hill top is not at the goal
    env = make("MountainCarLeft-v0")
    obs, _ = env.reset(seed=seed)
    for _ in range(k + 20):  # up the right hill and onto the right wall
        obs, *_ = env.step(np.array([braked_pump(obs)], dtype=np.float32))
    backwards = 0
    for _ in range(150):  # as in Gymnasium, the wall at 0.6 keeps v: braking takes ~80 steps
        obs, r, term, _, info = env.step(np.array([-1.0], dtype=np.float32))
        assert not term and r == pytest.approx(-0.1)
        assert info["at_right_goal"] == (info["position"] >= 0.45 and info["velocity"] >= 0)
        if info["position"] < 0.45:
            break
        backwards += info["velocity"] < 0
    assert backwards > 0
    # the same controller on the standard task terminates at exactly that step with the bonus
    std = run_mc("MountainCarStandard-v0", braked_pump, seed)
    assert len(std) == k + 1 and std[-1][2]
    assert std[-1][1] == pytest.approx(100.0 - 0.1 * a**2)


def test_mountaincar_zero_action_never_terminates():
    steps = run_mc("MountainCarStandard-v0", lambda obs: 0.0, seed=0)
    assert len(steps) == 999
    assert steps[-1][3] and not steps[-1][2]
    assert not any(s[3] for s in steps[:-1])
    assert not any(s[2] for s in steps)
    assert all(s[1] == 0.0 for s in steps)
    assert sum(s[1] for s in steps) == 0.0


def test_mountaincar_matches_gymnasium_dynamics():
    """Obs, reward and termination bit-identical to MountainCarContinuous-v0 (incl. clipped actions)."""
    ours, ref = make("MountainCarStandard-v0"), gym.make("MountainCarContinuous-v0")
    for seed in (0, 1):
        oa, _ = ours.reset(seed=seed)
        ob, _ = ref.reset(seed=seed)
        assert np.array_equal(oa, ob)
        rng = np.random.default_rng(seed)
        for t in range(999):
            a = rng.uniform(-2.0, 2.0, 1).astype(np.float32) if t % 2 else np.array([pump(oa)], dtype=np.float32)
            sa, sb = ours.step(a), ref.step(a)
            assert np.array_equal(sa[0], sb[0])
            assert sa[1] == sb[1] and sa[2] == sb[2]
            oa = sa[0]
            if sa[2] or sa[3]:
                break
        assert sa[2], "the mixed controller should reach the goal"


# ----------------------------------------------------------------------------------------
# Reacher
# ----------------------------------------------------------------------------------------

def same_info(a: dict, b: dict) -> bool:
    """Two steps' infos hold the same features (arrays, such as the action, compared by value)."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def tip_geometry(env):
    """Fingertip planar offset from the arm base, and mj_objectVelocity's linear velocity."""
    u = env.unwrapped
    model, data = u.model, u.data
    tip, base = model.body("fingertip").id, model.body("body0").id
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, tip, vel, 0)
    r = (data.xpos[tip] - data.xpos[base])[:2].copy()
    return r, vel[3:].copy()


def check_tip_features(env, info):
    r, v = tip_geometry(env)
    assert abs(info["fingertip_speed"] - np.linalg.norm(v)) <= 1e-12
    radius = np.linalg.norm(r)
    assert abs(info["radial_velocity"] - r @ v[:2] / radius) <= 1e-12
    assert abs(info["tangential_velocity"] - (r[0] * v[1] - r[1] * v[0]) / radius) <= 1e-12


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_reacher_shoulder_torque_spins_ccw_or_cw(sign):
    ccw, cw, speed = make("ReacherCounterClockwise-v0"), make("ReacherClockwise-v0"), make("ReacherSpeed-v0")
    envs = (ccw, cw, speed)
    for e in envs:
        e.reset(seed=0)
    angle = np.arctan2(*tip_geometry(ccw)[0][::-1])
    rewards = {e: [] for e in envs}
    action = np.array([sign, 0.0], dtype=np.float32)
    for _t in range(12):
        steps = [e.step(action) for e in envs]
        info = steps[0][4]
        assert same_info(steps[1][4], info) and same_info(steps[2][4], info)  # same physics in every task
        for e, s in zip(envs, steps, strict=False):
            rewards[e].append(s[1])
        check_tip_features(ccw, info)
        # geometry: the fingertip's polar angle about the base turns the way the torque pushes
        new_angle = np.arctan2(*tip_geometry(ccw)[0][::-1])
        turned = np.angle(np.exp(1j * (new_angle - angle)))
        angle = new_angle
        assert np.sign(turned) == sign
        assert np.sign(info["tangential_velocity"]) == sign
        assert steps[2][1] == float(info["fingertip_speed"] > 6.0)
    fired, silent = (rewards[ccw], rewards[cw]) if sign > 0 else (rewards[cw], rewards[ccw])
    assert fired[0] == 0.0  # starts from (almost) rest: |tangential| < 1 on the first step
    assert all(r == 1.0 for r in fired[3:])
    assert sum(silent) == 0.0
    # a sustained spin is fast: the speed task fires by the end
    assert rewards[speed][-1] == 1.0 and rewards[speed][0] == 0.0


def test_reacher_zero_action_no_speed():
    env = make("ReacherSpeed-v0")
    env.reset(seed=0)
    total, n, trunc = 0.0, 0, False
    while not trunc:
        _, r, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        assert not term
        assert info["fingertip_speed"] < 0.1
        check_tip_features(env, info)
        total += r
        n += 1
    assert n == 50 and total == 0.0


@pytest.mark.parametrize(
    "q2, w2, extends",
    [
        (np.pi / 2 + 1.0, -50.0, True),   # bent left, opening towards straight
        (-np.pi / 2 - 1.0, 50.0, True),   # bent right, opening towards straight
        (np.pi / 2 - 1.0, 50.0, False),   # folding up
        (-np.pi / 2 + 1.0, -50.0, False),
    ],
)
def test_reacher_radial(q2, w2, extends):
    # The elbow turns by about w2 * dt = 1 rad in the step, passing q2 = +-pi/2; extending the
    # arm (|q2| decreasing) moves the fingertip away from the base: radial velocity > 0.
    env = make("ReacherRadial-v0")
    u = env.unwrapped
    env.reset(seed=0)
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    qpos[:2], qvel[:2] = (0.0, q2), (0.0, w2)
    u.set_state(qpos, qvel)
    radius0 = np.linalg.norm(tip_geometry(env)[0])
    _, r, term, _, info = env.step(np.zeros(2, dtype=np.float32))
    radius1 = np.linalg.norm(tip_geometry(env)[0])
    check_tip_features(env, info)
    assert not term
    assert abs(u.data.qpos[1]) < abs(q2) if extends else abs(u.data.qpos[1]) > abs(q2)
    if extends:
        assert radius1 > radius0
        assert info["radial_velocity"] > 3.0
        assert r == 1.0
    else:
        assert radius1 < radius0
        assert info["radial_velocity"] < -3.0
        assert r == 0.0


def test_reacher_radial_silent_while_spinning():
    # A straight arm spun at the shoulder is fast but moves tangentially only.
    env = make("ReacherRadial-v0")
    env.reset(seed=0)
    for _ in range(12):
        _, r, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        assert abs(info["radial_velocity"]) < 0.5
        assert r == 0.0
    assert info["fingertip_speed"] > 6.0


def test_reacher_fingertip_velocity_matches_mj_object_velocity():
    env = make("ReacherSpeed-v0")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        _, r, _, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        check_tip_features(env, info)
        assert r == float(info["fingertip_speed"] > 6.0)


# ----------------------------------------------------------------------------------------
# Hopper
# ----------------------------------------------------------------------------------------

HOPPER_TASKS = ("HopperForward-v0", "HopperBackward-v0", "HopperStandstill-v0", "HopperJump-v0")


def step_after(task: str, seed: int = 0, qpos_set=None, qvel_set=None, steps: int = 1):
    """The first ``steps`` zero-action steps of ``task`` from its reset state with some of ``qpos``/``qvel`` set."""
    env = make(task)
    u = env.unwrapped
    env.reset(seed=seed)
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    for i, v in (qpos_set or {}).items():
        qpos[i] = v
    for i, v in (qvel_set or {}).items():
        qvel[i] = v
    u.set_state(qpos, qvel)
    out = []
    for _ in range(steps):
        out.append(env.step(np.zeros(env.action_space.shape, dtype=np.float32)))
        if out[-1][2]:
            break
    return out


@pytest.mark.parametrize("vx", [3.0, -3.0, 0.3, -0.3])
def test_hopper_forward_backward(vx):
    rewards = {}
    for task in HOPPER_TASKS:
        (_, r, term, _, info), = step_after(task, qvel_set={0: vx})
        assert not term
        assert np.sign(info["x_velocity"]) == np.sign(vx)
        assert 0.8 * abs(vx) < abs(info["x_velocity"]) < 1.2 * abs(vx)
        rewards[task] = r
    fast = abs(vx) > 1
    assert rewards["HopperForward-v0"] == (1.0 if fast and vx > 0 else 0.0)
    assert rewards["HopperBackward-v0"] == (1.0 if fast and vx < 0 else 0.0)
    assert rewards["HopperStandstill-v0"] == 0.0  # 0.3 is slow but not standing still
    assert rewards["HopperJump-v0"] == 0.0


def test_hopper_standstill_zero_action():
    for task in HOPPER_TASKS:
        env = make(task)
        env.reset(seed=0)
        for _ in range(3):
            _, r, term, _, info = env.step(np.zeros(3, dtype=np.float32))
            assert not term
            assert abs(info["x_velocity"]) <= 0.05
            assert 1.1 < info["z"] < 1.3
            assert r == (1.0 if task == "HopperStandstill-v0" else 0.0)


def test_hopper_jump_height():
    (_, r, term, _, info), = step_after("HopperJump-v0", qpos_set={1: 1.5})
    assert not term and info["z"] > 1.3 and r == 1.0
    (_, r, term, _, info), = step_after("HopperJump-v0", qpos_set={1: 1.25})
    assert not term and info["z"] < 1.3 and r == 0.0


@pytest.mark.parametrize("qpos_set", [{2: 0.5}, {2: -0.5}, {1: 0.6}])
def test_hopper_unhealthy_terminates_every_task(qpos_set):
    for task in HOPPER_TASKS:
        healthy = step_after(task, steps=3)
        assert len(healthy) == 3 and not any(s[2] or s[4]["unhealthy"] for s in healthy)
        (_, _, term, trunc, info), = step_after(task, qpos_set=qpos_set, steps=3)
        assert term and not trunc and info["unhealthy"]


@pytest.mark.parametrize("task,reference,threshold", [("HopperForward-v0", "Hopper-v5", 1.0),
                                                     ("HalfCheetahForward-v0", "HalfCheetah-v5", 2.0)])
def test_dynamics_observation_and_termination_match_gymnasium(task, reference, threshold):
    ours, ref = make(task), gym.make(reference)
    oa, _ = ours.reset(seed=1)
    ob, _ = ref.reset(seed=1)
    assert np.array_equal(oa, ob)
    rng = np.random.default_rng(0)
    for _ in range(300):
        a = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        sa, sb = ours.step(a), ref.step(a)
        assert np.array_equal(sa[0], sb[0])
        assert sa[4]["x_velocity"] == sb[4]["x_velocity"]
        assert sa[2] == sb[2]
        assert sa[1] == float(sa[4]["x_velocity"] > threshold)
        if sa[2]:
            break
    if task.startswith("Hopper"):
        assert sa[2], "random torques should make the hopper fall"


# ----------------------------------------------------------------------------------------
# HalfCheetah
# ----------------------------------------------------------------------------------------

CHEETAH_TASKS = ("HalfCheetahForward-v0", "HalfCheetahBackward-v0", "HalfCheetahFrontflip-v0", "HalfCheetahBackflip-v0")


def cheetah_envs(seed: int = 0):
    envs = {task: make(task) for task in CHEETAH_TASKS}
    for env in envs.values():
        env.reset(seed=seed)
    return envs


def set_all(envs, qpos_set=None, qvel_set=None, zero_qvel=False):
    for env in envs.values():
        u = env.unwrapped
        qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
        if zero_qvel:
            qvel[:] = 0
        for i, v in (qpos_set or {}).items():
            qpos[i] = v
        for i, v in (qvel_set or {}).items():
            qvel[i] = v
        u.set_state(qpos, qvel)


def step_all(envs):
    out = {task: env.step(np.zeros(6, dtype=np.float32)) for task, env in envs.items()}
    infos = [s[4] for s in out.values()]
    assert all(same_info(i, infos[0]) for i in infos)
    assert not any(s[2] for s in out.values())  # HalfCheetah never terminates
    return {task: s[1] for task, s in out.items()}, infos[0]


@pytest.mark.parametrize("vx", [5.0, -5.0])
def test_halfcheetah_forward_backward(vx):
    envs = cheetah_envs()
    set_all(envs, qvel_set={0: vx})
    rewards, info = step_all(envs)
    assert np.sign(info["x_velocity"]) == np.sign(vx) and abs(info["x_velocity"]) > 4.0
    assert rewards["HalfCheetahForward-v0"] == (1.0 if vx > 0 else 0.0)
    assert rewards["HalfCheetahBackward-v0"] == (0.0 if vx > 0 else 1.0)
    assert rewards["HalfCheetahFrontflip-v0"] == rewards["HalfCheetahBackflip-v0"] == 0.0


def test_halfcheetah_zero_action_no_reward():
    envs = cheetah_envs()
    for _ in range(5):
        rewards, info = step_all(envs)
        assert abs(info["x_velocity"]) < 2.0
        assert all(r == 0.0 for r in rewards.values())


@pytest.mark.parametrize("direction", [1, -1])
def test_halfcheetah_flip(direction):
    envs = cheetah_envs(seed=0)
    u = envs["HalfCheetahFrontflip-v0"].unwrapped
    pitch0 = u.data.qpos[2].copy()
    fired, silent = ("HalfCheetahFrontflip-v0", "HalfCheetahBackflip-v0")[::direction]

    # one full turn (plus margin) past the reset pitch: the flip task pays once. The margin is
    # 0.3 rad because the nose-up cheetah pitches back by ~0.2 rad within two steps.
    set_all(envs, qpos_set={2: pitch0 + direction * (TURN + 0.3)})
    rewards, info = step_all(envs)
    assert direction * (u.data.qpos[2] - pitch0) > TURN
    assert rewards[fired] == 1.0 and rewards[silent] == 0.0
    assert rewards["HalfCheetahForward-v0"] == rewards["HalfCheetahBackward-v0"] == 0.0

    # still past the same turn on the next step: nothing new
    rewards, info = step_all(envs)
    assert direction * (u.data.qpos[2] - pitch0) > TURN
    assert rewards[fired] == 0.0 and rewards[silent] == 0.0

    # back to the first turn and across it again: already counted
    set_all(envs, qpos_set={2: pitch0 + direction * 0.1})
    rewards, _ = step_all(envs)
    assert rewards[fired] == 0.0 and rewards[silent] == 0.0
    set_all(envs, qpos_set={2: pitch0 + direction * (TURN + 0.3)})
    rewards, _ = step_all(envs)
    assert rewards[fired] == 0.0 and rewards[silent] == 0.0

    # a second full turn pays again
    set_all(envs, qpos_set={2: pitch0 + direction * (2 * TURN + 0.3)})
    rewards, _ = step_all(envs)
    assert direction * (u.data.qpos[2] - pitch0) > 2 * TURN
    assert rewards[fired] == 1.0 and rewards[silent] == 0.0


def test_halfcheetah_flip_counts_from_reset_pitch():
    # seed 4 starts nose down (pitch0 ~ +0.095), seed 0 nose up (pitch0 ~ -0.092): a pitch just
    # past 2 pi in absolute terms is short of a turn from the first, and just short of 2 pi
    # absolute is past a turn from the second.
    envs = cheetah_envs(seed=4)
    u = envs["HalfCheetahFrontflip-v0"].unwrapped
    pitch0 = u.data.qpos[2].copy()
    assert pitch0 > 0.07
    set_all(envs, qpos_set={2: TURN + 0.03}, zero_qvel=True)
    rewards, info = step_all(envs)
    assert TURN < u.data.qpos[2] < pitch0 + TURN
    assert rewards["HalfCheetahFrontflip-v0"] == 0.0

    envs = cheetah_envs(seed=0)
    u = envs["HalfCheetahFrontflip-v0"].unwrapped
    pitch0 = u.data.qpos[2].copy()
    assert pitch0 < -0.07
    set_all(envs, qpos_set={2: TURN - 0.03}, zero_qvel=True)
    rewards, info = step_all(envs)
    assert pitch0 + TURN < u.data.qpos[2] < TURN
    assert rewards["HalfCheetahFrontflip-v0"] == 1.0
    assert rewards["HalfCheetahBackflip-v0"] == 0.0


def test_halfcheetah_positive_pitch_is_nose_down():
    env = make("HalfCheetahFrontflip-v0")
    u = env.unwrapped
    env.reset(seed=0)
    qpos = u.data.qpos.copy()
    qpos[2] = 0.5
    u.set_state(qpos, u.data.qvel.copy())  # set_state runs mj_forward
    torso = u.model.body("torso").id
    head = u.model.geom("head").id
    assert u.data.xmat[torso].reshape(3, 3)[2, 0] < -0.4  # torso x axis (forward) points down
    assert u.data.geom_xpos[head][2] < u.data.xpos[torso][2]


def test_one_parser_reads_every_spelling_of_a_task_id():
    from latent_envs.envs.catalogue import parse_task_id

    for spelling in ("HopperJump-v0", "latent_envs/HopperJump-v0", "latent_envs:latent_envs/HopperJump-v0"):
        assert parse_task_id(spelling) == ("HopperJump-v0", False)
        assert latent_envs.find_task(spelling).id == "HopperJump-v0"
    for spelling in ("latent_envs/LatentHopperJump-v0", "latent_envs:latent_envs/LatentHopperJump-v0"):
        assert parse_task_id(spelling) == ("HopperJump-v0", True)
    with pytest.raises(ValueError, match="a latent task id where a task id is wanted .* Did you mean HopperJump-v0?"):
        latent_envs.find_task("latent_envs/LatentHopperJump-v0")
    for bad in ("other_ns/HopperJump-v0", "HopperJump", "no spaces-v0"):
        with pytest.raises(ValueError):
            parse_task_id(bad)
    result = latent_envs.evaluate("HopperJump-v0", latent_envs.policy_family("hopper", "small").init(0, range(1)))
    assert result.returns["latent_envs:latent_envs/HopperJump-v0"] is result.returns["HopperJump-v0"]
    with pytest.raises(KeyError):
        result.returns["latent_envs/LatentHopperJump-v0"]


# ----------------------------------------------------------------------------------------
# The zoo: Swimmer, Walker2d, Ant, InvertedDoublePendulum, Pusher
# ----------------------------------------------------------------------------------------

#: (task, qpos entries set, qvel entries set, the first zero-action step's reward, its termination)
ZOO_STEPS = [
    ("SwimmerForward-v0", {}, {0: 1.0}, 1.0, False),
    ("SwimmerBackward-v0", {}, {0: 1.0}, 0.0, False),
    ("SwimmerTurnLeft-v0", {}, {2: 2.0}, 1.0, False),  # the heading's hinge, counter-clockwise
    ("SwimmerTurnRight-v0", {}, {2: 2.0}, 0.0, False),
    ("SwimmerTurnRight-v0", {}, {2: -2.0}, 1.0, False),
    ("Walker2dForward-v0", {}, {0: 3.0}, 1.0, False),
    ("Walker2dBackward-v0", {}, {0: 3.0}, 0.0, False),
    ("Walker2dJump-v0", {1: 1.6}, {}, 1.0, False),
    ("Walker2dJump-v0", {}, {}, 0.0, False),
    ("Walker2dStandstill-v0", {1: 0.5}, {}, 1.0, True),  # fallen: unhealthy ends every task
    ("AntForward-v0", {}, {0: 3.0}, 1.0, False),
    ("AntBackward-v0", {}, {0: 3.0}, 0.0, False),
    ("AntTurnLeft-v0", {}, {5: 3.0}, 1.0, False),  # the torso's angular velocity about its (upright) z axis
    ("AntTurnRight-v0", {}, {5: 3.0}, 0.0, False),
    ("AntTurnRight-v0", {}, {5: -3.0}, 1.0, False),
    ("AntForward-v0", {2: 1.2}, {}, 0.0, True),  # torso above 1: unhealthy
    ("InvertedDoublePendulumLeft-v0", {0: -0.5}, {}, 1.0, False),
    ("InvertedDoublePendulumRight-v0", {0: -0.5}, {}, 0.0, False),
    ("InvertedDoublePendulumRight-v0", {1: 1.2}, {}, 0.0, True),  # the first pole tilted: the tip falls below 1
    ("PusherReachHigh-v0", {1: -0.52}, {}, 1.0, False),  # shoulder lifted
    ("PusherReachLeft-v0", {0: 1.5}, {}, 1.0, False),  # shoulder panned left
    ("PusherReachRight-v0", {0: -2.0}, {}, 1.0, False),
    ("PusherReachLeft-v0", {}, {}, 0.0, False),
]


@pytest.mark.parametrize("task,qpos_set,qvel_set,reward,terminated", ZOO_STEPS)
def test_zoo_task_rewards_the_behaviour_it_names(task, qpos_set, qvel_set, reward, terminated):
    (_, r, term, trunc, info), = step_after(task, qpos_set=qpos_set, qvel_set=qvel_set)
    assert (r, term, trunc) == (reward, terminated, False), info


def test_ant_heading_turns_with_the_torso():
    from latent_envs.envs.ant import heading

    yaw = np.linspace(-3.0, 3.0, 13)
    quaternions = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=-1)  # rotations about z
    qpos = np.concatenate([np.zeros((13, 3)), quaternions], axis=-1)
    assert np.allclose(heading(qpos), yaw)


def test_pusher_touch_reads_the_tip_to_object_distance():
    env = make("PusherTouch-v0")
    u = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        _, r, *_, info = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
        distance = np.linalg.norm(u.get_body_com("object") - u.get_body_com("tips_arm"))
        assert info["tip_object_distance"] == distance and r == float(distance < 0.1)


def _condition(reward: dict) -> str:
    """The code span an env's docstring writes for an indicator reward, e.g. ``x_velocity > 1``."""
    feature = reward["feature"]
    if "above" in reward:
        return f"{feature} > {reward['above']:g}"
    if "below" in reward:
        return f"{feature} < {reward['below']:g}"
    lo, hi = reward["between"]
    return f"{lo:g} <= {feature} <= {hi:g}"


@pytest.mark.parametrize("family", FAMILY_NAMES)
def test_env_docstring_states_the_catalogues_thresholds(family):
    """Each env's ``## Rewards`` names every indicator task with the condition its catalogue entry sets."""
    spec = load_family(family)
    doc = " ".join(importlib.import_module(spec.module).ENV.__doc__.split())
    for task_id, task in spec.tasks.items():
        if task.reward["kind"] != "indicator":
            continue
        after = doc.partition(f"``{task_id}``")[2]
        assert after, f"{family}'s docstring does not name {task_id}"
        stated = re.search(r"``([^`]+)``", after).group(1)
        assert stated == _condition(dict(task.reward)), f"{task_id}: docstring says {stated!r}"


@pytest.mark.parametrize("family", FAMILY_NAMES)
def test_every_catalogue_termination_names_a_boolean_feature(family):
    entry = load_family(family)
    ends = {task.terminates_when for task in entry.tasks.values()} - {None}
    assert ends <= set(entry.boolean_features()), (ends, entry.boolean_features())


CATALOGUE_DAMAGE = {
    "an unknown family key": (lambda r: r.update(max_episode_stpes=3),
                              r"the file: unknown keys \['max_episode_stpes'\]"),
    "an unknown task key": (lambda r: r["tasks"]["HopperJump-v0"].update(terminate_when="unhealthy"),
                            r"task HopperJump-v0: unknown keys \['terminate_when'\]"),
    "an unknown reward kind": (lambda r: r["tasks"]["HopperJump-v0"].update(reward={"kind": "nope"}),
                               "task HopperJump-v0: unknown reward kind 'nope'"),
    "names shorter than the bounds": (lambda r: r["observation_bounds"].update(names=["a"]),
                                      "observation bounds must be lists of one length"),
    "a module outside the package": (lambda r: r.update(module="os"),
                                     "module must name a module of latent_envs.envs, got 'os'"),
    "an unknown probes key": (lambda r: r["probes"].update(extra=1), r"probes: unknown keys \['extra'\]"),
    "a missing task key": (lambda r: r["tasks"]["HopperJump-v0"].pop("description"),
                           r"task HopperJump-v0: missing keys \['description'\]"),
    "tasks as a list": (lambda r: r.update(tasks=list(r["tasks"])), "tasks must be an object of task ids"),
}


@pytest.mark.parametrize("damage", CATALOGUE_DAMAGE, ids=list(CATALOGUE_DAMAGE))
def test_a_malformed_catalogue_file_is_refused_naming_the_file_and_key(damage):
    import copy
    import json
    from importlib import resources

    from latent_envs.envs.catalogue import family_from_json

    raw = json.loads(resources.files("latent_envs.tasks").joinpath("hopper.json").read_text())
    assert family_from_json(copy.deepcopy(raw)).name == "hopper"
    change, message = CATALOGUE_DAMAGE[damage]
    change(raw)
    with pytest.raises(ValueError, match=rf"^tasks/hopper\.json: {message}"):
        family_from_json(raw)
