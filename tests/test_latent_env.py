import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import latent_envs
from latent_envs import LatentActionEnv, LatentVectorEnv, load_decoder


def test_every_task_has_a_latent_twin_with_its_familys_bundled_decoder():
    ids = latent_envs.list_tasks(latent=True)
    assert len(ids) == 45 and "latent_envs/LatentHopperJump-v0" in ids
    for latent_id, task_id in zip(ids, latent_envs.list_tasks(), strict=False):
        spec = gym.spec(latent_id)
        assert spec.kwargs["env"] == task_id
        assert spec.kwargs["decoder"] in latent_envs.list_pretrained()
        assert spec.vector_entry_point is not None


def test_step_types_and_info():
    env = gym.make("latent_envs/LatentMountainCarStandard-v0", episodes=2)
    obs, info = env.reset(seed=4)
    assert obs.dtype == np.float32 and obs.tolist() == [0.0] and info == {}
    obs2, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert type(reward) is float and terminated is True and truncated is False
    assert obs2 is not obs and np.shares_memory(obs2, obs) is False
    assert info["episode_returns"].shape == (2,) and info["episode_lengths"].shape == (2,)
    assert reward == pytest.approx(info["episode_returns"].mean())
    assert info["episode_seed"] == 4 and info["clipped"] is False
    # Standard, Speed and Height end at the right goal: the same trajectories score them all
    assert set(info["task_returns"]) == {"MountainCarStandard-v0", "MountainCarSpeed-v0", "MountainCarHeight-v0"}
    assert info["task_returns"]["MountainCarStandard-v0"] == pytest.approx(reward, abs=1e-9)


def test_seeding_makes_steps_repeatable():
    env = gym.make("latent_envs/LatentMountainCarStandard-v0")
    action = np.array([0.2, -0.4], dtype=np.float32)

    def run(seed):
        env.reset(seed=seed)
        first = env.step(action)[1]
        env.reset()
        return first, env.step(action)[1]

    assert run(3) == run(3)
    assert run(3)[0] != run(5)[0]  # another start position
    assert run(3)[0] != run(3)[1]  # the next episode draws a fresh seed


def test_normalized_actions_map_onto_the_latent_box_and_clip():
    env = LatentActionEnv("latent_envs/MountainCarStandard-v0", "mountaincar-medium-2d")
    low, high = env.decoder.latent_box()
    env.reset(seed=0)
    info = env.step(np.array([-1.0, 1.0], dtype=np.float32))[4]
    np.testing.assert_allclose(info["latent_code"], [low[0], high[1]], rtol=1e-6)
    assert env.step(np.array([3.0, 0.0], dtype=np.float32))[4]["clipped"] is True


def test_raw_mode_acts_in_the_latent_box_and_clips_outside():
    env = LatentActionEnv("latent_envs/MountainCarStandard-v0", "mountaincar-medium-2d", normalize_action=False)
    low, high = env.decoder.latent_box()
    np.testing.assert_allclose(env.action_space.low, low, rtol=1e-6)
    env.reset(seed=0)
    inside = env.step(((low + high) / 2).astype(np.float32))[4]
    assert inside["clipped"] is False
    outside = env.step((high + 5).astype(np.float32))[4]
    assert outside["clipped"] is True
    np.testing.assert_allclose(outside["latent_code"], high, rtol=1e-6)


def test_bad_actions_raise_clear_errors():
    env = LatentActionEnv("latent_envs/MountainCarStandard-v0", "mountaincar-medium-2d")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))


def test_a_decoder_of_another_family_is_refused_naming_both(random_decoder):
    with pytest.raises(ValueError, match=r"reacher.*MountainCarStandard"):
        LatentActionEnv("latent_envs/MountainCarStandard-v0", random_decoder("reacher"))
    with pytest.raises(ValueError, match=r"reacher.*HopperJump"):
        LatentVectorEnv("latent_envs/HopperJump-v0", random_decoder("reacher"))
    with pytest.raises(ValueError, match="unknown decoder 'bogus'"):
        gym.make("latent_envs/LatentHopperJump-v0", decoder="bogus")


def test_gym_make_accepts_a_decoder_path_and_a_decoder(tmp_path, random_decoder):
    decoder = random_decoder("mountaincar", "small", 3)
    decoder.save(tmp_path / "dec")
    for given in (str(tmp_path / "dec"), tmp_path / "dec" / "decoder.json", decoder):
        env = gym.make("latent_envs/LatentMountainCarHeight-v0", decoder=given)
        assert env.action_space.shape == (3,)
        assert env.unwrapped.decoder.family.size == "small"


