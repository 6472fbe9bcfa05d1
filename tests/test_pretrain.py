"""The unsupervised pipeline: probe states, novelty kNN, datasets, the autoencoder, decoders,
latent-space evaluation and the ``pretrain`` / ``evaluate`` commands.

Kept small (a few hundred Small or Medium Mountain Car policies, a few epochs) so that the
whole file runs in well under a minute on two cores.
"""

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from latent_envs import evaluate, policy_family
from latent_envs.cli import main
from latent_envs.envs.catalogue import _probe_states, load_family
from latent_envs.latent.decoder import BOXES, CARD, WEIGHTS, Decoder
from latent_envs.pretraining.autoencoder import (
    BehaviourAutoencoder,
    TrainConfig,
    behaviour_loss,
    behaviour_loss_backward,
    load_checkpoint,
    loss_chunk,
    train_autoencoder,
)
from latent_envs.pretraining.dataset import PolicyDataset, generate_dataset
from latent_envs.pretraining.latent_space import (
    LatentEvaluation,
    dataset_returns,
    evaluate_latent,
    latent_grid,
    plot_landscapes,
    recovery,
)
from latent_envs.pretraining.novelty import knn, novelty
from latent_envs.pretraining.pretrain import pretrain
from latent_envs.pretraining.probes import action_signatures, probe_states

TASKS_DIR = Path(__file__).resolve().parents[1] / "tasks"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def catalogue_json(family):
    return json.loads((TASKS_DIR / f"{family}.json").read_text())


def mountaincar_task_ids():
    return list(catalogue_json("mountaincar")["tasks"])


def brute_knn(x, k):
    """float64 reference: the ``k`` smallest distances (self excluded) and the full matrix."""
    x = np.asarray(x, dtype=np.float64)
    d = np.empty((len(x), len(x)))
    for i in range(len(x)):
        d[i] = np.sqrt(((x - x[i]) ** 2).sum(1))
    np.fill_diagonal(d, np.inf)
    return np.sort(d, axis=1)[:, :k], d


def assert_exact_knn(x, k, reference=None, scores=True, **kwargs):
    ref, full = reference if reference is not None else brute_knn(x, k)
    ref = ref[:, :k]
    dist, idx = knn(x, k, progress=False, **kwargs)
    assert dist.shape == idx.shape == (len(x), k)
    np.testing.assert_allclose(dist, ref, rtol=0, atol=1e-6)
    # the indices are real neighbours at those distances: no self, no repeats
    rows = np.arange(len(x))[:, None]
    assert not (idx == rows).any()
    assert all(len(set(r)) == k for r in idx)
    np.testing.assert_allclose(full[rows, idx], dist, rtol=0, atol=1e-6)
    if scores:
        np.testing.assert_allclose(novelty(x, k, progress=False, **kwargs), ref.mean(1), rtol=0, atol=1e-6)


def random_decoder(k, size="small", seed=0, quantiles=None):
    torch.manual_seed(seed)
    p = policy_family("mountaincar", size).num_params
    net = nn.Sequential(nn.Linear(k, 10), nn.ELU(), nn.Linear(10, 25), nn.Linear(25, p))
    if quantiles is None:
        quantiles = torch.sort(torch.randn(5, k, dtype=torch.float64), dim=0).values
    return Decoder(net, torch.randn(p) * 0.1, torch.rand(p) + 0.5, quantiles,
                   {"family": "mountaincar", "size": size})


def decoder_tensors(decoder):
    return {**{f"network.{k}": v for k, v in decoder.network.state_dict().items()},
            "mean": decoder.mean, "std": decoder.std, "codes_quantiles": decoder.codes_quantiles}


# -- fixtures (module-wide: each is computed once) -------------------------------------------------
@pytest.fixture(scope="module")
def medium_signatures():
    fam = policy_family("mountaincar", "medium")
    return action_signatures(fam, fam.init(0, range(300)), probe_states("mountaincar"))


@pytest.fixture(scope="module")
def medium_reference(medium_signatures):
    return brute_knn(medium_signatures, 15)


@pytest.fixture(scope="module")
def small_dataset():
    return generate_dataset("mountaincar", "small", n=300, seed=0, progress=False)


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain")
    decoder = pretrain("mountaincar", "small", n=300, latent_dim=2, seed=0, out=out,
                       config=TrainConfig(epochs=2), progress=False)
    return out, decoder


