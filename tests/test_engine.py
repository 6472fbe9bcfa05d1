import os

import numpy as np
import pytest
import torch

import latent_envs


def test_same_seed_same_result_other_seed_other_starts(medium_policies):
    p = medium_policies["hopper"]
    a = latent_envs.evaluate("HopperForward-v0", p, episodes=2, seed=5)
    b = latent_envs.evaluate("HopperForward-v0", p, episodes=2, seed=5)
    c = latent_envs.evaluate("HopperForward-v0", p, episodes=2, seed=6)
    np.testing.assert_array_equal(a.returns["HopperForward-v0"], b.returns["HopperForward-v0"])
    np.testing.assert_array_equal(a.lengths["HopperForward-v0"], b.lengths["HopperForward-v0"])
    assert not np.array_equal(a.lengths["HopperForward-v0"], c.lengths["HopperForward-v0"])


def test_episode_j_of_policy_i_uses_seed_plus_i_times_episodes_plus_j(medium_policies):
    p = medium_policies["mountaincar"]
    grid = latent_envs.evaluate("MountainCarStandard-v0", p[:3], episodes=4, seed=100)
    for i in range(3):
        for j in range(4):
            one = latent_envs.evaluate("MountainCarStandard-v0", p[i : i + 1], seed=100 + i * 4 + j)
            assert one.returns["MountainCarStandard-v0"][0, 0] == grid.returns["MountainCarStandard-v0"][i, j]


@pytest.mark.parametrize("family", latent_envs.FAMILY_NAMES)
def test_results_do_not_depend_on_batching_or_task_grouping(family):
    policies = latent_envs.policy_family(family, "medium").init(3, range(12))
    tasks = latent_envs.list_tasks(family)
    together = latent_envs.evaluate(tasks, policies, seed=2)
    for task in tasks:
        tid = latent_envs.find_task(task).id
        alone = latent_envs.evaluate(task, policies, seed=2, chunk_size=5)
        np.testing.assert_array_equal(alone.returns[tid], together.returns[tid])
        np.testing.assert_array_equal(alone.lengths[tid], together.lengths[tid])


def test_torch_numpy_and_memmap_inputs_agree(tmp_path, medium_policies):
    p = medium_policies["reacher"]
    mm = np.lib.format.open_memmap(tmp_path / "p.npy", mode="w+", dtype=np.float32, shape=p.shape)
    mm[:] = p
    results = [latent_envs.evaluate("ReacherSpeed-v0", x).returns["ReacherSpeed-v0"]
               for x in (p, torch.from_numpy(p), mm)]
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], results[2])


def test_random_policies_spread_over_mountain_car_tasks():
    fam = latent_envs.policy_family("mountaincar", "medium")
    result = latent_envs.evaluate(latent_envs.list_tasks("mountaincar"), fam.init(0, range(300)))
    standard = result.returns["MountainCarStandard-v0"][:, 0]
    assert standard.max() > 90 and standard.min() < -90  # some reach the goal, some saturate
    assert (result.lengths["MountainCarStandard-v0"] <= 999).all()
    assert "MountainCarHeight-v0" in result.summary()


@pytest.mark.parametrize("task_id", ["MountainCarStandard-v0", "ReacherSpeed-v0"])
def test_max_steps_ends_each_episode_as_a_shorter_time_limit_would(task_id, medium_policies, replay):
    import gymnasium as gym

    spec = latent_envs.find_task(task_id)
    policy = latent_envs.policy_family(spec.family, "medium")
    p = medium_policies[spec.family][:3]
    cut = latent_envs.evaluate(task_id, p, episodes=2, seed=11, max_steps=17)
    env = gym.make(spec.env_id, max_episode_steps=17)
    for i in range(3):
        for j in range(2):
            total, steps = replay(env, policy, p[i], 11 + 2 * i + j)
            assert cut.lengths[task_id][i, j] == steps <= 17
            assert cut.returns[task_id][i, j] == pytest.approx(total, abs=1e-9)
    whole = latent_envs.evaluate(task_id, p, episodes=2, seed=11)
    longer = latent_envs.evaluate(task_id, p, episodes=2, seed=11, max_steps=10**6)  # the horizon bounds it
    np.testing.assert_array_equal(longer.returns[task_id], whole.returns[task_id])
    with pytest.raises(ValueError, match="max_steps must be a positive integer, got 0"):
        latent_envs.evaluate(task_id, p, max_steps=0)


