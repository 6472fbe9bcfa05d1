"""Latent optimization with the package's defaults on every latent task, over seeds, on Ray.

Each run is ``latent-envs optimize <latent id> --seed S`` (bundled decoder, default algorithm and
budget, 100 final episodes), one Ray task of a :func:`latent_envs.distributed.run_grid` grid in
``OUT/<variant>/``; finished runs are read, not run again, so the benchmark resumes where it
stopped. A solution is scored by its **normalised return**, ``(R - lb_D) / (ub_D - lb_D)`` with
the decoder's dataset bounds (its card's ``recovery.bounds``); beside it, the decoder's own
recovery (the best code of its grid).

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

import latent_envs
from latent_envs.distributed import GridRun, run_grid

TARGET = 0.9  #: normalised return a run must reach


def bounds(task: str, decoder: str | None) -> tuple[float, float, float]:
    """``(lb_D, ub_D, recovery)`` of ``task`` in the card of ``decoder`` (default: its bundled one)."""
    if decoder is None:
        decoder, task = gym.spec(task).kwargs["decoder"], latent_envs.find_task(gym.spec(task).kwargs["env"]).id
    lb, ub, _, recovery = latent_envs.load_decoder(decoder).card["recovery"]["bounds"][task]
    return lb, ub, recovery


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=latent_envs.list_tasks(latent=True),
                        help="latent ids (default: all), or Gymnasium ids of --decoder")
    parser.add_argument("--decoder", help="a decoder made by pretrain --env, for Gymnasium ids")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--warm-start", type=int, default=0, help="optimize --warm-start N")
    parser.add_argument("--out", default="runs/defaults", help="one grid folder per variant")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default all)")
    parser.add_argument("--table", action="store_true", help="read finished runs only")
    args = parser.parse_args()
    root = Path(args.out) / (f"warm{args.warm_start}" if args.warm_start else "default")
    runs = {task: [GridRun(task, "pgpe", s, decoder=args.decoder, warm_start=args.warm_start)
                   for s in range(args.seeds)] for task in args.tasks}
    if not args.table:
        run_grid([r for rs in runs.values() for r in rs], root, num_cpus=args.num_cpus)
    print(f"| latent task | seeds | normalised return | seeds >= {TARGET} | decoder recovery |")
    print("|---|---:|---:|---:|---:|")
    for task, task_runs in runs.items():
        lb, ub, recovery = bounds(task, args.decoder)
        summaries = [root / run.name / "summary.json" for run in task_runs]
        finals = [json.loads(path.read_text())["final_return_mean"] for path in summaries if path.exists()]
        scores = (np.array(finals) - lb) / (ub - lb)
        shown = f"{scores.mean():.2f} +- {scores.std():.2f}" if scores.size else "-"
        name = task.removeprefix("latent_envs/").removesuffix("-v0")
        print(f"| `{name}` | {scores.size}/{args.seeds} | {shown} | {(scores >= TARGET).sum()} | {recovery:.2f} |")


if __name__ == "__main__":
    main()