# -- 1. probe states ------------------------------------------------------------------------------
def test_mountaincar_probes_are_a_55x55_grid_over_the_catalogue_box():
    bounds = catalogue_json("mountaincar")["observation_bounds"]
    states = probe_states("mountaincar")
    assert states.shape == (3025, 2) and states.dtype == np.float32
    assert not states.flags.writeable
    assert len(np.unique(states, axis=0)) == 3025
    for d in range(2):
        axis = np.unique(states[:, d])
        assert len(axis) == 55
        assert axis[0] == np.float32(bounds["low"][d]) and axis[-1] == np.float32(bounds["high"][d])
        np.testing.assert_allclose(np.diff(axis), (bounds["high"][d] - bounds["low"][d]) / 54, rtol=1e-4)


@pytest.mark.parametrize("family", ["reacher", "hopper", "halfcheetah"])
def test_mujoco_probes_are_seeded_uniform_samples_in_the_box(family):
    bounds = catalogue_json(family)["observation_bounds"]
    low, high = np.array(bounds["low"], np.float32), np.array(bounds["high"], np.float32)
    states = probe_states(family)
    assert states.shape == (3000, len(low)) and states.dtype == np.float32
    assert not states.flags.writeable
    assert (states >= low).all() and (states <= high).all()
    # identical when computed afresh (not only the cached object): the catalogue's seeded draws
    np.testing.assert_array_equal(_probe_states.__wrapped__(family), states)
    probes = catalogue_json(family)["probes"]
    draws = np.random.default_rng(probes["seed"]).uniform(bounds["low"], bounds["high"], (probes["count"], len(low)))
    np.testing.assert_array_equal(draws.astype(np.float32), states)
    # uniform: about half below the midpoint in every dimension, mean at the centre
    below = (states < (low + high) / 2).mean(0)
    assert np.all(np.abs(below - 0.5) < 0.05)
    assert np.all(np.abs(states.mean(0) - (low + high) / 2) < 0.03 * (high - low))
    assert len(np.unique(states, axis=0)) == 3000


@pytest.mark.parametrize("family,size", [("hopper", "medium"), ("mountaincar", "small")])
def test_action_signatures_are_the_flattened_actions(family, size):
    fam = policy_family(family, size)
    params = fam.init(3, range(21))
    states = probe_states(family)
    want = fam.actions(torch.from_numpy(params), torch.from_numpy(np.array(states))).reshape(21, -1).numpy()
    for batch in (16, 5, 64):
        got = action_signatures(fam, params, states, batch=batch)
        assert got.shape == (21, len(states) * fam.action_dim) and got.dtype == np.float32
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    # row i, column j * A + a is action a of policy i on state j
    a = fam.action_dim
    np.testing.assert_allclose(
        got[4, 7 * a : 8 * a],
        fam.actions(torch.from_numpy(params[4:5]), torch.from_numpy(np.array(states[7:8])))[0, 0].numpy(),
        atol=1e-6,
    )


# -- 2. novelty kNN ---------------------------------------------------------------------------------
def test_knn_is_exact_on_gaussian_signatures():
    x = np.random.default_rng(1).standard_normal((300, 500)).astype(np.float32)
    assert_exact_knn(x, 15)
    assert_exact_knn(x, 1, rank=2, extra=0)


@pytest.mark.parametrize("kwargs", [{}, {"rank": 2}, {"extra": 0}, {"rank": 2, "extra": 0}, {"rank": 64, "extra": 40}])
def test_knn_is_exact_on_near_duplicate_mountaincar_signatures(medium_signatures, medium_reference, kwargs):
    # the hard case is really there: saturated policies nearly coincide
    norms = np.linalg.norm(medium_signatures.astype(np.float64), axis=1)
    assert medium_reference[0][:, 0].min() < 1e-4 * np.median(norms)
    assert_exact_knn(medium_signatures, 15, medium_reference, scores=not kwargs, **kwargs)


def test_knn_is_exact_with_duplicate_rows():
    rng = np.random.default_rng(2)
    base = rng.standard_normal((120, 200)).astype(np.float32)
    x = np.concatenate([base, base, base[:40], np.repeat(base[:1], 20, axis=0)])  # every row twice or more
    rng.shuffle(x)
    ref, _ = brute_knn(x, 15)
    assert (ref[:, 0] == 0).all() and (ref[:, -1] == 0).any()  # duplicates, some 15-fold
    assert_exact_knn(x, 15)
    assert_exact_knn(x, 15, rank=2, extra=0)


