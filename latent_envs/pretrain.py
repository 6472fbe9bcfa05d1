"""The unsupervised pipeline in one call: generate + filter a dataset, train, save a decoder.

``pretrain(out=DIR)`` writes ``DIR/dataset.npz`` (the recipe), ``DIR/checkpoint.safetensors``
(every epoch; tensors and JSON, no pickle), then the decoder of the last epoch (``DIR/decoder.*``,
the paper's) and the decoder of the best hold-out epoch (``DIR/best/decoder.*``). Called again
on the same folder it resumes: the dataset is reused and training continues from its last
checkpoint, to more epochs if asked. A finished run (its decoders written for the checkpoint's
last epoch, at least the epochs asked) is left untouched, cards included (e.g. the recovery
``latent-envs evaluate`` recorded); a run extended to more epochs writes new decoders, whose
cards hold no recovery until evaluated again. The folder is locked while a run writes into it.
"""

from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch

from . import __version__
from ._deprecation import deprecated
from ._io import run_lock
from .autoencoder import TrainConfig, TrainResult, load_checkpoint, read_checkpoint, resolve_config, train_autoencoder
from .dataset import PolicyDataset, check_recipe, generate_dataset
from .decoder import CARD, DEFAULT_BOX, Decoder
from .device import Device, resolve_device
from .policies import policy_family

CHECKPOINT = "checkpoint.safetensors"
#: the pickle checkpoint of latent-envs 0.1, never loaded
LEGACY_CHECKPOINT = "checkpoint.pt"


def pretrain(
    family: str | None = None,
    size: str = "medium",
    n: int = 10_000,
    latent_dim: int = 2,
    seed: int = 0,
    out: str | os.PathLike = "runs/decoder",
    keep: float = 0.9,
    k: int = 15,
    config: TrainConfig | None = None,
    progress: bool | None = None,
    *,
    env: str | None = None,
    device: Device = "cpu",
) -> Decoder:
    """Run (or resume) the pipeline for a ``family`` and policy ``size``; return the final
    decoder, also saved in ``out``.

    ``config`` holds the training settings other than ``latent_dim`` and ``seed``, which
    always come from the arguments of the same name. ``device`` is where the dataset's policy
    forward and the training run (see :mod:`latent_envs.device`); checkpoints hold CPU
    tensors, so a run resumes on any device. ``env`` is the deprecated spelling of ``family``.
    """
    if env is not None:
        deprecated("pretrain(env=...)", "pretrain(family=...)")
        family = env
    if family is None:
        raise TypeError("pretrain() needs a family, e.g. pretrain('mountaincar', 'medium', out=...)")
    out = Path(out)
    config = resolve_config(replace(config or TrainConfig(), latent_dim=latent_dim, seed=seed), family)
    if config.epochs < 1:
        raise ValueError(f"pretrain needs at least 1 epoch, got {config.epochs}")
    policy_family(family, size)  # a ValueError for an unknown family or size
    check_recipe(n, keep, k)
    device = resolve_device(device)
    with run_lock(out):
        if (out / LEGACY_CHECKPOINT).exists() and not (out / CHECKPOINT).exists():
            raise ValueError(f"{out / LEGACY_CHECKPOINT}: a pickle checkpoint of an older latent-envs, never loaded "
                             "(unsafe); remove it to train afresh, or use another --out")
        dataset = _dataset(out / "dataset.npz", family, size, n, seed, keep, k, progress, device)
        if finished_run(out, config.epochs) is not None:
            read_checkpoint(out / CHECKPOINT, config, dataset)  # a ValueError if of other settings
            return Decoder.load(out)
        start = time.perf_counter()
        result = train_autoencoder(dataset, config, checkpoint=out / CHECKPOINT, progress=progress, device=device)
        timings = {**dataset.timings, "train_this_run": time.perf_counter() - start}
        final = _decoder(result, dataset, result.model.state_dict(), timings)
        final.save(out)
        _decoder(result, dataset, result.best_state, timings, best=True).save(out / "best")
    return final


def finished_run(out: str | os.PathLike, epochs: int) -> int | None:
    """Epochs of the run in ``out`` if it is finished at ``epochs`` or more (its checkpoint holds
    that many, and both decoders were written for its last epoch), else None."""
    out = Path(out)
    if not (out / CHECKPOINT).is_file():
        return None
    done = len(load_checkpoint(out / CHECKPOINT)[1]["history"])
    written = all(_card_epochs(card) == done for card in (out / CARD, out / "best" / CARD))
    return done if written and done >= max(epochs, 1) else None


def _card_epochs(card: Path) -> int | None:
    """Epochs in the history of decoder card ``card``; None if there is no readable one."""
    try:
        return len(json.loads(card.read_text())["history"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _dataset(path: Path, family: str, size: str, n: int, seed: int, keep: float, k: int,
             progress: bool | None, device: torch.device) -> PolicyDataset:
    """The dataset recipe at ``path``, checked to be the one asked, or generated and saved there."""
    if path.exists():
        dataset = PolicyDataset.load(path)
        wanted = (family, size, seed, n, keep, k)
        found = (dataset.family, dataset.size, dataset.seed, dataset.n, dataset.keep, dataset.k)
        if found != wanted:
            raise ValueError(f"{path} holds a dataset {found}, not {wanted}; use another --out")
        return dataset
    dataset = generate_dataset(family, size, n, seed, keep=keep, k=k, progress=progress, device=device)
    dataset.save(path)
    return dataset


def _decoder(result: TrainResult, dataset: PolicyDataset, state: dict[str, torch.Tensor],
             timings: dict[str, float], best: bool = False) -> Decoder:
    model = result.model
    model.load_state_dict(state)
    with torch.no_grad():
        codes = model.encode(torch.from_numpy(dataset.params(result.train_rows)))
        quantiles = torch.quantile(
            codes.double(), torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0], dtype=torch.float64), dim=0
        )
    history = result.history
    epoch = min(range(len(history)), key=lambda i: history[i]["holdout"]) if best else len(history) - 1
    card = {
        "family": dataset.family,
        "size": dataset.size,
        "dataset": {"seed": dataset.seed, "n": dataset.n, "keep": dataset.keep, "k": dataset.k, "kept": len(dataset)},
        "training": asdict(result.config),
        "checkpoint": "best hold-out epoch" if best else "last epoch",
        "epoch": history[epoch]["epoch"],
        "losses": {"train": history[epoch]["train"], "holdout": history[epoch]["holdout"]},
        "history": history,
        "timings_s": timings,
        "latent_box": DEFAULT_BOX,
        "package_version": __version__,
    }
    # a copy: the model is loaded with the other checkpoint's weights next
    return Decoder(copy.deepcopy(model.decoder), model.mean.clone(), model.std.clone(), quantiles, card)
