"""Latent PGPE with the paper's settings on given decoders: how well each latent space optimizes.

Run:  python benchmarks/latent_pgpe_by_decoder.py DECODER [DECODER ...] [--task MountainCarStandard-v0]
          [--seeds 0 1 ... 9] [--json OUT.json]

Each DECODER (a bundled name or a ``pretrain`` output folder) is searched by ``latent_envs.optimize``
with PGPE once per seed (the family's paper settings, as ``latent-pgpe`` of ``benchmarks/compare.py`` does
for the bundled decoder); the solution is scored on 100 fresh episodes. Prints, per decoder and over all of
them, for Mountain Car tasks the success rate (mean return >= 90) and the share of runs whose solution
reaches the goal at all (mean return > 0), and for every task the mean and median final return and the env steps used.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from latent_envs._io import atomic_write  # noqa: E402
from latent_envs.optim.optimize import optimize  # noqa: E402

SUCCESS = 90.0


def summary(label: str, finals: np.ndarray, steps: list[int], mountain_car: bool) -> str:
    rates = (f"{np.mean(finals >= SUCCESS):>9.0%}{np.mean(finals > 0):>8.0%}" if mountain_car else f"{'-':>9}{'-':>8}")
    return (f"{label:<60}{len(finals):>5}{rates}{f'{finals.mean():.2f} +- {finals.std():.2f}':>18}"
            f"{np.median(finals):>9.2f}{np.mean(steps):>12,.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("decoders", nargs="+")
    parser.add_argument("--task", default="MountainCarStandard-v0")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--json", help="write every run's final return and env steps here")
    args = parser.parse_args()
    mountain_car = args.task.startswith("MountainCar")
    print(f"{'decoder':<60}{'runs':>5}{'success':>9}{'goal':>8}{'final return':>18}{'median':>9}{'env steps':>12}")
    results: dict[str, dict[str, list]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for decoder in args.decoders:
            finals, steps = [], []
            for seed in args.seeds:
                run = optimize(f"latent_envs/Latent{args.task}", decoder, seed=seed, settings="paper",
                               out=Path(scratch) / f"{len(results)}-{seed}", curve_episodes=0, progress=False)
                finals.append(float(np.mean(run.final_returns)))
                steps.append(int(run.env_steps))
            results[decoder] = {"seeds": args.seeds, "final_returns": finals, "env_steps": steps}
            print(summary(decoder, np.array(finals), steps, mountain_car), flush=True)
    if len(results) > 1:
        every = np.concatenate([r["final_returns"] for r in results.values()])
        print(summary("all of them", every, [s for r in results.values() for s in r["env_steps"]], mountain_car))
    if args.json:
        atomic_write(args.json, lambda tmp: Path(tmp).write_text(json.dumps(results, indent=1)))


if __name__ == "__main__":
    main()