def test_knn_rejects_k_outside_1_to_n_minus_1():
    x = np.random.default_rng(0).standard_normal((30, 20)).astype(np.float32)
    for k in (0, 30, 31):
        with pytest.raises(ValueError, match="k must be between 1 and n - 1"):
            knn(x, k, progress=False)
    assert knn(x, 29, progress=False)[0].shape == (30, 29)


def test_knn_works_with_fewer_points_than_the_rank():
    x = np.random.default_rng(0).standard_normal((20, 500)).astype(np.float32)
    assert_exact_knn(x, 5)


# -- 3. datasets ----------------------------------------------------------------------------------
def test_generate_dataset_keeps_the_most_novel(small_dataset):
    ds = small_dataset
    assert (ds.family.name, ds.size, ds.seed, ds.n, ds.keep, ds.k) == ("mountaincar", "small", 0, 300, 0.9, 15)
    assert len(ds) == round(0.9 * 300) and ds.novelty.shape == (300,)
    assert ds.indices.dtype == np.int64 and np.all(np.diff(ds.indices) > 0)
    top = np.sort(np.argsort(-ds.novelty, kind="stable")[: len(ds)])
    np.testing.assert_array_equal(ds.indices, top)
    dropped = np.setdiff1d(np.arange(300), ds.indices)
    assert ds.novelty[ds.indices].min() >= ds.novelty[dropped].max()
    # the stored scores are the brute-force novelty of the generated policies
    fam = policy_family("mountaincar", "small")
    signatures = (
        fam.actions(torch.from_numpy(fam.init(0, range(300))), torch.from_numpy(np.array(probe_states("mountaincar"))))
        .reshape(300, -1)
        .numpy()
    )
    np.testing.assert_allclose(ds.novelty, brute_knn(signatures, 15)[0].mean(1), rtol=1e-5, atol=1e-6)


def test_generate_dataset_is_a_function_of_the_seed(small_dataset):
    again = generate_dataset("mountaincar", "small", n=300, seed=0, progress=False)
    np.testing.assert_array_equal(again.indices, small_dataset.indices)
    np.testing.assert_array_equal(again.novelty, small_dataset.novelty)
    other = generate_dataset("mountaincar", "small", n=300, seed=1, keep=0.37, progress=False)
    assert not np.array_equal(other.novelty, small_dataset.novelty)
    assert len(other) == round(0.37 * 300)
    np.testing.assert_array_equal(other.params(), policy_family("mountaincar", "small").init(1, other.indices))


def test_dataset_params_are_regenerated_from_the_seed(small_dataset):
    ds = small_dataset
    want = policy_family("mountaincar", "small").init(0, ds.indices)
    np.testing.assert_array_equal(ds.params(), want)
    np.testing.assert_array_equal(ds.params(slice(3, 9)), want[3:9])
    np.testing.assert_array_equal(ds.params(np.array([5, 0])), want[[5, 0]])


def test_dataset_save_load_round_trip(small_dataset, tmp_path):
    path = small_dataset.save(tmp_path / "data.npz")
    loaded = PolicyDataset.load(path)
    for name in ("family", "size", "seed", "n", "keep", "k", "timings"):
        assert getattr(loaded, name) == getattr(small_dataset, name)
    np.testing.assert_array_equal(loaded.indices, small_dataset.indices)
    np.testing.assert_array_equal(loaded.novelty, small_dataset.novelty)
    assert loaded.novelty.dtype == small_dataset.novelty.dtype
    np.testing.assert_array_equal(loaded.params(), small_dataset.params())


def test_loading_a_corrupt_dataset_raises_value_error(tmp_path):
    path = tmp_path / "noise.npz"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError) as info:
        PolicyDataset.load(path)
    assert str(path) in str(info.value)


def test_loading_a_truncated_dataset_raises_value_error(small_dataset, tmp_path):
    path = small_dataset.save(tmp_path / "data.npz")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError) as info:
        PolicyDataset.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("keep", [0, 1.5, -0.2])
def test_generate_dataset_rejects_bad_keep(keep):
    with pytest.raises(ValueError, match="keep"):
        generate_dataset("mountaincar", "small", n=50, keep=keep, progress=False)