def test_bad_inputs_fail_before_simulating(medium_policies):
    p = medium_policies["mountaincar"]
    with pytest.raises(ValueError, match="unknown task"):
        latent_envs.evaluate("MountainCarFast-v0", p)
    with pytest.raises(ValueError, match="one family only"):
        latent_envs.evaluate(["MountainCarStandard-v0", "HopperJump-v0"], p)
    with pytest.raises(ValueError, match="1184 parameters; mountaincar policy sizes have small=17, medium=1185"):
        latent_envs.evaluate("MountainCarStandard-v0", p[:, :-1])
    with pytest.raises(ValueError, match=r"\(N, P\) array"):
        latent_envs.evaluate("MountainCarStandard-v0", p[0])
    bad = p.copy()
    bad[1, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        latent_envs.evaluate("MountainCarStandard-v0", bad)
    with pytest.raises(ValueError, match="is for hopper"):
        latent_envs.evaluate("MountainCarStandard-v0", p, policy=latent_envs.policy_family("hopper"))
    with pytest.raises(ValueError, match="shape \\(N, 17\\)"):
        latent_envs.evaluate("MountainCarStandard-v0", p, policy="small")
    with pytest.raises(ValueError, match="episodes must be a positive integer"):
        latent_envs.evaluate("MountainCarStandard-v0", p, episodes=0)
    with pytest.raises(ValueError, match="N = 0"):
        latent_envs.evaluate("MountainCarStandard-v0", p[:0])


def test_non_integer_episode_counts_and_seeds_are_rejected(medium_policies):
    p = medium_policies["mountaincar"]
    with pytest.raises(ValueError, match="episodes must be a positive integer, got 2.0"):
        latent_envs.evaluate("MountainCarStandard-v0", p, episodes=2.0)
    with pytest.raises(ValueError, match="seed must be a non-negative integer or 6 of them .*, got 1.5"):
        latent_envs.evaluate("MountainCarStandard-v0", p, seed=1.5)
    for name in ("chunk_size", "threads"):
        for bad in (-3, 0, 1.0):
            with pytest.raises(ValueError, match=f"{name} must be a positive integer, got {bad}"):
                latent_envs.evaluate("MountainCarStandard-v0", p, **{name: bad})


def test_seeds_out_of_the_int64_range_are_refused_and_unsigned_seeds_are_exact(medium_policies):
    p = medium_policies["mountaincar"][:3]
    with pytest.raises(ValueError, match="too large: its episode seeds would run to 9223372036854775808"):
        latent_envs.evaluate("MountainCarStandard-v0", p, seed=2**63 - 2)
    with pytest.raises(ValueError, match="too large"):
        latent_envs.evaluate("MountainCarStandard-v0", p, seed=np.array([0, 1, 2**64 - 1], dtype=np.uint64))
    big = 2**62 + 1  # not representable in float64: a uint64 seed must not pass through floats
    unsigned = latent_envs.evaluate("MountainCarStandard-v0", p, episodes=2,
                                    seed=np.array([big, 5, 9], dtype=np.uint64))
    signed = latent_envs.evaluate("MountainCarStandard-v0", p, episodes=2, seed=np.array([big, 5, 9]))
    np.testing.assert_array_equal(unsigned.returns["MountainCarStandard-v0"], signed.returns["MountainCarStandard-v0"])
    assert unsigned.seed.dtype == np.int64 and unsigned.seed[0] == big


@pytest.mark.parametrize("family", ["mountaincar", "hopper"])
def test_overflowing_policies_raise_naming_their_rows(family):
    fam = latent_envs.policy_family(family, "medium")
    policies = fam.init(0, range(5))
    policies[[1, 3]] *= 1e30  # finite, but the forward overflows float32
    task = next(iter(latent_envs.load_family(family).tasks))
    with pytest.raises(ValueError, match=r"policy rows \[1, 3\] produce non-finite"):
        latent_envs.evaluate(task, policies)


def test_results_answer_to_short_and_namespaced_ids(medium_policies):
    result = latent_envs.evaluate("latent_envs/ReacherRadial-v0", medium_policies["reacher"][:2])
    assert result.tasks == ("ReacherRadial-v0",)
    assert result.returns["latent_envs/ReacherRadial-v0"] is result.returns["ReacherRadial-v0"]
    assert result.lengths["latent_envs:latent_envs/ReacherRadial-v0"].shape == (2, 1)
    with pytest.raises(KeyError):
        result.returns["latent_envs/ReacherSpeed-v0"]


def test_per_policy_seeds_start_episode_j_of_policy_i_at_seed_i_plus_j(medium_policies):
    policies = medium_policies["mountaincar"][:3]
    shared = latent_envs.evaluate("MountainCarStandard-v0", policies, episodes=2, seed=10)
    per_policy = latent_envs.evaluate("MountainCarStandard-v0", policies, episodes=2, seed=[10, 12, 14])
    np.testing.assert_array_equal(
        per_policy.returns["MountainCarStandard-v0"], shared.returns["MountainCarStandard-v0"]
    )
    alone = latent_envs.evaluate("MountainCarStandard-v0", policies[2:], episodes=2, seed=14)
    np.testing.assert_array_equal(
        alone.returns["MountainCarStandard-v0"][0], per_policy.returns["MountainCarStandard-v0"][2]
    )
    for bad in ([1, 2], [1, -2, 3], [1.5, 2, 3]):
        with pytest.raises(ValueError, match="one per policy"):
            latent_envs.evaluate("MountainCarStandard-v0", policies, seed=bad)


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the peak memory from Linux's /proc")
def test_policies_from_a_memmap_stream_through_a_bounded_memory(tmp_path):
    """Peak memory of evaluating 600 Large Hopper policies (302 MB) from a memmap, in chunks of 64
    (32 MB of weights): the weights of a chunk and a block being read, not the file."""
    import subprocess
    import sys

    fam = latent_envs.policy_family("hopper", "large")
    path = tmp_path / "large.npy"
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(600, fam.num_params))
    for start in range(0, 600, 100):
        out[start : start + 100] = fam.init(0, range(start, start + 100))
    out.flush()
    del out
    # VmHWM: this process's peak resident memory (ru_maxrss would count the parent's from before exec)
    script = f"""
import re, numpy as np, latent_envs
peak = lambda: int(re.search(r"VmHWM:\\s+(\\d+)", open("/proc/self/status").read()).group(1)) / 1024
policies = np.load({str(path)!r}, mmap_mode="r")
before = peak()
latent_envs.evaluate("HopperForward-v0", policies, chunk_size=64)
print(peak() - before)
"""
    grown = float(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                                 env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout.split()[-1])
    assert grown < 150, f"peak memory grew by {grown:.0f} MiB while evaluating a 302 MB memmap"


