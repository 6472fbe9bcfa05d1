"""Gymnasium's contract on every registered id: checkers, pickling, async vectorization, rendering."""

import copy
import os
import pickle
import shutil
import signal
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.env_match import check_environments_match
from gymnasium.utils.passive_env_checker import env_render_passive_checker
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import latent_envs
from latent_envs import LatentActionEnv

TASK_IDS = latent_envs.list_tasks()
LATENT_IDS = latent_envs.list_tasks(latent=True)
FIRST_OF_FAMILY = [latent_envs.list_tasks(f)[0] for f in latent_envs.FAMILY_NAMES]
MOUNTAIN_CAR, LATENT_MOUNTAIN_CAR = "latent_envs/MountainCarStandard-v0", "latent_envs/LatentMountainCarStandard-v0"
#: codes of the bundled Mountain Car decoder whose cars reach the goal in about 90 steps (of 999)
QUICK_CARS = np.array([[0.96, 0.91], [0.63, 0.83]], dtype=np.float32)


def short_latent(latent_id: str, steps: int = 25, render_mode: str | None = None, **kwargs) -> gym.Env:
    """``gym.make(latent_id)`` with its task episodes cut at ``steps`` steps: every check at a
    fraction of the cost of full episodes."""
    task = gym.make(gym.spec(latent_id).kwargs["env"], max_episode_steps=steps,
                    **({"render_mode": "rgb_array"} if render_mode else {}))
    return gym.make(latent_id, env=task, render_mode=render_mode, **kwargs)


@pytest.fixture
def no_warnings():
    """The checkers' warnings fail the test, but for the unbounded observations of the MuJoCo
    families and Pusher's [-2, 2] action box (Gymnasium's MuJoCo envs declare them so)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", r".*A Box observation space (minimum|maximum) value is -?infinity")
        warnings.filterwarnings("ignore", r".*For Box action spaces, we recommend using a symmetric and normalized")
        yield


@pytest.fixture
def pygame_renders():
    pytest.importorskip("pygame", reason="Mountain Car renders with pygame (the render extra)")


@pytest.fixture(scope="session")
def mujoco_renders():
    """MuJoCo renders offscreen through EGL unless ``MUJOCO_GL`` names another backend."""
    with pytest.MonkeyPatch.context() as patch:
        if "MUJOCO_GL" not in os.environ:
            patch.setenv("MUJOCO_GL", "egl")
        try:
            env = gym.make("latent_envs/ReacherSpeed-v0", render_mode="rgb_array")
            env.reset(seed=0)
            env.render()
            env.close()
        except Exception as error:  # no OpenGL backend on this machine
            pytest.skip(f"MuJoCo cannot render offscreen with MUJOCO_GL={os.environ['MUJOCO_GL']}: {error!r}")
        yield


# -- checkers -----------------------------------------------------------------------------------
@pytest.mark.parametrize("latent_id", LATENT_IDS)
def test_checkers_pass_on_every_latent_id(latent_id, no_warnings):
    env = short_latent(latent_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)


@pytest.mark.parametrize("env_id", FIRST_OF_FAMILY + [latent_envs.list_tasks(f, latent=True)[0]
                                                      for f in ("halfcheetah", "hopper", "mountaincar")])
def test_render_checks_pass_with_rgb_array(env_id, request, no_warnings):
    request.getfixturevalue("pygame_renders" if "MountainCar" in env_id else "mujoco_renders")
    env = gym.make(env_id, render_mode="rgb_array")
    if env_id in LATENT_IDS:  # every declared mode too: the latent ids declare only array modes
        gym_check_env(env.unwrapped)
    else:  # the task envs also declare "human", which needs a display
        gym_check_env(env.unwrapped, skip_render_check=True)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env_render_passive_checker(env.unwrapped)
    env.close()


# -- pickling -----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", TASK_IDS + LATENT_IDS)
def test_every_env_pickles_and_copies_into_an_env_that_steps_identically(env_id):
    """Identical to the pickled copy, the deep copy and another env of the id (Gymnasium's determinism test)."""
    latent = env_id in LATENT_IDS

    def make():
        return short_latent(env_id) if latent else gym.make(env_id)

    env = make()
    for other in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env), make()):
        check_environments_match(env, other, num_steps=3 if latent else 30, seed=7)


