"""The behavioural autoencoder and its training (the paper's appendix, one set of settings).

Architecture, the same for every family and size: a standardisation of the flat parameter
vector (mean and standard deviation of the training policies), an encoder
``P -> 25 (ELU) -> 10 -> k`` and a mirrored decoder ``k -> 10 (ELU) -> 25 -> P`` with no output
activation, whose output is de-standardised back to parameters. The loss is behavioural::

    L_B = 1 / (N M') sum_i sum_j || pi_theta_i(s_j) - pi_theta^_i(s_j) ||^2,  theta^ = g(f(theta))

over a fresh subset of M' = 1000 probe states at every step. Adam, batch 64, 50 epochs,
ReduceLROnPlateau halving the rate after 15 epochs without improvement of the loss on a 20%
hold-out. The learning rate is the family's catalogue entry ``autoencoder_lr``: the paper's
1e-4 for Mountain Car and Reacher, 1e-3 for the other families (Hopper's and HalfCheetah's
decoders collapse to state-independent actions at 1e-4: docs/pretraining.md). Every epoch ends with an atomic
checkpoint (:func:`save_checkpoint`: safetensors and JSON, no pickle), so a run resumes where
it stopped, to as many epochs as asked, and reaches the same decoder as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm.auto import tqdm

from .._checks import MAX_SEED, check_integer, check_number
from .._io import atomic_write, parse_json
from ..device import Device, resolve_device
from ..envs.family import Family, resolve_family
from ..envs.gym_family import MAX_LR
from ..latent.decoder import MAX_LATENT_DIM, decoder_network
from ..rollout.policies import MLPPolicyFamily
from .dataset import PolicyDataset
from .probes import action_signatures

#: the most epochs accepted (from arguments or files)
MAX_EPOCHS = 100_000


@dataclass(frozen=True)
class TrainConfig:
    """Autoencoder training settings (defaults: the paper's; ``lr=None``: the family's
    catalogue rate, :attr:`~latent_envs.envs.catalogue.FamilySpec.autoencoder_lr`)."""

    latent_dim: int = 2
    epochs: int = 50
    lr: float | None = None
    batch_size: int = 64
    holdout: float = 0.2
    probe_subset: int = 1000
    plateau_patience: int = 15
    plateau_factor: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        integers = {"latent_dim": (1, MAX_LATENT_DIM), "epochs": (0, MAX_EPOCHS), "batch_size": (1, 1 << 20),
                    "probe_subset": (1, 1 << 24), "plateau_patience": (0, MAX_EPOCHS), "seed": (0, MAX_SEED - 1)}
        try:
            for name, (low, high) in integers.items():
                check_integer(name, getattr(self, name), low, high + 1)
            if self.lr is not None:
                check_number("lr", self.lr, high=MAX_LR)
            check_number("holdout", self.holdout, high=1.0 - 1e-9)
            check_number("plateau_factor", self.plateau_factor, high=1.0 - 1e-9)
        except ValueError as error:
            raise ValueError(f"invalid training settings: {error}") from None


def encoder_network(num_params: int, latent_dim: int) -> nn.Sequential:
    """The encoder ``P -> 25 (ELU) -> 10 -> k`` (of standardised parameters)."""
    return nn.Sequential(nn.Linear(num_params, 25), nn.ELU(), nn.Linear(25, 10), nn.Linear(10, latent_dim))


class BehaviourAutoencoder(nn.Module):
    """``encode: theta -> z`` and ``decode: z -> theta`` for ``P``-parameter policies."""

    def __init__(self, num_params: int, latent_dim: int, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.register_buffer("mean", mean.clone().float())
        self.register_buffer("std", std.clone().float())
        self.encoder = encoder_network(num_params, latent_dim)
        self.decoder = decoder_network(latent_dim, num_params)

    def encode(self, theta: torch.Tensor) -> torch.Tensor:
        return self.encoder((theta - self.mean) / self.std)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(z) * self.std + self.mean

    def forward(self, theta: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(theta))


def behaviour_loss(
    family: MLPPolicyFamily, decoded: torch.Tensor, target: torch.Tensor, states: torch.Tensor
) -> torch.Tensor:
    """Mean over policies and states of the squared action error (``target``: (N, M, A))."""
    return (family.actions(decoded, states) - target).square().sum(-1).mean()


#: activation bytes of one chunk of policies: about a core's L2 cache
_CHUNK_BYTES = 2 * 2**20
#: but at least this many policies (Mountain Car Large: chunks of 4 step 1.1x slower than of 8)
_MIN_CHUNK = 8


def loss_chunk(family: MLPPolicyFamily, num_states: int) -> int:
    """Policies per chunk of the behaviour loss, so that one layer's activations stay in cache
    (1000 states: Mountain Car Medium 16, Reacher Medium 8, Large 8)."""
    return max(_MIN_CHUNK, _CHUNK_BYTES // (4 * num_states * max(family.hidden)))


def behaviour_loss_backward(
    family: MLPPolicyFamily, decoded: torch.Tensor, target: torch.Tensor, states: torch.Tensor
) -> float:
    """:func:`behaviour_loss`, backpropagated into ``decoded``'s graph; returns its value.

    The loss is a mean of independent per-policy terms, so it is run a :func:`loss_chunk` of
    policies at a time, each chunk's share backpropagated into a detached copy of ``decoded``
    before the next: the activations of a chunk stay in cache (a 64 x 1000 batch of Mountain
    Car Medium policies trains about 1.2x faster than in one piece).
    """
    leaf = decoded.detach().requires_grad_()
    chunk, total = loss_chunk(family, len(states)), 0.0
    for start in range(0, len(leaf), chunk):
        part = slice(start, start + chunk)
        loss = behaviour_loss(family, leaf[part], target[part], states) * (len(leaf[part]) / len(leaf))
        loss.backward()
        total += loss.item()
    decoded.backward(leaf.grad)
    return total


@dataclass
class TrainResult:
    model: BehaviourAutoencoder
    best_state: dict[str, torch.Tensor]
    history: list[dict[str, float]]
    train_rows: np.ndarray
    config: TrainConfig


def _dataset_key(dataset: PolicyDataset) -> list:
    return [dataset.family.name, dataset.size, dataset.seed, dataset.n, dataset.keep, dataset.k, len(dataset)]


#: the format tag of a training checkpoint: tensors in safetensors, the rest as JSON in its metadata
CHECKPOINT_FORMAT = "latent-envs-checkpoint/1"


def resolve_config(config: TrainConfig, family: str | Family) -> TrainConfig:
    """``config`` with its learning rate resolved (the family's rate if ``lr`` is None)."""
    return config if config.lr is not None else replace(config, lr=resolve_family(family).autoencoder_lr)


def read_checkpoint(
    path: str | os.PathLike, config: TrainConfig, dataset: PolicyDataset
) -> tuple[dict[str, torch.Tensor], dict]:
    """:func:`load_checkpoint`, checked to be of ``dataset`` and of ``config`` (resolved) up to
    its ``epochs``: a run may be resumed to more epochs."""
    tensors, meta = load_checkpoint(path)
    found = {k: v for k, v in meta["config"].items() if k != "epochs"}
    wanted = {k: v for k, v in asdict(config).items() if k != "epochs"}
    diff = [f"{k} {found.get(k)!r}, not {v!r}" for k, v in wanted.items() if found.get(k) != v]
    if meta["dataset"] != _dataset_key(dataset):
        diff.append(f"dataset {meta['dataset']}, not {_dataset_key(dataset)}")
    if diff:
        raise ValueError(f"{path}: checkpoint of another configuration or dataset ({'; '.join(diff)}); "
                         "use a fresh output folder")
    return tensors, meta


def _prefixed(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k.removeprefix(prefix): v for k, v in tensors.items() if k.startswith(prefix)}


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.ReduceLROnPlateau,
    gen: torch.Generator,
    history: list[dict[str, float]],
    best_state: dict[str, torch.Tensor],
    extra: dict,
) -> None:
    """Write the training state atomically as one safetensors file: the tensors (model, best
    model, Adam moments, random generator states) as CPU tensors, whatever device they train
    on, the rest (``history``, the optimizer's and scheduler's settings and counters,
    ``extra``) as JSON in its metadata."""
    opt = optimizer.state_dict()
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update({f"best.{k}": v for k, v in best_state.items()})
    tensors.update({f"optimizer.{i}.{k}": v for i, state in opt["state"].items() for k, v in state.items()})
    tensors.update(generator=gen.get_state(), torch_rng=torch.get_rng_state())
    tensors = {k: v.detach().to("cpu", copy=True).contiguous() for k, v in tensors.items()}  # device-independent
    meta = {"format": CHECKPOINT_FORMAT, "history": history, "param_groups": opt["param_groups"],
            "optimizer_state": {str(i): sorted(state) for i, state in opt["state"].items()},
            "scheduler": scheduler.state_dict(), **extra}
    metadata = {"state": json.dumps(meta)}
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata=metadata))


