"""The quick trial (``latent-envs optimize``, the default search of Mountain Car standard) against
the paper's Latent PGPE of the same task (``--settings paper``), whole commands, timed side by side.

Each round runs both, one after the other, each as a user would: a fresh process, imports
included. It prints each command's wall time per round, its env steps and its final return, and
the time ``python -c "import latent_envs.cli, cma"`` takes (what every command pays first).

    python benchmarks/quick_trial.py [--rounds 3] [--seed 0] [--out runs/quick-trial]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = {"default": [], "paper": ["--settings", "paper"]}  # each run's folder under --out, its arguments


def timed(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/quick-trial"))
    args = parser.parse_args()

    cli = [sys.executable, "-m", "latent_envs.cli", "optimize", "--quiet", "--overwrite", "--seed", str(args.seed)]
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    imports = []
    for _ in range(args.rounds):
        imports.append(timed([sys.executable, "-c", "import latent_envs.cli, cma"]))
        for name, extra in COMMANDS.items():
            times[name].append(timed([*cli, *extra, "--out", str(args.out / name)]))

    print("| command | wall time per round (s) | env steps | return over 100 episodes |")
    print("|---|---|---:|---|")
    for name, extra in COMMANDS.items():
        summary = json.loads((args.out / name / "summary.json").read_text())
        walls = ", ".join(f"{t:.1f}" for t in times[name])
        command = " ".join(["latent-envs optimize", *extra])
        print(f"| `{command}` | {walls} | {summary['env_steps']:,} | "
              f"{summary['final_return_mean']:.2f} ± {summary['final_return_std']:.2f} |")
    print(f"\n`import latent_envs.cli, cma` alone: {', '.join(f'{t:.1f}' for t in imports)} s")


if __name__ == "__main__":
    main()