@pytest.mark.parametrize("latent_id", LATENT_IDS)
def test_the_vector_form_pickles_and_copies(latent_id):
    envs = gym.make_vec(latent_id, num_envs=2)
    envs.reset(seed=5)
    for clone in (pickle.loads(pickle.dumps(envs)), copy.deepcopy(envs)):
        assert (clone.task_id, clone.num_envs, clone.episodes, clone.action_space) == (
            envs.task_id, envs.num_envs, envs.episodes, envs.action_space)
        assert clone.decoder.card == envs.decoder.card and clone._pending == envs._pending
        for a, b in zip(clone.decoder.network.parameters(), envs.decoder.network.parameters(), strict=True):
            assert torch.equal(a, b)


@pytest.mark.parametrize("task_id", FIRST_OF_FAMILY)
def test_a_pickled_or_copied_vector_form_steps_identically(task_id):
    """The vector form's state is that of every latent id: one id per family steps."""
    envs = gym.make_vec(latent_envs.find_task(task_id).latent_env_id, num_envs=2)
    actions = QUICK_CARS if task_id == MOUNTAIN_CAR else np.random.default_rng(0).uniform(
        -1, 1, envs.action_space.shape).astype(np.float32)
    results = []
    for e in (envs, pickle.loads(pickle.dumps(envs)), copy.deepcopy(envs)):
        e.reset(seed=5)
        results.append(e.step(actions))
    assert data_equivalence(results[1], results[0]) and data_equivalence(results[2], results[0])


def test_a_pickled_latent_env_carries_on_where_it_was():
    env = short_latent(LATENT_MOUNTAIN_CAR)
    env.reset(seed=2)
    env.step(env.action_space.sample())
    clone = pickle.loads(pickle.dumps(env))
    action = np.array([0.3, -0.2], dtype=np.float32)
    assert data_equivalence(clone.step(action), env.step(action))  # the seed drawn from the same np_random


def test_a_bundled_decoder_pickles_by_name_any_other_by_value(tmp_path, random_decoder):
    assert len(pickle.dumps(gym.make(LATENT_MOUNTAIN_CAR))) < 20_000
    decoder = random_decoder("mountaincar", "small", 3)
    decoder.save(tmp_path / "dec")
    action = np.array([0.1, 0.5, -0.9], dtype=np.float32)
    for given in (str(tmp_path / "dec"), decoder):
        env = short_latent("latent_envs/LatentMountainCarLeft-v0", decoder=given)
        blob = pickle.dumps(env)
        shutil.rmtree(tmp_path / "dec", ignore_errors=True)  # the copy needs no file
        clone = pickle.loads(blob)
        for e in (env, clone):
            e.reset(seed=1)
        assert data_equivalence(clone.step(action), env.step(action))
        assert clone.unwrapped.decoder is not env.unwrapped.decoder


def test_a_bundled_name_means_the_bundled_decoder_whatever_the_working_folder_holds(tmp_path, monkeypatch,
                                                                                     random_decoder):
    name = "mountaincar-medium-2d"
    random_decoder("mountaincar", "medium", 2).save(tmp_path / name)  # a folder of the same name
    z = np.array([[0.3, -0.7]], np.float32)
    bundled = latent_envs.load_decoder(name).decode(z)
    monkeypatch.chdir(tmp_path)
    np.testing.assert_array_equal(latent_envs.load_decoder(name).decode(z), bundled)
    assert not np.array_equal(latent_envs.load_decoder(f"./{name}").decode(z), bundled)
    clone = pickle.loads(pickle.dumps(gym.make(LATENT_MOUNTAIN_CAR)))  # reloaded by name here
    np.testing.assert_array_equal(clone.unwrapped.decoder.decode(z), bundled)
    from latent_envs.distributed import _absolute

    assert _absolute(name) == name and _absolute(f"./{name}") == str(tmp_path / name)  # what a grid's workers get


def test_a_task_spec_that_is_not_the_catalogues_does_not_pickle():
    import dataclasses

    spec = latent_envs.find_task("HopperJump-v0")
    assert pickle.loads(pickle.dumps(spec)) is spec and copy.deepcopy(spec) is spec
    assert pickle.loads(pickle.dumps(latent_envs.load_family("hopper"))) is latent_envs.load_family("hopper")
    with pytest.raises(TypeError, match="cannot pickle TaskSpec 'HopperJump-v0'.*not the catalogue's"):
        pickle.dumps(dataclasses.replace(spec, description="another"))