# -- 4. autoencoder -------------------------------------------------------------------------------
def test_chunked_behaviour_loss_equals_the_whole_batch_loss_and_gradient():
    fam = policy_family("mountaincar", "medium")
    states = torch.from_numpy(np.array(probe_states("mountaincar")[:1000]))
    assert loss_chunk(fam, len(states)) < 40  # 40 policies: more than one chunk
    target = fam.actions(torch.from_numpy(fam.init(1, range(40))), states)
    model = BehaviourAutoencoder(fam.num_params, 2, torch.zeros(fam.num_params), torch.ones(fam.num_params))
    theta = torch.from_numpy(fam.init(0, range(40)))
    whole = behaviour_loss(fam, model(theta), target, states)
    whole.backward()
    expected = [p.grad.clone() for p in model.parameters()]
    model.zero_grad()
    value = behaviour_loss_backward(fam, model(theta), target, states)
    assert value == pytest.approx(whole.item(), rel=1e-6)
    for p, g in zip(model.parameters(), expected, strict=False):
        torch.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-7)


def test_autoencoder_architecture():
    p, k = 1185, 3
    model = BehaviourAutoencoder(p, k, torch.randn(p), torch.rand(p) + 0.5)

    def linear(seq):
        return [(m.in_features, m.out_features) for m in seq if isinstance(m, nn.Linear)]

    assert linear(model.encoder) == [(p, 25), (25, 10), (10, k)]
    assert linear(model.decoder) == [(k, 10), (10, 25), (25, p)]
    assert isinstance(model.encoder[1], nn.ELU) and isinstance(model.decoder[1], nn.ELU)
    theta = torch.randn(4, p)
    with torch.no_grad():
        z = model.encode(theta)
        assert z.shape == (4, k)
        torch.testing.assert_close(z, model.encoder((theta - model.mean) / model.std))
        torch.testing.assert_close(model(theta), model.decoder(z) * model.std + model.mean)


def test_training_improves_behavioural_reconstruction(small_dataset):
    fam = small_dataset.policy_family
    params = torch.from_numpy(small_dataset.params())
    states = torch.from_numpy(np.array(probe_states("mountaincar")))
    target = fam.actions(params, states)

    def loss(model):
        with torch.no_grad():
            return (fam.actions(model(params), states) - target).square().sum(-1).mean().item()

    config = TrainConfig(epochs=6, lr=3e-3)
    initial = train_autoencoder(small_dataset, replace(config, epochs=0), progress=False)
    trained = train_autoencoder(small_dataset, config, progress=False)
    assert initial.history == [] and len(trained.history) == 6
    train = params[torch.from_numpy(trained.train_rows)]
    torch.testing.assert_close(trained.model.mean, train.mean(0))
    before, after = loss(initial.model), loss(trained.model)
    assert after < 0.9 * before, (before, after)
    assert trained.history[-1]["holdout"] < trained.history[0]["holdout"]
    assert len(trained.train_rows) == len(small_dataset) - round(0.2 * len(small_dataset))


def test_training_resumes_to_the_same_model(small_dataset, tmp_path):
    config = TrainConfig(epochs=4, lr=3e-3, plateau_patience=0)  # the scheduler acts too
    full = train_autoencoder(small_dataset, config, checkpoint=tmp_path / "full.st", progress=False)
    part = train_autoencoder(small_dataset, config, checkpoint=tmp_path / "part.st", stop_after=2, progress=False)
    assert len(part.history) == 2
    assert not all(torch.equal(v, full.model.state_dict()[k]) for k, v in part.model.state_dict().items())
    resumed = train_autoencoder(small_dataset, config, checkpoint=tmp_path / "part.st", progress=False)
    assert resumed.history == full.history and len(full.history) == 4
    for got, want in ((resumed.model.state_dict(), full.model.state_dict()), (resumed.best_state, full.best_state)):
        assert got.keys() == want.keys()
        for name in want:
            assert torch.equal(got[name], want[name]), name
    np.testing.assert_array_equal(resumed.train_rows, full.train_rows)
    assert load_checkpoint(tmp_path / "part.st")[1]["history"] == full.history


@pytest.mark.parametrize("family", ["mountaincar", "hopper"])
def test_learning_rate_defaults_to_the_family_catalogue_rate(small_dataset, family):
    dataset = (
        small_dataset if family == "mountaincar" else generate_dataset(family, "small", n=40, seed=0, progress=False)
    )
    expected = {"mountaincar": 1e-4, "hopper": 1e-3}[family]  # the paper's; Hopper's collapses at 1e-4
    assert load_family(family).autoencoder_lr == expected
    assert train_autoencoder(dataset, TrainConfig(epochs=0), progress=False).config.lr == expected
    assert train_autoencoder(dataset, TrainConfig(epochs=0, lr=3e-3), progress=False).config.lr == 3e-3