@pytest.mark.parametrize("task, episodes", [("MountainCarStandard-v0", 2), ("ReacherClockwise-v0", 1),
                                            ("HalfCheetahFrontflip-v0", 1), ("HopperJump-v0", 2)])
def test_vector_env_equals_separate_single_envs(task, episodes, random_decoder):
    """The batched vector env and Gymnasium's SyncVectorEnv of single envs (same-step autoreset)
    give the same rewards and infos, step after step."""
    latent_id, n = f"latent_envs/Latent{task}", 3
    kwargs = {"episodes": episodes}
    if not task.startswith("MountainCar"):  # the bundled decoder for Mountain Car, a random one elsewhere
        kwargs["decoder"] = random_decoder(latent_envs.find_task(task).family)
    fast = gym.make_vec(latent_id, num_envs=n, **kwargs)
    assert isinstance(fast.unwrapped, LatentVectorEnv)
    assert fast.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    slow = SyncVectorEnv([lambda: gym.make(latent_id, **kwargs) for _ in range(n)],
                         autoreset_mode=AutoresetMode.SAME_STEP)
    rng = np.random.default_rng(0)
    obs_fast, _ = fast.reset(seed=9)
    obs_slow, _ = slow.reset(seed=9)
    np.testing.assert_array_equal(obs_fast, obs_slow)
    for _ in range(2):
        actions = rng.uniform(-1, 1, size=fast.action_space.shape).astype(np.float32)
        f, s = fast.step(actions), slow.step(actions)
        np.testing.assert_allclose(f[1], s[1], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(f[2], s[2])
        fi, si = f[4]["final_info"], s[4]["final_info"]
        np.testing.assert_array_equal(fi["episode_seed"], si["episode_seed"])
        np.testing.assert_array_equal(fi["episode_lengths"], si["episode_lengths"])
        assert set(fi["task_returns"]) == set(si["task_returns"])
        for key in fi["task_returns"]:
            np.testing.assert_allclose(fi["task_returns"][key], si["task_returns"][key], rtol=0, atol=1e-9)


def test_vector_env_checks_its_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        LatentVectorEnv("latent_envs/MountainCarStandard-v0", "mountaincar-medium-2d", num_envs=0)
    envs = LatentVectorEnv("latent_envs/MountainCarStandard-v0", "mountaincar-medium-2d", num_envs=2)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        envs.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="2 seeds"):
        envs.reset(seed=[1, 2, 3])


def test_decoding_does_not_depend_on_the_batch():
    decoder = load_decoder("mountaincar-medium-2d")
    codes = np.random.default_rng(1).uniform(-2, 2, size=(257, 2))
    batch = decoder.decode(codes)
    for i in (0, 100, 256):
        np.testing.assert_array_equal(decoder.decode(codes[i]), batch[i])
    np.testing.assert_array_equal(decoder.decode(codes[5:9]), batch[5:9])


def test_load_decoder_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="unknown decoder 'nope'.*mountaincar-medium-2d"):
        load_decoder("nope")
    with pytest.raises(FileNotFoundError):
        load_decoder(tmp_path / "missing")
    with pytest.raises(TypeError, match="a bundled name, a path or a Decoder, not NoneType.*mountaincar-medium-2d"):
        load_decoder(None)


def test_every_bundled_decoder_loads_with_its_measured_recovery():
    names = latent_envs.list_pretrained()
    assert names
    for name in names:
        decoder = load_decoder(name)
        family, size, k = name.rsplit("-", 2)
        assert (decoder.card["family"], decoder.card["size"], f"{decoder.latent_dim}d") == (family, size, k)
        recovery = decoder.card["recovery"]["tasks"]
        assert set(recovery) == set(latent_envs.load_family(family).tasks)


def test_float16_storage_halves_the_file_and_decodes_close(tmp_path):
    decoder = load_decoder("mountaincar-medium-2d")
    decoder.save(tmp_path / "f32")
    decoder.save(tmp_path / "f16", dtype=__import__("torch").float16)
    sizes = [(tmp_path / d / "decoder.safetensors").stat().st_size for d in ("f32", "f16")]
    assert sizes[1] < 0.6 * sizes[0]
    half = load_decoder(tmp_path / "f16")
    assert half.card["storage"] == "float16"
    z = np.zeros((1, 2))
    np.testing.assert_allclose(half.decode(z), decoder.decode(z), rtol=2e-2, atol=2e-2)