def load_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """``(tensors, state)`` of a :func:`save_checkpoint` file; a ValueError naming ``path`` if it
    is not one (truncated, garbage, another format)."""
    path = Path(path)
    try:
        tensors = load_file(path)
        with safe_open(path, "pt") as f:
            meta = parse_json((f.metadata() or {})["state"], f"{path}: checkpoint state")
    except (SafetensorError, OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: not a readable latent-envs training checkpoint ({error})") from None
    required = ("history", "param_groups", "optimizer_state", "scheduler", "config", "dataset")
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT or any(k not in meta for k in required):
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} file")
    if not isinstance(meta["config"], dict) or not _is_history(meta["history"]):
        raise ValueError(f"{path}: malformed checkpoint (config, or a history that is not one finite record an epoch)")
    bad = [name for name, t in tensors.items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if bad:
        raise ValueError(f"{path}: checkpoint tensors hold NaN or inf ({', '.join(bad[:3])})")
    return tensors, meta


def _is_history(history: object) -> bool:
    """Whether ``history`` is a training history: epochs ``1, 2, ...`` with finite losses and rates."""
    keys = {"epoch", "train", "holdout", "lr"}

    def finite(x: object) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    return isinstance(history, list) and all(
        isinstance(h, dict) and set(h) == keys and h["epoch"] == i + 1 and all(finite(h[k]) for k in keys)
        for i, h in enumerate(history))


def _same_shape(found: object, fresh: object) -> bool:
    """Whether JSON value ``found`` has the structure of ``fresh`` (the keys they share hold values
    of the same kind and list length; numbers of either kind, not NaN): what an optimizer or
    scheduler state read from a file must have before torch is given it. Keys only one of them
    has are allowed: other torch versions store other settings, and torch fills in the missing."""
    if isinstance(fresh, dict):
        return isinstance(found, dict) and all(_same_shape(found[str(k)], v) for k, v in fresh.items()
                                               if str(k) in found)
    if isinstance(fresh, (list, tuple)):
        return (isinstance(found, list) and len(found) == len(fresh)
                and all(_same_shape(a, b) for a, b in zip(found, fresh, strict=True)))
    if isinstance(fresh, bool) or fresh is None or isinstance(fresh, str):
        return type(found) is type(fresh)
    if isinstance(fresh, (int, float)):
        return isinstance(found, (int, float)) and not isinstance(found, bool) and not math.isnan(found)
    return False


def _restore(
    path: Path,
    tensors: dict[str, torch.Tensor],
    meta: dict,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.ReduceLROnPlateau,
    gen: torch.Generator,
) -> tuple[list[dict[str, float]], dict[str, torch.Tensor]]:
    """Load a :func:`load_checkpoint` state into the training objects; return its history and
    best model state."""
    fresh = {"param_groups": optimizer.state_dict()["param_groups"], "scheduler": scheduler.state_dict()}
    for name, value in fresh.items():
        if not _same_shape(meta[name], value):
            raise ValueError(f"{path}: malformed checkpoint ({name} is not that of this optimizer)")
    if not all("lr" in g and "params" in g and 0 < g["lr"] <= MAX_LR for g in meta["param_groups"]):
        raise ValueError(f"{path}: malformed checkpoint (a learning rate outside (0, {MAX_LR:g}])")
    try:
        model.load_state_dict(_prefixed(tensors, "model."))
        shapes = {k: v.shape for k, v in model.state_dict().items()}
        best = _prefixed(tensors, "best.")
        if {k: v.shape for k, v in best.items()} != shapes:
            raise ValueError("the best model's tensors differ from the model's")
        state = {int(i): {k: tensors[f"optimizer.{i}.{k}"] for k in names}
                 for i, names in meta["optimizer_state"].items()}
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        scheduler.load_state_dict(meta["scheduler"])
        gen.set_state(tensors["generator"])
        torch.set_rng_state(tensors["torch_rng"])
    except (RuntimeError, KeyError, ValueError, TypeError, AttributeError) as error:
        raise ValueError(f"{path}: checkpoint does not match this model or optimizer ({error})") from None
    return meta["history"], best


def train_autoencoder(
    dataset: PolicyDataset,
    config: TrainConfig = TrainConfig(),
    checkpoint: str | os.PathLike | None = None,
    progress: bool | None = None,
    stop_after: int | None = None,
    states: np.ndarray | None = None,
    device: Device = "cpu",
) -> TrainResult:
    """Train on ``dataset``; resume from ``checkpoint`` if it exists, and update it every epoch.

    ``states`` are the probe states of the behaviour loss (default: the family's; a dataset of an
    env outside the catalogue needs those it was generated on).

    ``stop_after`` ends the run after that many epochs in this call (to test resumption).
    ``device`` holds the model, the batches and the probe states, and computes the behaviour
    loss (see :mod:`latent_envs.device`); the random draws stay on the CPU, the checkpoint and
    the best state are CPU tensors (a run resumes on any device) and the result's model is on
    the CPU. The result's ``config`` holds the learning rate used (the family's if
    ``config.lr`` is None).
    """
    family = dataset.policy_family
    config = resolve_config(config, dataset.family)
    device = resolve_device(device)
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    params = torch.from_numpy(dataset.params())
    n = len(params)
    perm = torch.randperm(n, generator=gen)
    n_hold = int(round(config.holdout * n))
    hold_rows, train_rows = perm[:n_hold], perm[n_hold:]
    if len(train_rows) < 1 or n_hold < 1:
        raise ValueError(f"dataset of {n} policies is too small for a {config.holdout:.0%} hold-out")
    if states is None:
        states = dataset.family.probe_states()
    states = torch.from_numpy(np.array(states, dtype=np.float32))
    targets = torch.from_numpy(action_signatures(family, params.numpy(), states.numpy(), device=device))
    targets = targets.reshape(n, len(states), -1).to(device)
    train = params[train_rows]
    model = BehaviourAutoencoder(family.num_params, config.latent_dim, train.mean(0), train.std(0).clamp_min(1e-6))
    model, params, states = model.to(device), params.to(device), states.to(device)  # indexed by CPU draws
    optimizer = torch.optim.Adam(
        model.parameters(), lr=config.lr, fused=True
    )  # one kernel per step (CPU: torch >= 2.4)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode="min", factor=config.plateau_factor, patience=config.plateau_patience
    )
    m_sub = min(config.probe_subset, len(states))
    hold_states = torch.randperm(len(states), generator=gen)[:m_sub]
    history: list[dict[str, float]] = []
    best_state = _cpu_state(model)
    path = Path(checkpoint) if checkpoint is not None else None
    if path is not None and path.exists():
        tensors, meta = read_checkpoint(path, config, dataset)
        history, best_state = _restore(path, tensors, meta, model, optimizer, scheduler, gen)
    done = 0
    with tqdm(
        total=config.epochs,
        initial=len(history),
        desc=f"train {config.latent_dim}D autoencoder",
        unit="epoch",
        leave=False,
        disable=(not progress) if progress is not None else None,
    ) as bar:
        while len(history) < config.epochs and (stop_after is None or done < stop_after):
            model.train()
            order = train_rows[torch.randperm(len(train_rows), generator=gen)]
            total, count = 0.0, 0
            for start in range(0, len(order), config.batch_size):
                rows = order[start : start + config.batch_size]
                subset = torch.randperm(len(states), generator=gen)[:m_sub]
                optimizer.zero_grad(set_to_none=True)
                loss = behaviour_loss_backward(family, model(params[rows]), targets[rows][:, subset], states[subset])
                optimizer.step()
                total, count = total + loss * len(rows), count + len(rows)
            model.eval()
            with torch.no_grad():
                hold = (
                    sum(
                        behaviour_loss(family, model(params[r]), targets[r][:, hold_states], states[hold_states]).item()
                        * len(r)
                        for r in hold_rows.split(loss_chunk(family, m_sub))
                    )
                    / n_hold
                )
            if not (math.isfinite(total) and math.isfinite(hold)):
                kept = f"; {path} keeps epoch {len(history)}" if path is not None and history else ""
                raise ValueError(
                    f"training diverged at epoch {len(history) + 1} (train loss {total / count:g}, hold-out {hold:g}) "
                    f"at learning rate {optimizer.param_groups[0]['lr']:g}{kept}: train again with a lower --lr "
                    "into a fresh --out")
            scheduler.step(hold)
            if not history or hold < min(h["holdout"] for h in history):
                best_state = _cpu_state(model)
            history.append(
                {
                    "epoch": len(history) + 1,
                    "train": total / count,
                    "holdout": hold,
                    "lr": optimizer.param_groups[0]["lr"],
                }
            )
            if path is not None:
                save_checkpoint(path, model, optimizer, scheduler, gen, history, best_state,
                                {"config": asdict(config), "dataset": _dataset_key(dataset)})
            done += 1
            bar.update()
            bar.set_postfix(train=f"{total / count:.4f}", holdout=f"{hold:.4f}")
    return TrainResult(model.cpu(), best_state, history, train_rows.numpy(), config)


def _cpu_state(model: nn.Module) -> dict[str, torch.Tensor]:
    """A CPU copy of ``model``'s state."""
    return {k: v.to("cpu", copy=True) for k, v in model.state_dict().items()}
