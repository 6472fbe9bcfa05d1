"""Exact k-nearest-neighbour distances between action signatures, chunked and memory-bounded.

Brute force over ``n`` signatures of dimension ``D`` costs ``n^2 D``; this module prunes it
without giving up exactness. Each signature is embedded as ``[V^T (x - mu), |R (x - mu)|]``:
its coordinates on the top principal directions ``V`` and the norm of what they leave out
(``R = I - V V^T``). The embedded distance is a lower bound of the true one::

    |x - y|^2 = |V^T (x - y)|^2 + |R (x - y)|^2 >= |V^T (x - y)|^2 + (|R x| - |R y|)^2

For each point we take the ``L`` nearest under the bound, measure their true distances, and
keep the ``k`` smallest. If the (L+1)-th bound is at least the k-th true distance, no other
point can be nearer and the answer is certified; the points that are not are searched again
by brute force. Bounds and distances are computed in float64, so that near-duplicate
signatures (saturated policies lie ~1e-3 apart at norms ~50) are ranked correctly.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

_BLOCK_BYTES = 128 * 2**20


def _sqdist(a: torch.Tensor, b: torch.Tensor, b_sq: torch.Tensor) -> torch.Tensor:
    return ((a * a).sum(1, keepdim=True) + b_sq - 2.0 * (a @ b.T)).clamp_min_(0.0)


def _embed(x: torch.Tensor, rank: int, seed: int) -> torch.Tensor:
    """float64 ``[V^T (x - mu), |R (x - mu)|]`` (n, rank + 1), V from a randomized SVD."""
    n = len(x)
    gen = torch.Generator().manual_seed(seed)
    sample = x[torch.randperm(n, generator=gen)[: min(n, 20_000)]].double()
    mu = sample.mean(0)
    with torch.random.fork_rng():  # svd_lowrank draws from the global generator: seed it locally
        torch.manual_seed(seed)
        _, _, v = torch.svd_lowrank(sample - mu, q=rank, niter=4)
    emb = torch.empty(n, rank + 1, dtype=torch.float64)
    step = max(1, _BLOCK_BYTES // (8 * x.shape[1]))
    for s in range(0, n, step):
        c = x[s : s + step].double() - mu
        proj = c @ v
        emb[s : s + step, :rank] = proj
        emb[s : s + step, rank] = ((c * c).sum(1) - (proj * proj).sum(1)).clamp_min(0).sqrt()
    return emb


def _candidates(emb: torch.Tensor, rows: torch.Tensor, take: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``take`` smallest bounds from each of ``rows`` to all points (self excluded)."""
    n = len(emb)
    emb_sq = (emb * emb).sum(1)
    block = max(1, _BLOCK_BYTES // (8 * n))
    values = torch.empty(len(rows), take, dtype=torch.float64)
    index = torch.empty(len(rows), take, dtype=torch.int64)
    for s in range(0, len(rows), block):
        r = rows[s : s + block]
        bound = _sqdist(emb[r], emb, emb_sq)
        bound[torch.arange(len(r)), r] = float("inf")
        values[s : s + len(r)], index[s : s + len(r)] = torch.topk(bound, take, dim=1, largest=False)
    return values, index


def _true_sqdist(x: torch.Tensor, sq: torch.Tensor, rows: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """Squared distances (float64) from ``x[rows]`` to ``x[cand]`` (``(r, L)`` indices);
    ``sq`` holds the float64 squared norms of ``x``."""
    out = torch.empty(cand.shape, dtype=torch.float64)
    block = max(1, _BLOCK_BYTES // (8 * cand.shape[1] * x.shape[1]))
    for s in range(0, len(rows), block):
        r, c = rows[s : s + block], cand[s : s + block]
        dots = torch.bmm(x[c].double(), x[r].double().unsqueeze(2)).squeeze(2)
        out[s : s + block] = (sq[r].unsqueeze(1) + sq[c] - 2 * dots).clamp_min_(0)
    return out


def knn(signatures: np.ndarray, k: int, *, rank: int = 32, extra: int | None = None, seed: int = 0,
        progress: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``k`` nearest neighbours (self excluded) of each row of ``signatures`` (n, D).

    ``rank`` principal directions bound the search and ``k + extra`` candidates per point are
    measured exactly (defaults: 32 and ``k``); neither changes the result, only the time.
    Returns ``(distances (n, k) float64, indices (n, k) int64)``, each row ascending.
    """
    x = torch.from_numpy(np.ascontiguousarray(signatures, dtype=np.float32))
    n, dim = x.shape
    if not 0 < k < n:
        raise ValueError(f"k must be between 1 and n - 1 = {n - 1}, got {k}")
    take = min(k + (k if extra is None else extra), n - 1)
    rows = torch.arange(n)
    with torch.inference_mode(), tqdm(total=2, desc="novelty kNN", leave=False,
                                      disable=(not progress) if progress is not None else None) as bar:
        rank = min(rank, n - 1)
        emb = _embed(x, rank, seed) if dim > rank + 1 else x.double()
        bounds, cand = _candidates(emb, rows, min(take + 1, n - 1))
        edge = bounds[:, take] if bounds.shape[1] > take else torch.full((n,), float("inf"), dtype=torch.float64)
        cand = cand[:, :take]
        sq = x.double().square().sum(1)
        true = _true_sqdist(x, sq, rows, cand)
        best, order = torch.topk(true, k, dim=1, largest=False)
        index = torch.gather(cand, 1, order)
        bar.update()
        redo = rows[edge < best[:, -1] * (1 - 1e-9)]
        bar.set_postfix(uncertified=len(redo))
        if len(redo):  # brute force: the bound is the distance itself
            _, cand = _candidates(x.double(), redo, take)
            true = _true_sqdist(x, sq, redo, cand)
            best[redo], order = torch.topk(true, k, dim=1, largest=False)
            index[redo] = torch.gather(cand, 1, order)
        bar.update()
    return best.sqrt().numpy(), index.numpy()


def novelty(signatures: np.ndarray, k: int = 15, **kwargs) -> np.ndarray:
    """Novelty score per row: the mean distance to its ``k`` nearest neighbours."""
    distances, _ = knn(signatures, k, **kwargs)
    return distances.mean(axis=1)
