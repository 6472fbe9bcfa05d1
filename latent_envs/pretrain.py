"""The unsupervised pipeline in one call: generate + filter a dataset, train, save a decoder.

``pretrain(out=DIR)`` writes ``DIR/dataset.npz`` (the recipe), ``DIR/checkpoint.pt`` (every
epoch), then the decoder of the last epoch (``DIR/decoder.*``, the paper's) and the decoder of
the best hold-out epoch (``DIR/best/decoder.*``). Called again on the same folder it resumes:
the dataset is reused and training continues from its last checkpoint.
"""

from __future__ import annotations

import copy
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch

from . import __version__
from .autoencoder import TrainConfig, TrainResult, train_autoencoder
from .dataset import PolicyDataset, generate_dataset
from .decoder import DEFAULT_BOX, Decoder


def pretrain(
    env: str,
    size: str = "medium",
    n: int = 10_000,
    latent_dim: int = 2,
    seed: int = 0,
    out: str | os.PathLike = "runs/decoder",
    keep: float = 0.9,
    k: int = 15,
    config: TrainConfig | None = None,
    progress: bool | None = None,
) -> Decoder:
    """Run (or resume) the pipeline; return the final decoder, also saved in ``out``.

    ``config`` holds the training settings other than ``latent_dim`` and ``seed``, which
    always come from the arguments of the same name.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = replace(config or TrainConfig(), latent_dim=latent_dim, seed=seed)
    timings: dict[str, float] = {}
    data_path = out / "dataset.npz"
    if data_path.exists():
        dataset = PolicyDataset.load(data_path)
        wanted = (env, size, seed, n, keep, k)
        found = (dataset.family, dataset.size, dataset.seed, dataset.n, dataset.keep, dataset.k)
        if found != wanted:
            raise ValueError(f"{data_path} holds a dataset {found}, not {wanted}; use another --out")
    else:
        dataset = generate_dataset(env, size, n, seed, keep=keep, k=k, progress=progress)
        dataset.save(data_path)
    timings.update(dataset.timings)
    start = time.perf_counter()
    result = train_autoencoder(dataset, config, checkpoint=out / "checkpoint.pt", progress=progress)
    timings["train_this_run"] = time.perf_counter() - start
    final = _decoder(result, dataset, result.model.state_dict(), timings)
    final.save(out)
    _decoder(result, dataset, result.best_state, timings, best=True).save(out / "best")
    return final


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
