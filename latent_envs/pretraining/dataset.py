"""Policy datasets: many random policies, filtered to the behaviourally most novel.

A dataset is stored as its recipe — family, size, seed, the indices kept and every policy's
novelty score — never as weights: policy ``i`` is ``policy_family(...).init(seed, [i])``, so
100,000 Large policies (49 GB of float32 weights) are a file of a few hundred kilobytes.
"""

from __future__ import annotations

import json
import os
import time
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .._checks import MAX_SEED, check_integer, check_memory, check_number
from .._io import atomic_write, parse_json
from ..device import Device, resolve_device
from ..envs.family import Family, resolve_family
from ..rollout.policies import MLPPolicyFamily, policy_family
from .novelty import novelty
from .probes import action_signatures

_FORMAT = "latent-envs-dataset/1"
#: the most policies a dataset may generate (its indices are int64, its scores float32 of each)
MAX_POLICIES = 10**9


@dataclass(frozen=True, eq=False)
class PolicyDataset:
    """The recipe of a novelty-filtered policy dataset.

    ``family`` is a :class:`~latent_envs.envs.family.Family` (given as one or a catalogue name; stored
    as its JSON form); ``indices`` are the kept policies (ascending); ``novelty`` holds the scores of all
    ``n`` generated policies (mean distance to their ``k`` nearest neighbours' actions on the
    family's probe states); ``timings`` the seconds each stage took.
    """

    family: Family
    size: str
    seed: int
    n: int
    keep: float
    k: int
    indices: np.ndarray = field(repr=False)
    novelty: np.ndarray = field(repr=False)
    timings: dict[str, float] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "family", resolve_family(self.family))

    @property
    def policy_family(self) -> MLPPolicyFamily:
        return policy_family(self.family, self.size)

    def __len__(self) -> int:
        return len(self.indices)

    def params(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Weights ``(len, P)`` of kept policies ``rows`` (regenerated from the seed)."""
        return self.policy_family.init(self.seed, self.indices[rows])

    def save(self, path: str | os.PathLike) -> Path:
        """Write the recipe to ``path`` (``.npz``) atomically."""
        path = Path(path)
        meta = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("indices", "novelty", "family")}
        meta["family"] = self.family.to_json()
        arrays = {"meta": np.array(json.dumps({"format": _FORMAT, **meta})), "indices": self.indices,
                  "novelty": self.novelty}

        def write(tmp: str) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)

        atomic_write(path, write)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> PolicyDataset:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = parse_json(str(data["meta"]), f"{path}: dataset recipe")
                indices, scores = data["indices"], data["novelty"]
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path}: not a readable latent-envs dataset ({error})") from None
        if not isinstance(meta, dict) or meta.pop("format", None) != _FORMAT:
            raise ValueError(f"{path}: not a {_FORMAT} file")
        try:
            if not isinstance(meta.get("family"), (str, dict)) or not isinstance(meta.get("size"), str):
                raise ValueError("family and size must be names")
            dataset = cls(indices=indices, novelty=scores, **meta)
            check_recipe(dataset.n, dataset.keep, dataset.k)
            check_integer("seed", dataset.seed, 0, MAX_SEED)
            dataset.policy_family  # noqa: B018 - a ValueError for an unknown family or size
        except (TypeError, ValueError) as error:
            raise ValueError(f"{path}: malformed dataset recipe ({error})") from None
        if (indices.ndim != 1 or indices.dtype.kind not in "iu" or scores.shape != (dataset.n,)
                or scores.dtype.kind != "f" or (len(indices) and (indices.min() < 0 or indices.max() >= dataset.n))):
            raise ValueError(f"{path}: indices or scores do not match n = {dataset.n}")
        return dataset


def check_recipe(n: int, keep: float, k: int) -> None:
    """A ValueError unless ``n`` policies, a kept fraction ``keep`` and ``k`` neighbours make a dataset."""
    check_number("keep", keep, high=1.0)
    check_integer("k", k, 1, MAX_POLICIES)
    check_integer("n", n, k + 1, MAX_POLICIES + 1)


def generate_dataset(
    family: str | Family,
    size: str = "medium",
    n: int = 10_000,
    seed: int = 0,
    keep: float = 0.9,
    k: int = 15,
    progress: bool | None = None,
    states: np.ndarray | None = None,
    device: Device = "cpu",
) -> PolicyDataset:
    """Draw ``n`` random policies and keep the most novel fraction ``keep``.

    ``keep=0.9`` reads the paper's "10% novelty-based cut-down" as dropping the 10% least
    novel policies. Novelty is the mean Euclidean distance to the ``k`` nearest neighbours
    between the policies' actions on the probe ``states`` (default: the family's
    :meth:`~latent_envs.envs.family.Family.probe_states`; those of an env outside the catalogue come from
    :func:`~latent_envs.pretraining.probes.profile_env`), by exact kNN. ``device`` is where the
    policies' actions are computed; the kNN runs on the CPU.
    """
    check_recipe(n, keep, k)
    device = resolve_device(device)
    fam = policy_family(family, size)
    if states is None:
        states = fam.spec.probe_states()
    check_memory(f"the action signatures of {n:,} policies", n * len(states) * fam.action_dim * 4)
    timings = {}
    start = time.perf_counter()
    signatures = policy_signatures(fam, seed, 0, n, states, device)
    timings["generate"] = time.perf_counter() - start
    return select_novel(fam.spec, size, seed, keep, k, signatures, timings, progress)


#: policies regenerated at a time by :func:`policy_signatures`
SIGNATURE_BLOCK = 2048


def policy_signatures(fam: MLPPolicyFamily, seed: int, start: int, stop: int, states: np.ndarray,
                      device: Device = "cpu") -> np.ndarray:
    """``(stop - start, M * A)`` action signatures on ``states`` of policies ``start, ..., stop - 1``
    of ``seed``, regenerated block by block (the weights never all in memory), computed on ``device``."""
    signatures = np.empty((stop - start, len(states) * fam.action_dim), dtype=np.float32)
    for s in range(start, stop, SIGNATURE_BLOCK):
        idx = np.arange(s, min(s + SIGNATURE_BLOCK, stop))
        signatures[idx - start] = action_signatures(fam, fam.init(seed, idx), states, device=device)
    return signatures


def select_novel(family: str | Family, size: str, seed: int, keep: float, k: int, signatures: np.ndarray,
                 timings: dict[str, float], progress: bool | None = None) -> PolicyDataset:
    """The dataset of the ``n = len(signatures)`` policies of ``seed`` that keeps their most novel
    fraction ``keep`` (``k`` neighbours); the novelty filter's seconds are added to ``timings``."""
    n = len(signatures)
    start = time.perf_counter()
    scores = novelty(signatures, k, seed=seed, progress=progress).astype(np.float32)
    timings["novelty"] = time.perf_counter() - start
    count = max(1, int(round(keep * n)))
    kept = np.sort(np.argsort(-scores, kind="stable")[:count])
    return PolicyDataset(family, size, seed, n, keep, k, kept.astype(np.int64), scores, timings)
