"""Latent optimization with the package's defaults on every latent task, over seeds.

Each run is ``latent-envs optimize <latent id> --seed S`` (bundled decoder, default algorithm and
budget, 100 final episodes) in ``OUT/<task>/seed<S>/``; a finished run (its ``summary.json``) is
read, not run again, so the benchmark resumes where it stopped. A solution is scored by its
**normalised return**, ``(R - lb_D) / (ub_D - lb_D)`` with the bundled decoder's dataset bounds
(its card's ``recovery.bounds``); beside it, the decoder's own recovery (the best code of its grid).

    python benchmarks/defaults.py [--tasks ID ...] [--seeds 10] [--warm-start N] [--out runs/defaults]
    python benchmarks/defaults.py --table          # only read finished runs
    python benchmarks/defaults.py --tasks Pendulum-v1 --decoder runs/pendulum   # any env, its decoder
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import latent_envs
from latent_envs.optimize import optimize

TARGET = 0.9  #: normalised return a run must reach


def bounds(task: str, decoder: str | None) -> tuple[float, float, float]:
    """``(lb_D, ub_D, recovery)`` of ``task`` in the card of ``decoder`` (default: its bundled one)."""
    if decoder is None:
        decoder, task = gym.spec(task).kwargs["decoder"], latent_envs.find_task(gym.spec(task).kwargs["env"]).id
    lb, ub, _, recovery = latent_envs.load_decoder(decoder).card["recovery"]["bounds"][task]
    return lb, ub, recovery


def run(task: str, decoder: str | None, seed: int, out: Path, warm_start: int, read_only: bool) -> float | None:
    """The final mean return of one run: read if finished, else run (None if ``read_only``)."""
    summary = out / "summary.json"
    if summary.exists():
        return json.loads(summary.read_text())["final_return_mean"]
    if read_only:
        return None
    result = optimize(task, decoder, seed=seed, out=out, final_episodes=100, progress=False, overwrite=True,
                      warm_start=warm_start)
    return result.final_return


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=latent_envs.list_tasks(latent=True),
                        help="latent ids (default: all), or Gymnasium ids of --decoder")
    parser.add_argument("--decoder", help="a decoder made by pretrain --env, for Gymnasium ids")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--warm-start", type=int, default=0, help="optimize --warm-start N")
    parser.add_argument("--out", default="runs/defaults", help="one folder per task and seed")
    parser.add_argument("--table", action="store_true", help="read finished runs only")
    args = parser.parse_args()
    torch.set_num_threads(1)
    root = Path(args.out) / (f"warm{args.warm_start}" if args.warm_start else "default")
    print(f"| latent task | seeds | normalised return | seeds >= {TARGET} | decoder recovery |")
    print("|---|---:|---:|---:|---:|")
    for task in args.tasks:
        lb, ub, recovery = bounds(task, args.decoder)
        name = task.removeprefix("latent_envs/").removesuffix("-v0")
        finals = [run(task, args.decoder, s, root / name / f"seed{s}", args.warm_start, args.table)
                  for s in range(args.seeds)]
        scores = np.array([(r - lb) / (ub - lb) for r in finals if r is not None])
        shown = f"{scores.mean():.2f} +- {scores.std():.2f}" if scores.size else "-"
        print(f"| `{name}` | {scores.size}/{args.seeds} | {shown} | {(scores >= TARGET).sum()} | {recovery:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