def test_the_module_docstring_example_runs():
    import doctest

    import latent_envs.latent.latent_env as module

    failures, tried = doctest.testmod(module)
    assert tried > 0 and failures == 0


def test_vector_env_clips_and_reports_per_env():
    envs = LatentVectorEnv("latent_envs/MountainCarStandard-v0", "mountaincar-medium-2d", num_envs=2)
    envs.reset(seed=0)
    info = envs.step(np.array([[0.0, 0.0], [1.5, 0.0]], dtype=np.float32))[4]["final_info"]
    assert info["clipped"].tolist() == [False, True]
    np.testing.assert_allclose(info["latent_code"][1], envs.latent_code(np.array([1.0, 0.0])), rtol=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        envs.step(np.array([[0.0, np.inf], [0.0, 0.0]]))


@pytest.mark.parametrize("task_id", ["latent_envs/MountainCarSpeed-v0", "latent_envs/HopperJump-v0",
                                     "latent_envs/PointMazeFar-v0"])
def test_the_batched_engine_and_a_loop_over_a_given_env_score_a_code_alike(task_id):
    """An id is scored by the engine (the vector form's path), a given env by a loop over it."""
    decoder = gym.spec(latent_envs.find_task(task_id).latent_env_id).kwargs["decoder"]
    batched = LatentActionEnv(task_id, decoder, episodes=2)
    looped = LatentActionEnv(gym.make(task_id), decoder, episodes=2)
    assert batched._batched and not looped._batched
    action = np.linspace(-0.6, 0.6, batched.action_space.shape[0], dtype=np.float32)
    for seed in (5, 6):
        batched.reset(seed=seed)
        looped.reset(seed=seed)
        (_, r1, _, _, i1), (_, r2, _, _, i2) = batched.step(action), looped.step(action)
        assert r1 == r2 and i1["task_returns"] == i2["task_returns"]
        np.testing.assert_array_equal(i1["episode_lengths"], i2["episode_lengths"])



@pytest.mark.parametrize("task_id, cut", [("latent_envs/MountainCarSpeed-v0", 40),
                                          ("latent_envs/HopperStandstill-v0", 5)])
def test_max_steps_cuts_a_steps_episodes_alike_in_every_form(task_id, cut):
    """The engine (an id), a loop over a given env, ``gym.make`` and the vector form cut each
    episode at ``max_steps``: the same returns, the lengths those of the whole episodes capped."""
    latent_id = latent_envs.find_task(task_id).latent_env_id
    decoder = gym.spec(latent_id).kwargs["decoder"]
    forms = [LatentActionEnv(task_id, decoder, episodes=3),
             LatentActionEnv(task_id, decoder, episodes=3, max_steps=cut),
             LatentActionEnv(gym.make(task_id), decoder, episodes=3, max_steps=cut),
             gym.make(latent_id, episodes=3, max_steps=cut)]
    vector = gym.make_vec(latent_id, num_envs=2, episodes=3, max_steps=cut)
    assert [env.unwrapped.max_steps for env in (*forms, vector)] == [None, cut, cut, cut, cut]
    action = np.linspace(-0.5, 0.5, forms[0].action_space.shape[0], dtype=np.float32)
    infos, rewards = [], []
    for env in forms:
        env.reset(seed=4)
        _, reward, _, _, info = env.step(action)
        infos.append(info)
        rewards.append(reward)
    vector.reset(seed=4)
    _, batch, _, _, vinfo = vector.step(np.stack([action, -action]))
    whole = infos[0]["episode_lengths"]
    assert whole.max() > cut and rewards[1] != rewards[0]
    for info in (*infos[1:], {k: vinfo["final_info"][k][0] for k in ("episode_lengths", "episode_returns")}):
        np.testing.assert_array_equal(info["episode_lengths"], np.minimum(whole, cut))
        np.testing.assert_allclose(info["episode_returns"], infos[1]["episode_returns"], rtol=0, atol=1e-9)
    np.testing.assert_allclose([*rewards[2:], batch[0]], rewards[1], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="max_steps must be a positive integer, got 0"):
        LatentActionEnv(task_id, decoder, max_steps=0)
