"""Exact k-nearest-neighbour distances between action signatures, chunked and memory-bounded.

Brute force over ``n`` signatures of dimension ``D`` costs ``n^2 D``; this module prunes it
without giving up exactness. Each signature is embedded as ``[V^T (x - mu), |R (x - mu)|]``:
its coordinates on the top principal directions ``V`` and the norm of what they leave out
(``R = I - V V^T``). The embedded distance is a lower bound of the true one::

    |x - y|^2 = |V^T (x - y)|^2 + |R (x - y)|^2 >= |V^T (x - y)|^2 + (|R x| - |R y|)^2

For each point we take the ``L`` nearest under the bound, measure their true distances, and
keep the ``k`` smallest. If the (L+1)-th bound is at least the k-th true distance, no other
point can be nearer and the answer is certified; for the points that are not, every point
whose bound does not exclude it is measured. Bounds and distances are computed in float64, so that near-duplicate
signatures (saturated policies lie ~1e-3 apart at norms ~50) are ranked correctly.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

# working-set bytes of one block: small enough that a bound block stays in cache while topk reads it
# (this and rank 64 took the 100k filter of benchmarks/pretrain_speed.py from 132 s to 55 s)
_BLOCK_BYTES = 16 * 2**20


def _augment(e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(left, right)`` with ``left[i] . right[j] = |e_i - e_j|^2``: one matmul, no extra passes."""
    sq = (e * e).sum(1, keepdim=True)
    ones = torch.ones_like(sq)
    return torch.cat([e, sq, ones], 1), torch.cat([-2 * e, ones, sq], 1)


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
    left, right = _augment(emb)
    right_t = right.T.contiguous()
    block = max(1, _BLOCK_BYTES // (8 * n))
    values = torch.empty(len(rows), take, dtype=torch.float64)
    index = torch.empty(len(rows), take, dtype=torch.int64)
    for s in range(0, len(rows), block):
        r = rows[s : s + block]
        bound = left[r] @ right_t
        bound[torch.arange(len(r)), r] = float("inf")
        values[s : s + len(r)], index[s : s + len(r)] = torch.topk(bound, take, dim=1, largest=False)
    return values, index


def _true_sqdist(x64: torch.Tensor, sq: torch.Tensor, rows: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """Squared distances from ``x64[rows]`` to ``x64[cand]`` (``(r, L)`` indices), float64."""
    out = torch.empty(cand.shape, dtype=torch.float64)
    block = max(1, _BLOCK_BYTES // (8 * cand.shape[1] * x64.shape[1]))
    for s in range(0, len(rows), block):
        r, c = rows[s : s + block], cand[s : s + block]
        dots = torch.bmm(x64[c], x64[r].unsqueeze(2)).squeeze(2)
        out[s : s + block] = (sq[r].unsqueeze(1) + sq[c] - 2 * dots).clamp_min_(0)
    return out


def _resolve(x64: torch.Tensor, sq: torch.Tensor, emb: torch.Tensor, redo: torch.Tensor,
             best: torch.Tensor, index: torch.Tensor) -> None:
    """Exact answers for the uncertified rows, in place.

    A point ``j`` can be among the k nearest of ``i`` only if its bound is at most ``i``'s
    current k-th true distance (an upper bound of the true one). Uncertified rows sit in dense
    clusters of near-duplicates, so rows are ordered along the first principal direction and
    each block measures true distances to the union of its rows' admissible points only.
    """
    k = best.shape[1]
    left, right = _augment(emb)
    right_t = right.T.contiguous()
    redo = redo[torch.argsort(emb[redo, 0])]
    step = max(1, _BLOCK_BYTES // (8 * x64.shape[1]))
    for s in range(0, len(redo), 256):
        r = redo[s : s + 256]
        bound = left[r] @ right_t
        bound[torch.arange(len(r)), r] = float("inf")
        admissible = bound <= best[r, -1:] * (1 + 1e-9) + 1e-12
        union = torch.nonzero(admissible.any(0)).squeeze(1)
        true = torch.full((len(r), len(union)), float("inf"), dtype=torch.float64)
        for c in range(0, len(union), step):
            u = union[c : c + step]
            d = (sq[r].unsqueeze(1) + sq[u] - 2 * (x64[r] @ x64[u].T)).clamp_min_(0)
            true[:, c : c + step] = torch.where(admissible[:, u], d, float("inf"))
        best[r], order = torch.topk(true, k, dim=1, largest=False)
        index[r] = union[order]


def knn(signatures: np.ndarray, k: int, *, rank: int = 64, extra: int | None = None, seed: int = 0,
        progress: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``k`` nearest neighbours (self excluded) of each row of ``signatures`` (n, D).

    ``rank`` principal directions bound the search and ``k + extra`` candidates per point are
    measured exactly (defaults: 64 and ``k``); neither changes the result, only the time.
    Returns ``(distances (n, k) float64, indices (n, k) int64)``, each row ascending.
    """
    x = torch.from_numpy(np.ascontiguousarray(signatures, dtype=np.float32))
    n, dim = x.shape
    if not 0 < k < n:
        raise ValueError(f"k must be between 1 and n - 1 = {n - 1}, got {k}")
    if extra is not None and extra < 0:
        raise ValueError(f"extra must be >= 0, got {extra}")
    take = min(k + (k if extra is None else extra), n - 1)
    rows = torch.arange(n)
    with torch.inference_mode(), tqdm(total=2, desc="novelty kNN", leave=False,
                                      disable=(not progress) if progress is not None else None) as bar:
        rank = min(rank, n - 1)
        emb = _embed(x, rank, seed) if dim > rank + 1 else x.double()
        bounds, cand = _candidates(emb, rows, min(take + 1, n - 1))
        edge = bounds[:, take] if bounds.shape[1] > take else torch.full((n,), float("inf"), dtype=torch.float64)
        cand = cand[:, :take]
        x64 = x.double()  # n x D float64: 2.4 GB for 100,000 Mountain Car policies
        x64 -= x64.mean(0)  # distances are shift-invariant; centring keeps the expansion accurate
        sq = x64.square().sum(1)
        true = _true_sqdist(x64, sq, rows, cand)
        best, order = torch.topk(true, k, dim=1, largest=False)
        index = torch.gather(cand, 1, order)
        bar.update()
        redo = rows[edge < best[:, -1] * (1 - 1e-9)]
        bar.set_postfix(uncertified=len(redo))
        if len(redo):
            _resolve(x64, sq, emb, redo, best, index)
        bar.update()
    return best.sqrt().numpy(), index.numpy()


def novelty(signatures: np.ndarray, k: int = 15, **kwargs) -> np.ndarray:
    """Novelty score per row: the mean distance to its ``k`` nearest neighbours."""
    distances, _ = knn(signatures, k, **kwargs)
    return distances.mean(axis=1)
