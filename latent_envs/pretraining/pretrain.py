"""The unsupervised pipeline in one call: generate + filter a dataset, train, save a decoder.

``pretrain(out=DIR)`` writes ``DIR/dataset.npz`` (the recipe; for an env outside the catalogue,
first its profile ``DIR/env.json`` and probe states ``DIR/probes.npy``), ``DIR/checkpoint.safetensors``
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

import numpy as np
import torch

from .._io import atomic_write, read_json, run_lock
from .._version import __version__
from ..device import Device, resolve_device
from ..envs.family import Family
from ..envs.gym_family import POLICY_SIZES, GymFamily, import_env_module, split_env_id
from ..latent.decoder import CARD, DEFAULT_BOX, Decoder
from ..rollout.policies import policy_family
from .autoencoder import TrainConfig, TrainResult, load_checkpoint, read_checkpoint, resolve_config, train_autoencoder
from .dataset import PolicyDataset, check_recipe, generate_dataset
from .probes import profile_env

CHECKPOINT = "checkpoint.safetensors"
#: an env outside the catalogue: its GymFamily (JSON) and probe states (.npy), measured once per run
ENV_FILE, PROBES_FILE = "env.json", "probes.npy"


def pretrain(
    family: str | Family | None = None,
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
    epochs: int | None = None,
    lr: float | None = None,
    device: Device = "cpu",
) -> Decoder:
    """Run (or resume) the pipeline for a catalogue ``family``, or for any Gymnasium ``env``
    id, and policy ``size``; return the final decoder, also saved in ``out``.

    An ``env`` outside the catalogue is profiled first (:func:`~latent_envs.pretraining.probes.profile_env`:
    its standardisation box, its probe states), into ``out/env.json`` and ``out/probes.npy``;
    its one task is the env's own reward. ``config`` holds the training settings other than
    ``latent_dim`` and ``seed``, which always come from the arguments of the same name, as do
    ``epochs`` and ``lr`` where given. ``device``
    is where the dataset's policy forward and the training run (see :mod:`latent_envs.device`);
    checkpoints hold CPU tensors, so a run resumes on any device.
    """
    if env is not None and family is not None:
        raise TypeError("pretrain() takes a family or an env, not both")
    if family is None and env is None:
        raise TypeError("pretrain() needs a family or an env, e.g. pretrain('mountaincar', 'medium', out=...)")
    if not isinstance(out, (str, os.PathLike)) or not str(out):
        raise ValueError(f"out must name the run's folder, got {out!r}")
    if not isinstance(size, str):
        raise ValueError(f"size must be a policy size name, got {size!r}")
    if env is not None and not isinstance(env, str):
        raise ValueError(f"env must be a Gymnasium id, got {env!r}")
    out = Path(out)
    if config is not None and not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    overrides = {name: value for name, value in (("epochs", epochs), ("lr", lr)) if value is not None}
    config = replace(config or TrainConfig(), latent_dim=latent_dim, seed=seed, **overrides)
    if config.epochs < 1:
        raise ValueError(f"pretrain needs at least 1 epoch, got {config.epochs}")
    if family is not None:
        family = policy_family(family, size).spec  # resolved once; a ValueError for an unknown family or size
    elif size not in POLICY_SIZES:
        raise ValueError(f"unknown policy size {size!r}; known: {', '.join(POLICY_SIZES)}")
    check_recipe(n, keep, k)
    device = resolve_device(device)
    with run_lock(out):
        states = None
        if env is not None:
            family, states = env_profile(out, env, size, seed, progress)
        config = resolve_config(config, family)
        dataset = _dataset(out / "dataset.npz", family, size, n, seed, keep, k, progress, states, device)
        if finished_run(out, config.epochs) is not None:
            read_checkpoint(out / CHECKPOINT, config, dataset)  # a ValueError if of other settings
            return Decoder.load(out)
        start = time.perf_counter()
        result = train_autoencoder(dataset, config, checkpoint=out / CHECKPOINT, progress=progress, states=states,
                                   device=device)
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
        return len(read_json(card, "decoder card")["history"])
    except (ValueError, KeyError, TypeError):
        return None


def env_profile(out: Path, env_id: str, size: str, seed: int, progress: bool | None) -> tuple[GymFamily, np.ndarray]:
    """The profile of ``env_id`` in run folder ``out`` (``env.json``, ``probes.npy``), checked
    to be of ``env_id``, or measured with ``seed`` and saved there."""
    family_file, probes_file = out / ENV_FILE, out / PROBES_FILE
    if family_file.exists() and probes_file.exists():
        try:
            family = GymFamily.from_json(read_json(family_file, "env profile"))
            states = np.load(probes_file, allow_pickle=False)
        except (OSError, ValueError, EOFError) as error:
            raise ValueError(f"{out}: unreadable env profile ({error})") from None
        if family.env_id != split_env_id(env_id)[1]:
            raise ValueError(f"{out} holds a run of {family.env_id}, not {env_id}; use another --out")
        import_env_module(env_id)  # the user's own id: its module registers the env the run steps
        if states.ndim != 2 or states.shape[1] != family.observation_dim or not np.isfinite(states).all():
            raise ValueError(f"{probes_file}: not {family.observation_dim}-D finite probe states")
        return family, states
    family, states = profile_env(env_id, size, seed, progress)
    out.mkdir(parents=True, exist_ok=True)

    def write_probes(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.save(f, states)  # float32: no pickle

    atomic_write(probes_file, write_probes)
    atomic_write(family_file, lambda tmp: Path(tmp).write_text(json.dumps(family.to_json(), indent=2) + "\n"))
    return family, states


def _dataset(path: Path, family: Family, size: str, n: int, seed: int, keep: float, k: int,
             progress: bool | None, states: np.ndarray | None, device: torch.device) -> PolicyDataset:
    """The dataset recipe at ``path``, checked to be the one asked, or generated and saved there."""
    if path.exists():
        dataset = PolicyDataset.load(path)
        wanted = (family, size, seed, n, keep, k)
        found = (dataset.family, dataset.size, dataset.seed, dataset.n, dataset.keep, dataset.k)
        if found != wanted:
            def show(recipe: tuple) -> tuple:
                return (recipe[0].name, *recipe[1:])

            raise ValueError(f"{path} holds a dataset {show(found)}, not {show(wanted)}; use another --out")
        return dataset
    dataset = generate_dataset(family, size, n, seed, keep=keep, k=k, progress=progress, states=states,
                               device=device)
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
        "family": dataset.family.name,
        **({"env": form} if (form := dataset.family.to_json()) != dataset.family.name else {}),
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