def test_device_auto_falls_back_to_the_cpu_and_cuda_without_a_gpu_is_a_clear_error(medium_policies, capsys):
    from latent_envs.cli import main
    from latent_envs.device import resolve_device

    p = medium_policies["mountaincar"][:4]
    on_cpu = latent_envs.evaluate("MountainCarStandard-v0", p)
    for device in ("cpu", torch.device("cpu"), "auto" if not torch.cuda.is_available() else "cpu"):
        again = latent_envs.evaluate("MountainCarStandard-v0", p, device=device)
        np.testing.assert_array_equal(again.returns["MountainCarStandard-v0"], on_cpu.returns["MountainCarStandard-v0"])
    for bad in ("tpu", "gpu", ""):
        with pytest.raises(ValueError, match="device must be 'cpu', 'cuda', 'cuda:N' or 'auto'"):
            resolve_device(bad)
    if not torch.cuda.is_available():
        assert resolve_device("auto") == torch.device("cpu")
        with pytest.raises(ValueError, match="device 'cuda': torch sees no CUDA GPU"):
            latent_envs.evaluate("MountainCarStandard-v0", p, device="cuda")
        assert main(["random", "--n", "2", "--device", "cuda", "--quiet"]) == 2
        assert "torch sees no CUDA GPU" in capsys.readouterr().err
