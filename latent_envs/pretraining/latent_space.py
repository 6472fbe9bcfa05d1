"""Evaluating a latent space: decode a grid over its box, score every task, measure recovery.

The grid has 100 points (1D), 50 x 50 (2D) or 17^3 (3D); above 3D, 10,000 codes drawn
uniformly from the box. **Performance recovery** of a task is ``(ub_L - lb_D) / (ub_D - lb_D)``
with ``lb_D``, ``ub_D`` the lowest and highest return over the dataset's policies and ``ub_L``
the highest over the decoded ones (the paper's appendix); averaged configurations use
dataset bounds averaged over their seeds.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write, safe_name
from ..device import Device, resolve_device
from ..latent.decoder import DEFAULT_BOX, Decoder
from ..rollout.engine import evaluate
from .dataset import PolicyDataset

GRID_POINTS = {1: 100, 2: 50, 3: 17}
RANDOM_CODES = 10_000


def latent_grid(decoder: Decoder, box: str = DEFAULT_BOX, seed: int = 0) -> np.ndarray:
    """``(G, k)`` codes covering the decoder's latent box."""
    low, high = decoder.latent_box(box)
    k = decoder.latent_dim
    if k in GRID_POINTS:
        axes = [np.linspace(lo, hi, GRID_POINTS[k]) for lo, hi in zip(low, high, strict=False)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
    return np.random.default_rng(seed).uniform(low, high, size=(RANDOM_CODES, k))


@dataclass(frozen=True)
class LatentEvaluation:
    """Returns of decoded grid policies and of the dataset, per task, and the recovery."""

    codes: np.ndarray  # (G, k)
    latent_returns: dict[str, np.ndarray]  # task -> (G,)
    dataset_returns: dict[str, np.ndarray]  # task -> (n_kept,)
    box: str
    seed: int = 0  # episode seeds, as latent_envs.evaluate's

    @property
    def tasks(self) -> list[str]:
        return list(self.latent_returns)

    def bounds(self) -> dict[str, tuple[float, float, float]]:
        """Per task ``(lb_D, ub_D, ub_L)``."""
        return {t: (float(self.dataset_returns[t].min()), float(self.dataset_returns[t].max()),
                    float(self.latent_returns[t].max())) for t in self.tasks}

    def recovery(self) -> dict[str, float]:
        return {t: recovery(ub_l, lb, ub) for t, (lb, ub, ub_l) in self.bounds().items()}

    def record(self, decoder: Decoder) -> dict[str, Any]:
        """This evaluation of ``decoder`` as its card's ``"recovery"`` entry: the box, the
        codes, and per task ``(lb_D, ub_D, ub_L, recovery)``."""
        low, high = decoder.latent_box(self.box)
        return {"box": self.box, "episode_seed": self.seed, "codes": len(self.codes),
                "grid": "a regular grid over the box" if self.codes.shape[1] in GRID_POINTS
                else "uniform random codes in the box",
                "box_low": low.tolist(), "box_high": high.tolist(), "tasks": self.recovery(),
                "bounds": {t: (lb, ub, ub_l, recovery(ub_l, lb, ub)) for t, (lb, ub, ub_l) in self.bounds().items()}}

    def table(self) -> str:
        rows = [f"{'task':<28}{'lb_D':>10}{'ub_D':>10}{'ub_L':>10}{'recovery':>10}"]
        for t, (lb, ub, ub_l) in self.bounds().items():
            rows.append(f"{t:<28}{lb:>10.3f}{ub:>10.3f}{ub_l:>10.3f}{recovery(ub_l, lb, ub):>10.3f}")
        return "\n".join(rows)


def recovery(ub_latent: float, lb_dataset: float, ub_dataset: float) -> float:
    """``(ub_L - lb_D) / (ub_D - lb_D)``; NaN when the dataset's returns do not spread."""
    span = ub_dataset - lb_dataset
    return float("nan") if span <= 0 else (ub_latent - lb_dataset) / span


#: the entry of a returns cache that names the dataset and episode seed of its returns
_CACHE_KEY = "_dataset"


def _cache_key(dataset: PolicyDataset, seed: int) -> str:
    """What a returns cache records of its returns: the dataset's recipe and kept policies, the episode seed."""
    kept = hashlib.sha256(np.ascontiguousarray(dataset.indices, np.int64)).hexdigest()
    return json.dumps({"family": dataset.family.to_json(), "size": str(dataset.size), "seed": int(dataset.seed),
                       "n": int(dataset.n), "keep": float(dataset.keep), "k": int(dataset.k), "episode_seed": int(seed),
                       "kept": kept}, sort_keys=True)


def dataset_returns(dataset: PolicyDataset, seed: int = 0, progress: bool | None = None,
                    cache: str | os.PathLike | None = None, device: Device = "cpu") -> dict[str, np.ndarray]:
    """One-episode return of every kept policy of ``dataset``, per task of its family.

    ``cache``: an ``.npz`` file that holds them — read when it exists (and checked to be this
    dataset's, on episode seed ``seed``: its recipe and kept policies are recorded beside the
    returns), else computed and written there atomically. ``device``: where the policy forward
    runs (see :func:`latent_envs.evaluate`).
    """
    device = resolve_device(device)
    tasks = list(dataset.family.task_ids)
    path = Path(cache) if cache is not None else None
    key = _cache_key(dataset, seed) if path is not None else ""
    if path is not None and path.exists():
        try:
            with np.load(path, allow_pickle=False) as f:
                found = {k: f[k] for k in f.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path}: not a readable returns cache ({error})") from None
        recorded = found.pop(_CACHE_KEY, None)
        if recorded is not None and str(recorded) != key:
            raise ValueError(f"{path} holds the returns of another dataset or episode seed than {dataset!r} on "
                             f"seed {seed}: remove it, or pass another cache")
        if recorded is not None:  # one without a record of its dataset is computed again, and rewritten
            if set(found) != set(tasks) or any(len(found[t]) != len(dataset) for t in tasks):
                raise ValueError(f"{path} does not hold {len(dataset)} returns for each of {', '.join(tasks)}")
            return found
    data = evaluate(tasks, dataset.params(), policy=dataset.policy_family, seed=seed, progress=progress,
                    device=device)
    result = {t: data.returns[t][:, 0] for t in tasks}
    if path is not None:
        def write(tmp: str) -> None:
            with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a path
                np.savez(f, **result, **{_CACHE_KEY: np.array(key)})

        atomic_write(path, write)
    return result


def evaluate_latent(decoder: Decoder, dataset: PolicyDataset, box: str = DEFAULT_BOX, seed: int = 0,
                    progress: bool | None = None,
                    dataset_scores: Mapping[str, np.ndarray] | None = None,
                    device: Device = "cpu") -> LatentEvaluation:
    """Score the decoded grid and the dataset's policies on every task of the family (one
    episode each; episode seeds as :func:`latent_envs.evaluate`). ``dataset_scores``, the
    :func:`dataset_returns` of the same dataset and seed, skips the dataset's rollouts.
    ``device`` is where the codes are decoded and the policy forward runs (see
    :mod:`latent_envs.device`)."""
    device = resolve_device(device)
    if dataset.policy_family is not decoder.family:  # one cached object per family and size
        ours, theirs = f"{dataset.family.name}-{dataset.size}", f"{decoder.card['family']}-{decoder.card['size']}"
        same = " (the same id, another env profile: standardisation box, time limit or settings)" * (ours == theirs)
        raise ValueError(f"dataset of {ours} policies, decoder of {theirs}{same}: pass the decoder's own dataset")
    tasks = list(dataset.family.task_ids)
    codes = latent_grid(decoder, box, seed)
    latent = evaluate(tasks, decoder.decode(codes, device), policy=decoder.family, seed=seed, progress=progress,
                      device=device)
    if dataset_scores is None:
        dataset_scores = dataset_returns(dataset, seed, progress, device=device)
    elif set(dataset_scores) != set(tasks) or any(len(dataset_scores[t]) != len(dataset) for t in tasks):
        raise ValueError(f"dataset_scores must hold {len(dataset)} returns for each of {', '.join(tasks)}")
    return LatentEvaluation(codes, {t: latent.returns[t][:, 0] for t in tasks}, dict(dataset_scores), box, seed)


def plot_landscapes(result: LatentEvaluation, folder: str | os.PathLike, title: str = "") -> list[Path]:
    """One PNG per task: return along the latent line (1D), a heatmap (2D), a scatter (3D);
    above 3D, the first two latent coordinates of the sampled codes, coloured by return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    k = result.codes.shape[1]
    paths = []
    for task, returns in result.latent_returns.items():
        fig = plt.figure(figsize=(5, 4))
        if k == 1:
            ax = fig.add_subplot()
            ax.plot(result.codes[:, 0], returns)
            ax.set_xlabel("z")
            ax.set_ylabel("return")
        elif k == 2:
            ax = fig.add_subplot()
            side = GRID_POINTS[2]
            z = result.codes.reshape(side, side, 2)
            mesh = ax.pcolormesh(z[..., 0], z[..., 1], returns.reshape(side, side), shading="auto", cmap="viridis")
            fig.colorbar(mesh, label="return")
            ax.set_xlabel("z1")
            ax.set_ylabel("z2")
        else:
            ax = fig.add_subplot(projection="3d") if k == 3 else fig.add_subplot()
            coords = [result.codes[:, i] for i in range(3 if k == 3 else 2)]
            points = ax.scatter(*coords, c=returns, cmap="viridis", s=4)
            fig.colorbar(points, label="return")
            for axis, name in zip("xyz", ("z1", "z2", "z3"), strict=False):
                if hasattr(ax, f"set_{axis}label") and (axis != "z" or k == 3):
                    getattr(ax, f"set_{axis}label")(name)
        ax.set_title(f"{title} {task}".strip(), fontsize=9)
        path = folder / f"{safe_name(task)}.png"
        atomic_write(path, lambda tmp, fig=fig: fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight"))
        plt.close(fig)
        paths.append(path)
    return paths
