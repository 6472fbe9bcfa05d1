"""Pre-training speed: the Mountain Car Medium 10k pipeline, training throughput, 100k novelty.

Run:  python benchmarks/pretrain_speed.py [--skip-100k]

Prints, in one run:
- the wall time of each stage of ``pretrain("mountaincar", "medium", n=10_000, latent_dim=2)``
  (generate signatures, novelty filter, 50 epochs of training) and their total, against the
  2-minute target;
- autoencoder training throughput in policy-state pairs per second (batch 64 x 1000 states);
- novelty filtering of 100,000 Medium Mountain Car policies (exact kNN, k = 15) against a
  brute-force float64 reference timed on a 10,000-row slice and extrapolated (n^2).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

import latent_envs
from latent_envs.pretraining.novelty import knn
from latent_envs.pretraining.pretrain import pretrain
from latent_envs.pretraining.probes import action_signatures, probe_states


def brute_force_seconds(signatures: np.ndarray, k: int) -> float:
    x = torch.from_numpy(signatures).double()
    sq = (x * x).sum(1)
    start = time.perf_counter()
    for s in range(0, len(x), 1024):
        d = (sq[s : s + 1024, None] + sq[None] - 2 * x[s : s + 1024] @ x.T).clamp_min_(0)
        d[torch.arange(len(d)), torch.arange(s, s + len(d))] = float("inf")
        torch.topk(d, k, dim=1, largest=False)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--skip-100k", action="store_true", help="skip the 100,000-policy novelty filter")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        decoder = pretrain("mountaincar", "medium", 10_000, latent_dim=2, seed=0, out=out, progress=False)
        total = time.perf_counter() - start
    t = decoder.card["timings_s"]
    steps = len(range(0, 7200, 64)) * 50  # 80% of the 9,000 kept policies, batch 64, 50 epochs
    pairs = steps * 64 * 1000
    print(f"pipeline (10k Medium, 2D, 50 epochs): generate {t['generate']:.1f} s, novelty {t['novelty']:.1f} s, "
          f"train {t['train_this_run']:.1f} s, total {total:.1f} s (target <= 120 s)")
    print(f"training throughput: {pairs / t['train_this_run']:,.0f} policy-state pairs/s "
          f"({steps} steps of 64 policies x 1000 states)")
    if args.skip_100k:
        return
    family = latent_envs.policy_family("mountaincar", "medium")
    states = probe_states("mountaincar")
    start = time.perf_counter()
    signatures = np.concatenate([action_signatures(family, family.init(0, range(s, s + 5000)), states)
                                 for s in range(0, 100_000, 5000)])
    print(f"100k signatures ({signatures.shape[1]} actions each): {time.perf_counter() - start:.1f} s")
    start = time.perf_counter()
    knn(signatures, 15)
    ours = time.perf_counter() - start
    brute = brute_force_seconds(signatures[:10_000], 15) * 100
    print(f"novelty filter, 100k: exact pruned kNN {ours:.1f} s vs brute force float64 ~{brute:.0f} s "
          f"(extrapolated from 10k rows x 10k), target <= 120 s")


if __name__ == "__main__":
    main()
