"""Mountain Car, Medium policies, 10k dataset, k = 1, 2, 3, seeds 0-2: recovery vs the paper.

Run:  python benchmarks/paper_table.py [--lr 1e-4] [--out runs/paper-lr0.0001] [--epochs 50] [--keep 0.9]

Each configuration is trained with ``latent_envs.pretrain`` (resumable: rerun to continue) and
evaluated with every latent-box reading, on its last-epoch decoder and on its best hold-out
decoder. Results accumulate in OUT/results.json (one entry per finished run); the script
prints the recovery table (mean +- std over seeds; dataset bounds averaged over the seeds, as
the paper's appendix) beside the paper's Table 1/3 values, and the wall time of each stage.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from latent_envs._io import atomic_write
from latent_envs.envs.catalogue import load_family
from latent_envs.latent.decoder import BOXES, Decoder
from latent_envs.pretraining.autoencoder import TrainConfig
from latent_envs.pretraining.dataset import PolicyDataset
from latent_envs.pretraining.latent_space import evaluate_latent, recovery
from latent_envs.pretraining.pretrain import pretrain

TASKS = ["MountainCarStandard-v0", "MountainCarLeft-v0", "MountainCarSpeed-v0", "MountainCarHeight-v0"]
PAPER = {  # Table 1 / Table 3, Medium policies, 10k dataset: 1D, 2D, 3D
    "MountainCarStandard-v0": (0.83, 1.01, 1.02),
    "MountainCarLeft-v0": (0.95, 1.01, 1.01),
    "MountainCarSpeed-v0": (0.25, 0.84, 0.84),
    "MountainCarHeight-v0": (0.36, 0.71, 0.78),
}


def run_one(out: Path, k: int, seed: int, epochs: int, keep: float, lr: float) -> dict:
    start = time.perf_counter()
    decoder = pretrain("mountaincar", "medium", 10_000, latent_dim=k, seed=seed, out=out, keep=keep,
                       config=TrainConfig(epochs=epochs, lr=lr), progress=False)
    wall = time.perf_counter() - start
    dataset = PolicyDataset.load(out / "dataset.npz")
    entry = {
        "k": k,
        "seed": seed,
        "keep": keep,
        "lr": lr,
        "epochs": epochs,
        "timings_s": dict(decoder.card["timings_s"]),
        "pipeline_wall_s": wall,
        "history": decoder.card["history"],
        "evaluations": {},
    }
    for name, dec in (("last", decoder), ("best", Decoder.load(out / "best"))):
        for box in BOXES if name == "last" else ("minmax",):
            t = time.perf_counter()
            result = evaluate_latent(dec, dataset, box=box, progress=False)
            entry["evaluations"][f"{name}/{box}"] = {
                "bounds": result.bounds(),
                "seconds": time.perf_counter() - t,
                "best_epoch": dec.card["epoch"],
            }
    return entry


def table(results: list[dict], key: str) -> list[str]:
    lines = ["| task | 1D | 2D | 3D | paper 1D / 2D / 3D |", "|---|---|---|---|---|"]
    for task in TASKS:
        cells = []
        for k in (1, 2, 3):
            runs = [r["evaluations"][key]["bounds"][task] for r in results if r["k"] == k and key in r["evaluations"]]
            if not runs:
                cells.append("–")
                continue
            lb, ub = np.mean([b[0] for b in runs]), np.mean([b[1] for b in runs])
            rec = [recovery(b[2], lb, ub) for b in runs]
            cells.append(f"{np.mean(rec):.2f} ± {np.std(rec):.2f} (n={len(rec)})")
        lines.append(
            f"| {task.removeprefix('MountainCar').removesuffix('-v0').lower()} | "
            + " | ".join(cells)
            + " | "
            + " / ".join(f"{v:.2f}" for v in PAPER[task])
            + " |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="results folder (default: runs/paper-lr<LR>)")
    parser.add_argument("--epochs", type=int, default=50)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--dims", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument(
        "--keep",
        type=float,
        default=0.9,
        help="novelty fraction kept (0.9: drop the least novel 10%%; 0.1: keep the top 10%%)",
    )
    parser.add_argument(
        "--lr",
        type=float,
        default=load_family("mountaincar").autoencoder_lr,
        help="autoencoder learning rate (default: the catalogue's, the paper's 1e-4)",
    )
    args = parser.parse_args()
    root = Path(args.out or f"runs/paper-lr{args.lr:g}")
    store = root / "results.json"
    results = json.loads(store.read_text()) if store.exists() else []
    # an entry older than a field ran at ``before`` (epochs: as many as its history has)
    for name, before in (("keep", 0.9), ("lr", 1e-4), ("epochs", None)):
        other = {r.get(name, len(r["history"]) if name == "epochs" else before) for r in results} - {
            getattr(args, name)}
        if other:
            parser.error(
                f"{store} holds runs with {name}={sorted(other)}, not {getattr(args, name)}: use another --out"
            )
    for k in args.dims:
        for seed in args.seeds:
            if any(r["k"] == k and r["seed"] == seed for r in results):
                continue
            entry = run_one(root / f"mc-medium-10k-{k}d-s{seed}", k, seed, args.epochs, args.keep, args.lr)
            results.append(entry)
            atomic_write(store, lambda tmp: Path(tmp).write_text(json.dumps(results, indent=1)))
            t = entry["timings_s"]
            print(
                f"k={k} seed={seed}: generate {t['generate']:.1f} s, novelty {t['novelty']:.1f} s, "
                f"train {t['train_this_run']:.1f} s, pipeline {entry['pipeline_wall_s']:.1f} s",
                flush=True,
            )
    for key in ["last/minmax", "last/tukey", "last/iqr", "best/minmax"]:
        print(f"\nRecovery, {key.replace('/', ' decoder, box ')}:")
        print("\n".join(table(results, key)))


if __name__ == "__main__":
    main()
