"""The behavioural autoencoder and its training (the paper's appendix, one set of settings).

Architecture, the same for every family and size: a standardisation of the flat parameter
vector (mean and standard deviation of the training policies), an encoder
``P -> 25 (ELU) -> 10 -> k`` and a mirrored decoder ``k -> 10 (ELU) -> 25 -> P`` with no output
activation, whose output is de-standardised back to parameters. The loss is behavioural::

    L_B = 1 / (N M') sum_i sum_j || pi_theta_i(s_j) - pi_theta^_i(s_j) ||^2,  theta^ = g(f(theta))

over a fresh subset of M' = 1000 probe states at every step. Adam, batch 64, 50 epochs,
ReduceLROnPlateau halving the rate after 15 epochs without improvement of the loss on a 20%
hold-out. The learning rate is the family's catalogue entry ``autoencoder_lr``: the paper's
1e-4 for Mountain Car and Reacher, 1e-3 for Hopper and HalfCheetah, whose decoders collapse to
state-independent actions at 1e-4 (docs/results.md). Every epoch ends with an atomic
checkpoint, so a run resumes where it stopped and reaches the same decoder as an
uninterrupted one.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ._io import atomic_write
from .catalogue import load_family
from .dataset import PolicyDataset
from .policies import MLPPolicyFamily
from .probes import action_signatures, probe_states


@dataclass(frozen=True)
class TrainConfig:
    """Autoencoder training settings (defaults: the paper's; ``lr=None``: the family's
    catalogue rate, :attr:`~latent_envs.catalogue.FamilySpec.autoencoder_lr`)."""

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
        checks = {"latent_dim": self.latent_dim >= 1, "epochs": self.epochs >= 0, "lr": self.lr is None or self.lr > 0,
                  "batch_size": self.batch_size >= 1, "holdout": 0 < self.holdout < 1,
                  "probe_subset": self.probe_subset >= 1, "plateau_patience": self.plateau_patience >= 0,
                  "plateau_factor": 0 < self.plateau_factor < 1, "seed": self.seed >= 0}
        bad = [f"{name}={getattr(self, name)!r}" for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid training settings: {', '.join(bad)}")


class BehaviourAutoencoder(nn.Module):
    """``encode: theta -> z`` and ``decode: z -> theta`` for ``P``-parameter policies."""

    def __init__(self, num_params: int, latent_dim: int, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.register_buffer("mean", mean.clone().float())
        self.register_buffer("std", std.clone().float())
        self.encoder = nn.Sequential(nn.Linear(num_params, 25), nn.ELU(), nn.Linear(25, 10), nn.Linear(10, latent_dim))
        self.decoder = nn.Sequential(nn.Linear(latent_dim, 10), nn.ELU(), nn.Linear(10, 25), nn.Linear(25, num_params))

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
    return [dataset.family, dataset.size, dataset.seed, dataset.n, dataset.keep, dataset.k, len(dataset)]


def train_autoencoder(
    dataset: PolicyDataset,
    config: TrainConfig = TrainConfig(),
    checkpoint: str | os.PathLike | None = None,
    progress: bool | None = None,
    stop_after: int | None = None,
) -> TrainResult:
    """Train on ``dataset``; resume from ``checkpoint`` if it exists, and update it every epoch.

    ``stop_after`` ends the run after that many epochs in this call (to test resumption).
    The result's ``config`` holds the learning rate used (the family's if ``config.lr`` is None).
    """
    family = dataset.policy_family
    if config.lr is None:
        config = replace(config, lr=load_family(dataset.family).autoencoder_lr)
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    params = torch.from_numpy(dataset.params())
    n = len(params)
    perm = torch.randperm(n, generator=gen)
    n_hold = int(round(config.holdout * n))
    hold_rows, train_rows = perm[:n_hold], perm[n_hold:]
    if len(train_rows) < 1 or n_hold < 1:
        raise ValueError(f"dataset of {n} policies is too small for a {config.holdout:.0%} hold-out")
    states = torch.from_numpy(np.array(probe_states(dataset.family)))
    targets = torch.from_numpy(action_signatures(family, params.numpy(), states.numpy())).reshape(n, len(states), -1)
    train = params[train_rows]
    model = BehaviourAutoencoder(family.num_params, config.latent_dim, train.mean(0), train.std(0).clamp_min(1e-6))
    optimizer = torch.optim.Adam(
        model.parameters(), lr=config.lr, fused=True
    )  # one kernel per step (CPU: torch >= 2.4)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode="min", factor=config.plateau_factor, patience=config.plateau_patience
    )
    m_sub = min(config.probe_subset, len(states))
    hold_states = torch.randperm(len(states), generator=gen)[:m_sub]
    history: list[dict[str, float]] = []
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    path = Path(checkpoint) if checkpoint is not None else None
    if path is not None and path.exists():
        state = torch.load(path, weights_only=False)
        if state["config"] != asdict(config) or state["dataset"] != _dataset_key(dataset):
            raise ValueError(f"{path}: checkpoint of another configuration or dataset; use a fresh output folder")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        history, best_state = state["history"], state["best"]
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
            scheduler.step(hold)
            if not history or hold < min(h["holdout"] for h in history):
                best_state = {k: v.clone() for k, v in model.state_dict().items()}
            history.append(
                {
                    "epoch": len(history) + 1,
                    "train": total / count,
                    "holdout": hold,
                    "lr": optimizer.param_groups[0]["lr"],
                }
            )
            if path is not None:
                state = {
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "generator": gen.get_state(),
                    "torch_rng": torch.get_rng_state(),
                    "history": history,
                    "best": best_state,
                    "config": asdict(config),
                    "dataset": _dataset_key(dataset),
                }
                atomic_write(path, lambda tmp, state=state: torch.save(state, tmp))
            done += 1
            bar.update()
            bar.set_postfix(train=f"{total / count:.4f}", holdout=f"{hold:.4f}")
    return TrainResult(model, best_state, history, train_rows.numpy(), config)