# -- async vector envs --------------------------------------------------------------------------
ASYNC_SCRIPT = textwrap.dedent("""
    import sys
    import gymnasium as gym
    import numpy as np
    import latent_envs

    env = gym.make("latent_envs/LatentMountainCarStandard-v0")  # torch runs in the parent first
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    for env_id in sys.argv[1:]:
        envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="async", vector_kwargs={"context": "fork"})
        envs.reset(seed=0)
        envs.step(envs.action_space.sample())
        envs.close()
    print("done")
""")


def test_async_vector_envs_do_not_hang_when_the_parent_ran_torch():
    """Forked workers inherit torch's OpenMP pool, whose threads they do not have."""
    ids = [LATENT_MOUNTAIN_CAR, "latent_envs/LatentReacherSpeed-v0", "latent_envs/HopperJump-v0"]
    proc = subprocess.Popen([sys.executable, "-c", ASYNC_SCRIPT, *ids], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the script and its workers
        proc.communicate()
        pytest.fail("gym.make_vec(..., vectorization_mode='async') hung on its first step")
    assert proc.returncode == 0 and out.strip() == "done", err


def test_a_forked_process_runs_torch_on_one_thread():
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.write(write, str(torch.get_num_threads()).encode())
        os._exit(0)
    os.waitpid(pid, 0)
    assert os.read(read, 16) == b"1"


# -- rendering ----------------------------------------------------------------------------------
def replay_final_frame(env: gym.Env, decoder, code: np.ndarray, seed: int) -> np.ndarray:
    """The last frame of the decoded policy's episode from ``seed`` in a rendering task env."""
    net = decoder.family.to_module(decoder.decode(code))
    obs, _ = env.reset(seed=seed)
    done = False
    while not done:
        with torch.no_grad():
            obs, _, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).numpy())
        done = terminated or truncated
    return env.render()


def test_the_task_env_renders_only_when_rendering_is_asked_for(pygame_renders):
    assert gym.make(LATENT_MOUNTAIN_CAR).unwrapped.env.render_mode is None
    assert gym.make(LATENT_MOUNTAIN_CAR, render_mode="rgb_array_list").unwrapped.env.render_mode == "rgb_array"
    env = gym.make(LATENT_MOUNTAIN_CAR)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_rgb_array_draws_only_when_asked_as_sb3s_make_vec_env_asks_for_it(monkeypatch, no_warnings):
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(LATENT_MOUNTAIN_CAR, n_envs=1).envs[0].unwrapped  # SB3 makes it with render_mode="rgb_array"
    assert env.render_mode == "rgb_array"
    drawn = []
    monkeypatch.setattr(env.env, "render", lambda: drawn.append(1))
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert drawn == []


def test_rgb_array_shows_the_start_then_the_last_episodes_final_frame(pygame_renders):
    env = gym.make(LATENT_MOUNTAIN_CAR, render_mode="rgb_array")
    plain = gym.make(MOUNTAIN_CAR, render_mode="rgb_array")
    env.reset(seed=3)
    plain.reset(seed=3)
    start = env.render()
    assert start.dtype == np.uint8 and start.ndim == 3 and np.array_equal(start, plain.render())
    info = env.step(QUICK_CARS[0])[4]
    final = replay_final_frame(plain, env.unwrapped.decoder, info["latent_code"], info["episode_seed"])
    assert np.array_equal(env.render(), final) and np.array_equal(env.render(), final)


def test_rgb_array_list_returns_every_frame_once_and_changes_nothing_else(pygame_renders):
    kwargs = {"episodes": 2}
    listed, silent = short_latent(LATENT_MOUNTAIN_CAR, render_mode="rgb_array_list", **kwargs), short_latent(
        LATENT_MOUNTAIN_CAR, **kwargs)
    last = short_latent(LATENT_MOUNTAIN_CAR, render_mode="rgb_array", **kwargs)
    plain = gym.make(MOUNTAIN_CAR, render_mode="rgb_array")
    action = np.array([0.9, 0.2], dtype=np.float32)
    for e in (listed, silent, last):
        e.reset(seed=3)
    assert len(listed.render()) == 1 and listed.render() == []
    step = listed.step(action)
    assert data_equivalence(step, silent.step(action))
    last.step(action)
    frames = listed.render()
    # episode 0 from the start frame shown at reset, episode 1 from its own
    assert len(frames) == step[4]["episode_lengths"].sum() + 1 and np.array_equal(frames[-1], last.render())
    listed.reset()  # unseeded: the start of the episode the next step draws
    start = listed.render()
    seed = listed.step(action)[4]["episode_seed"]
    plain.reset(seed=seed)
    assert len(start) == 1 and np.array_equal(start[0], plain.render())