def test_checkpoint_of_another_configuration_is_refused(small_dataset, tmp_path):
    config = TrainConfig(epochs=2, lr=1e-4)
    train_autoencoder(small_dataset, config, checkpoint=tmp_path / "c.st", stop_after=1, progress=False)
    with pytest.raises(ValueError, match="another configuration"):
        train_autoencoder(small_dataset, replace(config, lr=1e-3), checkpoint=tmp_path / "c.st", progress=False)
    other = replace(small_dataset, seed=1, indices=small_dataset.indices[:-1])
    with pytest.raises(ValueError, match="another configuration or dataset"):
        train_autoencoder(other, config, checkpoint=tmp_path / "c.st", progress=False)


# -- 6. decoders ----------------------------------------------------------------------------------
def test_pretrain_writes_the_decoder_the_best_decoder_and_the_dataset(pretrained):
    out, decoder = pretrained
    for name in (WEIGHTS, CARD, f"best/{WEIGHTS}", f"best/{CARD}", "dataset.npz", "checkpoint.safetensors"):
        assert (out / name).is_file(), name
    card = json.loads((out / CARD).read_text())
    assert (card["family"], card["size"], card["latent_dim"], card["num_params"]) == ("mountaincar", "small", 2, 17)
    assert card["epoch"] == 2 and len(card["history"]) == 2
    assert card["training"]["lr"] == 1e-4  # Mountain Car's catalogue rate, recorded resolved
    best = json.loads((out / "best" / CARD).read_text())
    holdouts = [h["holdout"] for h in card["history"]]
    assert best["epoch"] == 1 + int(np.argmin(holdouts))
    dataset = PolicyDataset.load(out / "dataset.npz")
    assert (dataset.n, len(dataset)) == (300, 270) and card["dataset"]["kept"] == 270
    assert decoder.latent_dim == 2 and decoder.family.num_params == 17


def test_decoder_save_load_round_trip_is_bit_identical(pretrained, tmp_path):
    out, decoder = pretrained
    z = np.random.default_rng(0).uniform(-3, 3, (50, 2))
    want = decoder.decode(z)
    for source in (out, out / CARD, out / WEIGHTS):
        np.testing.assert_array_equal(Decoder.load(source).decode(z), want)
    Decoder.load(out).save(tmp_path / "copy")
    again = Decoder.load(tmp_path / "copy")
    np.testing.assert_array_equal(again.decode(z), want)
    for name, tensor in decoder_tensors(decoder).items():
        assert torch.equal(decoder_tensors(again)[name], tensor), name


