"""Devices: on the CPU, ``device=`` changes no bit and ``"auto"`` falls back to it without a GPU;
a CUDA device torch cannot use is a clear error before any work, in the API and on the command
line. With a CUDA GPU, its results are compared with the CPU's within the tolerances stated in
each test (float32 sums round differently there, so rollouts may part after many steps).
"""

import gymnasium as gym
import numpy as np
import pytest
import torch

import latent_envs
from latent_envs.cli import main
from latent_envs.device import resolve_device
from latent_envs.latent.decoder import CARD, load_decoder
from latent_envs.optim.optimize import optimize
from latent_envs.pretraining.autoencoder import TrainConfig, load_checkpoint, train_autoencoder
from latent_envs.pretraining.dataset import PolicyDataset, generate_dataset
from latent_envs.pretraining.latent_space import evaluate_latent, latent_grid
from latent_envs.pretraining.pretrain import CHECKPOINT, pretrain
from latent_envs.pretraining.probes import action_signatures, probe_states

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="needs a CUDA GPU")
#: spellings of the CPU; without a GPU, "auto" is one of them
ON_CPU = ["cpu", torch.device("cpu"), *([] if CUDA else ["auto"])]
RECIPE = {"family": "mountaincar", "size": "small", "n": 60, "latent_dim": 2, "seed": 0}
QUICK = {"generations": 2, "seed": 3, "final_episodes": 2, "curve_episodes": 1}
NO_CUDA = "device 'cuda': torch sees no CUDA GPU"