@pytest.mark.parametrize("latent_id", [LATENT_MOUNTAIN_CAR, "latent_envs/LatentReacherSpeed-v0"])
def test_two_envs_of_an_id_render_alike(latent_id, request):
    """Gymnasium's check compares single frames (it cannot compare lists of them)."""
    request.getfixturevalue("pygame_renders" if "MountainCar" in latent_id else "mujoco_renders")
    check_environments_match(short_latent(latent_id, render_mode="rgb_array"),
                             short_latent(latent_id, render_mode="rgb_array"), num_steps=2)


@pytest.mark.parametrize("mode", ["rgb_array", "rgb_array_list"])
def test_the_vector_form_renders_every_sub_env_as_sync_vector_env(mode, pygame_renders):
    envs = gym.make_vec(LATENT_MOUNTAIN_CAR, num_envs=2, render_mode=mode)
    sync = gym.make_vec(LATENT_MOUNTAIN_CAR, num_envs=2, vectorization_mode="sync", render_mode=mode)
    fast = gym.make_vec(LATENT_MOUNTAIN_CAR, num_envs=2)
    actions = QUICK_CARS
    for e in (envs, sync, fast):
        e.reset(seed=8)
    assert data_equivalence(envs.render(), sync.render())
    rewards = envs.step(actions)[1]
    np.testing.assert_allclose(rewards, sync.step(actions)[1], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rewards, fast.step(actions)[1])
    rendered = envs.render()
    assert len(rendered) == 2 and data_equivalence(rendered, sync.render())
    envs.close()


def test_the_vector_form_replays_for_rgb_array_only_when_rendering(monkeypatch, pygame_renders):
    envs = gym.make_vec(LATENT_MOUNTAIN_CAR, num_envs=2, render_mode="rgb_array")
    envs.reset(seed=8)
    played, play = [], LatentActionEnv._play
    monkeypatch.setattr(LatentActionEnv, "_play", lambda env, code, seed: played.append(seed) or play(env, code, seed))
    envs.step(QUICK_CARS)
    assert played == []
    envs.render()
    envs.render()
    assert played == [8, 9]


def test_unsupported_render_modes_are_refused_clearly():
    with pytest.raises(ValueError, match="render_mode must be None or one of rgb_array, rgb_array_list"):
        LatentActionEnv(MOUNTAIN_CAR, "mountaincar-medium-2d", render_mode="human")
    with pytest.raises(ValueError, match="task env must be made with render_mode='rgb_array'"):
        LatentActionEnv(gym.make(MOUNTAIN_CAR), "mountaincar-medium-2d", render_mode="rgb_array")
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        gym.make_vec(LATENT_MOUNTAIN_CAR, num_envs=2, render_mode="human")
    env = LatentActionEnv(MOUNTAIN_CAR, "mountaincar-medium-2d", render_mode="rgb_array")
    with pytest.raises(gym.error.ResetNeeded):
        env.render()


def test_a_mujoco_latent_env_renders(mujoco_renders):
    env = short_latent("latent_envs/LatentReacherSpeed-v0", steps=5, render_mode="rgb_array_list")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frames = env.render()
    assert len(frames) == 1 + 5  # the start and every step: Reacher runs to its time limit
    assert all(f.dtype == np.uint8 and f.shape[2] == 3 for f in frames)


def test_the_frames_of_a_codes_episode_make_a_video_of_every_step(tmp_path, pygame_renders):
    iio = pytest.importorskip("imageio.v3", reason="the render extra's imageio writes the video")
    pytest.importorskip("imageio_ffmpeg", reason="an .mp4 needs imageio-ffmpeg")
    env = short_latent(LATENT_MOUNTAIN_CAR, render_mode="rgb_array_list")
    env.reset(seed=0)
    length = env.step(env.action_space.sample())[4]["episode_lengths"][0]
    frames = env.render()
    iio.imwrite(tmp_path / "code.mp4", frames, fps=env.metadata["render_fps"])
    env.close()
    assert len(frames) == length + 1  # the start and every step
    assert sum(1 for _ in iio.imiter(tmp_path / "code.mp4", plugin="FFMPEG")) == length + 1