def test_decode_shapes_and_rejections(pretrained):
    _, decoder = pretrained
    z = np.random.default_rng(1).standard_normal((7, 2))
    batch = decoder.decode(z)
    assert batch.shape == (7, 17) and batch.dtype == np.float32
    single = decoder.decode(z[3])
    assert single.shape == (17,)
    np.testing.assert_allclose(single, batch[3], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(decoder.decode(torch.from_numpy(z)), batch)
    for bad in (np.zeros(3), np.zeros((7, 3)), np.zeros((7, 1)), np.zeros(()), np.zeros(1)):
        with pytest.raises(ValueError, match="shape"):
            decoder.decode(bad)
    for value in (np.nan, np.inf):
        bad = z.copy()
        bad[2, 1] = value
        with pytest.raises(ValueError, match="NaN or inf"):
            decoder.decode(bad)


def test_decode_rejects_three_dimensional_codes(pretrained):
    with pytest.raises(ValueError, match="shape"):
        pretrained[1].decode(np.zeros((2, 3, 2)))


def test_latent_box_readings_are_nested(pretrained):
    _, decoder = pretrained
    q = decoder.codes_quantiles.numpy()
    assert q.shape == (5, 2) and np.all(np.diff(q, axis=0) >= 0)
    (lo_m, hi_m), (lo_t, hi_t), (lo_i, hi_i) = (decoder.latent_box(b) for b in ("minmax", "tukey", "iqr"))
    assert np.all(lo_m <= lo_t) and np.all(lo_t <= lo_i) and np.all(lo_i < hi_i)
    assert np.all(hi_i <= hi_t) and np.all(hi_t <= hi_m)
    np.testing.assert_array_equal(decoder.latent_box(), (lo_m, hi_m))
    with pytest.raises(ValueError, match="unknown latent box"):
        decoder.latent_box("sigma")


def test_latent_box_formulas():
    q = torch.tensor([[-10.0, -3.0], [-1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [2.0, 10.0]], dtype=torch.float64)
    dec = random_decoder(2, quantiles=q)
    np.testing.assert_array_equal(dec.latent_box("minmax"), ([-10, -3], [2, 10]))
    np.testing.assert_array_equal(dec.latent_box("iqr"), ([-1, -1], [1, 1]))
    np.testing.assert_array_equal(dec.latent_box("tukey"), ([-4, -3], [2, 4]))


def test_decoder_load_errors(pretrained, tmp_path):
    out, _ = pretrained
    with pytest.raises(FileNotFoundError):
        Decoder.load(tmp_path / "missing")
    copies = {}
    for name in ("json", "params", "weights", "nocard"):
        copies[name] = tmp_path / name
        shutil.copytree(out, copies[name], ignore=shutil.ignore_patterns("best", "checkpoint.*", "*.npz"))
    (copies["nocard"] / CARD).unlink()
    with pytest.raises(FileNotFoundError, match=CARD):
        Decoder.load(copies["nocard"])

    card_file = copies["json"] / CARD
    card_file.write_text(card_file.read_text()[:-20])
    with pytest.raises(ValueError) as info:
        Decoder.load(copies["json"])
    assert str(card_file) in str(info.value)

    card_file = copies["params"] / CARD
    card = json.loads(card_file.read_text())
    card["num_params"] = 18
    card_file.write_text(json.dumps(card))
    with pytest.raises(ValueError, match="P = 18") as info:
        Decoder.load(copies["params"])
    assert str(card_file) in str(info.value)

    weights = copies["weights"] / WEIGHTS
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(ValueError) as info:
        Decoder.load(copies["weights"])
    assert str(weights) in str(info.value)


@pytest.mark.parametrize(("damage", "named"), [
    (lambda t: {**t, "std": (t["std"] > 0).contiguous()}, "std (BOOL)"),
    (lambda t: {**t, "std": t["std"].to(torch.float8_e4m3fn)}, "std (F8_E4M3)"),
    (lambda t: {**t, "mean": t["mean"].to(torch.complex64)}, "mean (C64)"),
    (lambda t: {**t, "junk": torch.zeros(10_000)}, "junk (not a decoder's)"),
])
def test_decoder_weights_of_odd_types_or_extra_tensors_are_refused_by_name(pretrained, tmp_path, damage, named):
    from safetensors.torch import load_file, save_file

    out, _ = pretrained
    shutil.copytree(out, tmp_path / "d", ignore=shutil.ignore_patterns("best", "checkpoint.*", "*.npz"))
    weights = tmp_path / "d" / WEIGHTS
    save_file(damage(load_file(weights)), weights)
    with pytest.raises(ValueError, match=re.escape(f"{weights}: {named}: a decoder holds only its network")):
        Decoder.load(tmp_path / "d")


def test_pretrain_resumes_and_refuses_other_arguments(pretrained, tmp_path):
    out, decoder = pretrained
    folder = tmp_path / "run"
    shutil.copytree(out, folder)
    before = load_checkpoint(folder / "checkpoint.safetensors")[1]
    again = pretrain(
        "mountaincar", "small", n=300, latent_dim=2, seed=0, out=folder, config=TrainConfig(epochs=2), progress=False
    )
    after = load_checkpoint(folder / "checkpoint.safetensors")[1]
    assert len(after["history"]) == len(before["history"]) == 2
    assert after["history"] == before["history"]
    for name, tensor in decoder_tensors(decoder).items():
        assert torch.equal(decoder_tensors(again)[name], tensor), name
    reloaded = Decoder.load(folder)
    z = np.random.default_rng(2).standard_normal((10, 2))
    np.testing.assert_array_equal(reloaded.decode(z), decoder.decode(z))
    for other, refused in (({"n": 301, "latent_dim": 2}, "dataset"), ({"n": 300, "latent_dim": 3}, "checkpoint")):
        with pytest.raises(ValueError, match=refused):
            pretrain("mountaincar", "small", **other, seed=0, out=folder, config=TrainConfig(epochs=2), progress=False)


# -- 7. latent space ------------------------------------------------------------------------------
@pytest.mark.parametrize("k,size", [(1, 100), (2, 2500), (3, 4913), (5, 10_000)])
def test_latent_grid_size_and_box(k, size):
    dec = random_decoder(k, seed=k)
    for box in BOXES:
        grid = latent_grid(dec, box)
        low, high = dec.latent_box(box)
        assert grid.shape == (size, k)
        assert np.all(grid >= low) and np.all(grid <= high)
        if k <= 3:  # a full grid: every axis value, corners included
            side = round(size ** (1 / k))
            for d in range(k):
                axis = np.unique(grid[:, d])
                assert len(axis) == side
                np.testing.assert_allclose([axis[0], axis[-1]], [low[d], high[d]], rtol=0, atol=1e-12)
            assert len(np.unique(grid, axis=0)) == size
    if k > 3:
        np.testing.assert_array_equal(latent_grid(dec, seed=4), latent_grid(dec, seed=4))
        assert not np.array_equal(latent_grid(dec, seed=4), latent_grid(dec, seed=5))


def test_recovery_formula():
    assert recovery(5.0, 0.0, 10.0) == pytest.approx(0.5)
    assert recovery(12.0, 2.0, 6.0) == pytest.approx(2.5)
    assert recovery(-1.0, 1.0, 3.0) == pytest.approx(-1.0)
    assert np.isnan(recovery(1.0, 3.0, 3.0))
    tasks = ["A", "B"]
    result = LatentEvaluation(
        np.zeros((3, 1)),
        {"A": np.array([1.0, 4.0, 2.0]), "B": np.array([0.0, 0.0, 1.0])},
        {"A": np.array([0.0, 8.0]), "B": np.array([2.0, 2.0])},
        "minmax",
    )
    assert result.tasks == tasks
    assert result.bounds() == {"A": (0.0, 8.0, 4.0), "B": (2.0, 2.0, 1.0)}
    rec = result.recovery()
    assert rec["A"] == pytest.approx(0.5) and np.isnan(rec["B"])
    table = result.table()
    assert "A" in table and "0.500" in table and "nan" in table


def test_dataset_returns_cache_is_written_then_read_and_checked(tmp_path, monkeypatch):
    dataset = PolicyDataset(
        "mountaincar", "small", 0, 12, 0.5, 15, np.arange(0, 12, 2, dtype=np.int64), np.zeros(12, np.float32)
    )
    cache = tmp_path / "returns.npz"
    first = dataset_returns(dataset, cache=cache)
    assert cache.exists() and sorted(first) == sorted(mountaincar_task_ids())
    monkeypatch.setattr("latent_envs.pretraining.latent_space.evaluate", lambda *a, **k: pytest.fail("cache not used"))
    again = dataset_returns(dataset, cache=cache)
    for t in first:
        np.testing.assert_array_equal(again[t], first[t])
    for other, seed in ((replace(dataset, indices=np.arange(1, 12, 2, dtype=np.int64)), 0), (dataset, 7),
                        (replace(dataset, seed=1), 0)):  # other policies of as many, another episode seed
        with pytest.raises(ValueError, match="holds the returns of another dataset or episode seed"):
            dataset_returns(other, seed=seed, cache=cache)
    monkeypatch.undo()
    np.savez(cache, **first)  # a cache that does not record its dataset: computed again, and rewritten
    numpy_fields = replace(dataset, seed=np.int64(0), k=np.int64(15))
    for t, returns in dataset_returns(numpy_fields, cache=cache).items():
        np.testing.assert_array_equal(returns, first[t])
    with np.load(cache) as f:
        assert "_dataset" in f.files


def test_evaluate_latent_and_plots(tmp_path):
    dec = random_decoder(1, seed=3)
    dataset = PolicyDataset(
        "mountaincar", "small", 0, 40, 0.5, 15, np.arange(0, 40, 2, dtype=np.int64), np.zeros(40, np.float32)
    )
    result = evaluate_latent(dec, dataset, progress=False)
    tasks = mountaincar_task_ids()
    assert result.tasks == tasks and result.box == "minmax"
    np.testing.assert_array_equal(result.codes, latent_grid(dec))
    for t in tasks:
        assert result.latent_returns[t].shape == (100,) and result.dataset_returns[t].shape == (20,)
    # the dataset's returns are those of its policies, the latent ones those of the decoded codes
    check = evaluate(tasks, dataset.params(slice(0, 4)), policy=dec.family, seed=0, progress=False)
    decoded = evaluate(tasks, dec.decode(result.codes)[:4], policy=dec.family, seed=0, progress=False)
    for t in tasks:
        np.testing.assert_allclose(result.dataset_returns[t][:4], check.returns[t][:, 0], rtol=1e-9)
        np.testing.assert_allclose(result.latent_returns[t][:4], decoded.returns[t][:, 0], rtol=1e-9)
    paths = plot_landscapes(result, tmp_path / "plots", title="1D")
    assert len(paths) == 4 and sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(p.name for p in paths)
    for p in paths:
        data = p.read_bytes()
        assert len(data) > 1000 and data.startswith(PNG_MAGIC)
    for bad in (replace(dataset, size="medium"), replace(dataset, family="reacher")):
        with pytest.raises(ValueError, match="decoder of mountaincar-small"):
            evaluate_latent(dec, bad, progress=False)


@pytest.mark.parametrize("k", [2, 5])
def test_plot_landscapes_in_more_dimensions(k, tmp_path):
    dec = random_decoder(k, seed=k)
    codes = latent_grid(dec)
    rng = np.random.default_rng(k)
    tasks = mountaincar_task_ids()
    result = LatentEvaluation(
        codes,
        {t: rng.standard_normal(len(codes)) for t in tasks},
        {t: rng.standard_normal(10) for t in tasks},
        "minmax",
    )
    paths = plot_landscapes(result, tmp_path)
    assert len(paths) == 4
    for p in paths:
        assert p.stat().st_size > 1000 and p.read_bytes().startswith(PNG_MAGIC)


# -- 8. command line ------------------------------------------------------------------------------
def test_cli_pretrain_then_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(
            [
                "pretrain",
                "--family",
                "mountaincar",
                "--size",
                "small",
                "--n",
                "200",
                "--latent-dim",
                "1",
                "--epochs",
                "1",
                "--lr",
                "2e-4",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert "saved to" in capsys.readouterr().out
    decoder = Decoder.load(out)
    assert decoder.latent_dim == 1 and decoder.card["epoch"] == 1 and decoder.family.num_params == 17
    assert decoder.card["training"]["lr"] == 2e-4
    assert PolicyDataset.load(out / "dataset.npz").n == 200
    decoder.save(out, dtype=torch.float16)
    weights = (out / WEIGHTS).read_bytes()
    assert main(["evaluate", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    for task in mountaincar_task_ids():
        assert task in printed
    assert "recovery" in printed and "100 decoded policies" in printed
    # the evaluation is recorded in the card alone: the float16 weights file is untouched
    assert (out / WEIGHTS).read_bytes() == weights
    card = json.loads((out / CARD).read_text())
    assert card["storage"] == "float16" and card["recovery"]["codes"] == 100
    assert card["recovery"]["box_low"] == Decoder.load(out).latent_box()[0].tolist()
    for task in mountaincar_task_ids():
        lb, ub, ub_l, rec = card["recovery"]["bounds"][task]
        assert rec == card["recovery"]["tasks"][task] == pytest.approx(recovery(ub_l, lb, ub), nan_ok=True)
    plots = sorted((out / "plots").glob("*.png"))
    assert len(plots) == 4 and all(p.read_bytes().startswith(PNG_MAGIC) for p in plots)


@pytest.mark.parametrize("field, value", [("lr", 0.0), ("epochs", -1), ("holdout", 1.0), ("latent_dim", 0)])
def test_invalid_training_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=f"invalid training settings: {field} must be"):
        TrainConfig(**{field: value})


def test_cli_evaluate_of_a_missing_folder_is_an_error(tmp_path, capsys):
    missing = tmp_path / "missing"
    assert main(["evaluate", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "error" in err and str(missing) in err


def test_decode_torch_is_decode_and_differentiable(pretrained):
    _, decoder = pretrained
    z = torch.tensor([[0.3, -0.2], [0.1, 0.5]], requires_grad=True)
    params = decoder.decode_torch(z)
    np.testing.assert_allclose(params.detach().numpy(), decoder.decode(z.detach().numpy()), rtol=1e-6, atol=1e-6)
    params.sum().backward()
    assert z.grad is not None and z.grad.abs().sum() > 0


def test_epochs_and_lr_as_arguments_equal_a_config(tmp_path):
    import latent_envs
    from latent_envs.pretraining.autoencoder import TrainConfig

    kwargs = {"n": 40, "latent_dim": 1, "progress": False}
    by_args = latent_envs.pretrain("mountaincar", "small", out=tmp_path / "a", epochs=2, lr=1e-3, **kwargs)
    by_config = latent_envs.pretrain("mountaincar", "small", out=tmp_path / "b",
                                     config=TrainConfig(epochs=2, lr=1e-3), **kwargs)
    assert by_args.card["training"] == by_config.card["training"] and by_args.card["training"]["epochs"] == 2
    weights = [(tmp_path / run / "decoder.safetensors").read_bytes() for run in ("a", "b")]
    assert weights[0] == weights[1]
    with pytest.raises(ValueError, match="epochs must be"):
        latent_envs.pretrain("mountaincar", "small", out=tmp_path / "c", epochs=0.5, **kwargs)
