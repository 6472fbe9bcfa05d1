"""The autoencoder's learning rate on MuJoCo families: the paper's 1e-4 against 1e-3.

    python benchmarks/learning_rate.py                        # HalfCheetah and Hopper, k = 8
    python benchmarks/learning_rate.py --family halfcheetah --k 5 8 16 --lr 1e-4 1e-3

For each family, latent dimension and learning rate, the package's ``pretrain`` (10k Medium
policies, seed 0, 50 epochs, every other setting the paper's) runs in
``runs/learning_rate/<family>-<k>d-lr<lr>/`` (resumable; the dataset of a family is generated
once and shared). Each decoder is then scored as the bundled ones are: performance recovery on
10,000 uniform codes of its min-max latent box, one episode each (seed 0), against the dataset's
returns. Alongside, how state-dependent the decoded policies are: the standard deviation of
their actions over the family's probe states, next to the dataset policies' (a decoder whose
policies act the same in every state holds open-loop torques, not gaits). Results accumulate
in ``runs/learning_rate/results.json``; the table compares the rates side by side.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from latent_envs._io import atomic_write
from latent_envs.latent.decoder import Decoder
from latent_envs.pretraining.autoencoder import TrainConfig
from latent_envs.pretraining.dataset import PolicyDataset
from latent_envs.pretraining.latent_space import dataset_returns, evaluate_latent, latent_grid
from latent_envs.pretraining.pretrain import pretrain
from latent_envs.pretraining.probes import probe_states

OUT = Path(__file__).resolve().parents[1] / "runs" / "learning_rate"


def action_spread(decoder_or_dataset: Decoder | PolicyDataset, family: str, count: int = 256) -> float:
    """Mean over policies and action dimensions of the actions' std over the probe states."""
    if isinstance(decoder_or_dataset, Decoder):
        params = decoder_or_dataset.decode(latent_grid(decoder_or_dataset)[:count])
        fam = decoder_or_dataset.family
    else:
        params, fam = decoder_or_dataset.params(np.arange(count)), decoder_or_dataset.policy_family
    with torch.inference_mode():
        actions = fam.actions(torch.from_numpy(params), torch.from_numpy(np.array(probe_states(family))))
    return float(actions.std(dim=1).mean())


def run_one(family: str, k: int, lr: float) -> dict:
    out = OUT / f"{family}-{k}d-lr{lr:g}"
    out.mkdir(parents=True, exist_ok=True)
    shared = OUT / f"dataset-{family}.npz"
    if shared.exists() and not (out / "dataset.npz").exists():
        atomic_write(out / "dataset.npz", lambda tmp: shutil.copyfile(shared, tmp))
    start = time.perf_counter()
    decoder = pretrain(family, "medium", 10_000, k, 0, out, config=TrainConfig(lr=lr), progress=True)
    train_s = time.perf_counter() - start
    if not shared.exists():
        atomic_write(shared, lambda tmp: shutil.copyfile(out / "dataset.npz", tmp))
    dataset = PolicyDataset.load(out / "dataset.npz")
    scores = dataset_returns(dataset, seed=0, cache=OUT / f"returns-{family}.npz")
    result = evaluate_latent(decoder, dataset, seed=0, dataset_scores=scores, progress=True)
    return {"family": family, "k": k, "lr": lr, "losses": decoder.card["losses"], "train_s": train_s,
            "recovery": result.recovery(), "bounds": result.bounds(),
            "action_spread": {"decoded": action_spread(decoder, family), "dataset": action_spread(dataset, family)}}


def table(results: list[dict]) -> str:
    lines = [
        "| family | k | lr | train / hold-out loss | action std over states (decoded / dataset) | recovery per task |",
        "|---|---:|---:|---|---|---|",
    ]
    for r in sorted(results, key=lambda r: (r["family"], r["k"], r["lr"])):
        rec = ", ".join(f"{t.removesuffix('-v0')} {v:.2f}" for t, v in r["recovery"].items())
        spread = r["action_spread"]
        lines.append(
            f"| {r['family']} | {r['k']} | {r['lr']:g} | {r['losses']['train']:.3f} / {r['losses']['holdout']:.3f} "
            f"| {spread['decoded']:.3f} / {spread['dataset']:.3f} | {rec} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--family", nargs="+", default=["halfcheetah", "hopper"])
    parser.add_argument("--k", nargs="+", type=int, default=[8])
    parser.add_argument("--lr", nargs="+", type=float, default=[1e-4, 1e-3])
    parser.add_argument("--table", action="store_true", help="print the finished runs only")
    parser.add_argument("--results", type=Path, default=OUT / "results.json",
                        help="the runs' results (default %(default)s; the kept ones: "
                        "benchmarks/results/learning_rate_results.json)")
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    path = args.results
    results = json.loads(path.read_text()) if path.exists() else []
    if not args.table:
        for family in args.family:
            for k in args.k:
                for lr in args.lr:
                    if any((r["family"], r["k"], r["lr"]) == (family, k, lr) for r in results):
                        continue
                    results.append(run_one(family, k, lr))
                    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(results, indent=1)))
                    print(table(results), flush=True)
    print(table(results))


if __name__ == "__main__":
    main()