def train(out, epochs=2, **kwargs):
    return pretrain(**RECIPE, out=out, config=TrainConfig(epochs=epochs), progress=False, **kwargs)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished 2-epoch run folder, trained with the default device, and its decoder."""
    out = tmp_path_factory.mktemp("default")
    return out, train(out)


@pytest.fixture(scope="module")
def default_evaluation(run):
    out, decoder = run
    return evaluate_latent(decoder, PolicyDataset.load(out / "dataset.npz"), progress=False)


@pytest.fixture(scope="module")
def default_search(tmp_path_factory):
    return optimize(**QUICK, out=tmp_path_factory.mktemp("search"))


def assert_same_tensors(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


# -- on the CPU: the same bits --------------------------------------------------------------------
@pytest.mark.parametrize("device", ON_CPU, ids=str)
def test_pretrain_on_the_cpu_is_the_default_bit_for_bit(run, tmp_path, device):
    out, default = run
    decoder = train(tmp_path, device=device)
    ours, theirs = PolicyDataset.load(tmp_path / "dataset.npz"), PolicyDataset.load(out / "dataset.npz")
    np.testing.assert_array_equal(ours.indices, theirs.indices)
    np.testing.assert_array_equal(ours.novelty, theirs.novelty)
    for folder in (".", "best"):
        assert (tmp_path / folder / "decoder.safetensors").read_bytes() == (out / folder / "decoder.safetensors")\
            .read_bytes()
    tensors, meta = load_checkpoint(tmp_path / CHECKPOINT)
    expected, expected_meta = load_checkpoint(out / CHECKPOINT)
    assert_same_tensors(tensors, expected)
    assert meta == expected_meta and decoder.card["history"] == default.card["history"]


@pytest.mark.parametrize("device", ON_CPU, ids=str)
def test_evaluate_latent_on_the_cpu_is_the_default_bit_for_bit(run, default_evaluation, device):
    out, decoder = run
    result = evaluate_latent(decoder, PolicyDataset.load(out / "dataset.npz"), progress=False, device=device)
    for task in result.tasks:
        np.testing.assert_array_equal(result.latent_returns[task], default_evaluation.latent_returns[task])
        np.testing.assert_array_equal(result.dataset_returns[task], default_evaluation.dataset_returns[task])
    np.testing.assert_array_equal(decoder.decode(result.codes, device), decoder.decode(result.codes))


@pytest.mark.parametrize("device", ON_CPU, ids=str)
def test_optimize_on_the_cpu_is_the_default_bit_for_bit(default_search, tmp_path, device):
    result = optimize(**QUICK, out=tmp_path, device=device)
    np.testing.assert_array_equal(result.latent_code, default_search.latent_code)
    np.testing.assert_array_equal(result.final_returns, default_search.final_returns)
    assert result.curve == default_search.curve


def test_auto_is_cuda_when_torch_sees_a_gpu_else_the_cpu():
    assert resolve_device("auto") == torch.device("cuda" if CUDA else "cpu")
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=2, device="auto").unwrapped
    assert envs.device == resolve_device("auto")


# -- CUDA without a GPU: a clear error before any work --------------------------------------------
def entry_points(run, tmp_path):
    """Each entry point that takes a device, called with ``device="cuda"``, by name."""
    out, decoder = run
    dataset = PolicyDataset.load(out / "dataset.npz")
    family = latent_envs.policy_family("mountaincar", "small")
    return {
        "pretrain": lambda: train(tmp_path / "run", device="cuda"),
        "generate_dataset": lambda: generate_dataset("mountaincar", "small", n=20, progress=False, device="cuda"),
        "train_autoencoder": lambda: train_autoencoder(dataset, TrainConfig(epochs=1), device="cuda"),
        "action_signatures": lambda: action_signatures(family, family.init(0, [0]), probe_states("mountaincar"),
                                                       device="cuda"),
        "decode": lambda: decoder.decode(np.zeros(2), device="cuda"),
        "evaluate_latent": lambda: evaluate_latent(decoder, dataset, progress=False, device="cuda"),
        "LatentVectorEnv": lambda: gym.make_vec("latent_envs/LatentMountainCarStandard-v0", 2, device="cuda"),
        "optimize": lambda: optimize(**QUICK, out=tmp_path / "run", device="cuda"),
    }


@pytest.mark.skipif(CUDA, reason="a CUDA GPU is present")
@pytest.mark.parametrize("name", ["pretrain", "generate_dataset", "train_autoencoder", "action_signatures", "decode",
                                  "evaluate_latent", "LatentVectorEnv", "optimize"])
def test_cuda_without_a_gpu_is_a_value_error_of_every_entry_point(run, tmp_path, name):
    with pytest.raises(ValueError, match=NO_CUDA):
        entry_points(run, tmp_path)[name]()
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("device, message", [
    pytest.param("cuda", NO_CUDA, marks=pytest.mark.skipif(CUDA, reason="a CUDA GPU is present")),
    ("tpu", "device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got 'tpu'"),
])
def test_an_unusable_device_on_the_command_line_exits_2_before_any_work(run, tmp_path, capsys, device, message):
    out, _ = run
    card = (out / CARD).read_text()
    commands = [
        ["pretrain", "--family", "mountaincar", "--size", "small", "--n", "60", "--epochs", "1",
         "--out", str(tmp_path / "pretrain")],
        ["evaluate", str(out)],
        ["optimize", "--generations", "1", "--out", str(tmp_path / "optimize")],
        ["random", "--n", "2"],
    ]
    for argv in commands:
        assert main([*argv, "--device", device, "--quiet"]) == 2, argv
        captured = capsys.readouterr()
        assert message in captured.err and not captured.out, argv
    assert not (tmp_path / "pretrain").exists() and not (tmp_path / "optimize").exists()
    assert (out / CARD).read_text() == card and not (out / "plots").exists()


# -- on a CUDA GPU: close to the CPU ----------------------------------------------------------------
@needs_cuda
def test_action_signatures_on_cuda_are_the_cpus_within_1e_5():
    family = latent_envs.policy_family("mountaincar", "large")
    params, states = family.init(0, range(40)), probe_states("mountaincar")
    np.testing.assert_allclose(action_signatures(family, params, states, device="cuda"),
                               action_signatures(family, params, states), rtol=0, atol=1e-5)


@needs_cuda
def test_decode_on_cuda_is_float64_within_one_float32_ulp_of_the_cpu_and_batch_invariant():
    decoder = load_decoder("mountaincar-large-2d")
    codes = latent_grid(decoder)
    on_gpu = decoder.decode(codes, "cuda")
    np.testing.assert_array_max_ulp(on_gpu, decoder.decode(codes), maxulp=1)
    alone = np.stack([decoder.decode(code, "cuda") for code in codes[:16]])
    np.testing.assert_array_max_ulp(alone, on_gpu[:16], maxulp=1)


@needs_cuda
def test_pretrain_on_cuda_is_close_to_the_cpu_and_its_checkpoint_holds_cpu_tensors(run, tmp_path):
    out, default = run
    decoder = train(tmp_path, device="cuda")
    for ours, theirs in zip(decoder.card["history"], default.card["history"], strict=True):
        assert ours["train"] == pytest.approx(theirs["train"], rel=1e-3)
        assert ours["holdout"] == pytest.approx(theirs["holdout"], rel=1e-3)
    codes = latent_grid(default)
    np.testing.assert_allclose(decoder.decode(codes), default.decode(codes), rtol=1e-3, atol=1e-3)
    tensors, _ = load_checkpoint(tmp_path / CHECKPOINT)
    assert {t.device.type for t in tensors.values()} == {"cpu"}


@needs_cuda
@pytest.mark.parametrize("first, then", [("cuda", "cpu"), ("cpu", "cuda")])
def test_training_resumes_across_devices(run, tmp_path, first, then):
    out, default = run
    dataset, path = PolicyDataset.load(out / "dataset.npz"), tmp_path / CHECKPOINT
    config = TrainConfig(latent_dim=RECIPE["latent_dim"], epochs=2)
    train_autoencoder(dataset, config, checkpoint=path, progress=False, stop_after=1, device=first)
    result = train_autoencoder(dataset, config, checkpoint=path, progress=False, device=then)
    assert {p.device.type for p in result.model.parameters()} == {"cpu"}
    assert {t.device.type for t in result.best_state.values()} == {"cpu"}
    for ours, theirs in zip(result.history, default.card["history"], strict=True):
        assert ours["holdout"] == pytest.approx(theirs["holdout"], rel=1e-3)


@needs_cuda
def test_the_engine_on_cuda_plays_the_cpus_episodes():
    """At least 90% of 256 Medium policies' episodes end at the same step with returns within 0.01."""
    policies = latent_envs.policy_family("mountaincar", "medium").init(1, range(256))
    tasks = latent_envs.list_tasks("mountaincar")
    cpu = latent_envs.evaluate(tasks, policies, episodes=2, progress=False)
    gpu = latent_envs.evaluate(tasks, policies, episodes=2, progress=False, device="cuda")
    for task in cpu.tasks:
        same = (cpu.lengths[task] == gpu.lengths[task]) & np.isclose(cpu.returns[task], gpu.returns[task],
                                                                      rtol=0, atol=0.01)
        assert same.mean() >= 0.9, task


@needs_cuda
def test_evaluate_latent_on_cuda_recovers_as_the_cpu_within_0_02(run, default_evaluation):
    out, decoder = run
    result = evaluate_latent(decoder, PolicyDataset.load(out / "dataset.npz"), progress=False, device="cuda")
    ours, theirs = result.recovery(), default_evaluation.recovery()
    for task in theirs:
        assert ours[task] == pytest.approx(theirs[task], abs=0.02, nan_ok=True), task


@needs_cuda
def test_optimize_on_cuda_scores_the_first_generation_as_the_cpu(default_search, tmp_path, capsys):
    """The first generation's codes do not depend on returns: its best and mean within 0.01."""
    result = optimize(**QUICK, out=tmp_path / "api", device="cuda")
    assert len(result.curve) == len(default_search.curve)
    for key in ("best", "mean"):
        assert result.curve[0][key] == pytest.approx(default_search.curve[0][key], abs=0.01)
    assert main(["optimize", "--generations", "1", "--final-episodes", "2", "--device", "cuda", "--quiet",
                 "--out", str(tmp_path / "cli")]) == 0
