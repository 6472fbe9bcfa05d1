"""Copies of Mountain Car standard's Latent PGPE (``latent-envs optimize --settings paper``) run
together against one alone.

Users run seeds side by side: each copy should take about its fair share of the cores, not
spin threads against the others. This starts one copy alone, then ``--copies`` copies at once
(each its own process and output folder, the same seed), and prints the wall times, their
ratio (fair on 2 cores with 4 copies: about 2) and whether every copy found the same solution.

    python benchmarks/parallel_trials.py [--copies 4] [--out runs/parallel-trials]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path


def run(copies: int, out: Path) -> tuple[float, list[dict]]:
    """Start ``copies`` searches at once; return the wall time until the last ends and their summaries."""
    folders = [out / f"copy{i}" for i in range(copies)]
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)
    start = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "latent_envs.cli", "optimize", "--settings", "paper", "--quiet",
                              "--out", str(f)],
                              stdout=subprocess.DEVNULL) for f in folders]
    codes = [p.wait() for p in procs]
    elapsed = time.perf_counter() - start
    if any(codes):
        raise SystemExit(f"a search failed (exit codes {codes})")
    return elapsed, [json.loads((f / "summary.json").read_text()) for f in folders]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=4, help="copies run together")
    parser.add_argument("--out", type=Path, default=Path("runs/parallel-trials"), help="scratch folder")
    args = parser.parse_args()
    alone, (reference,) = run(1, args.out / "alone")
    together, summaries = run(args.copies, args.out / "together")
    same = all(s["latent_code"] == reference["latent_code"] and s["final_return_mean"] == reference["final_return_mean"]
               for s in summaries)
    print(f"one search alone: {alone:.1f} s; {args.copies} together: {together:.1f} s "
          f"({together / alone:.2f}x for {args.copies}x the work); identical results: {same}")


if __name__ == "__main__":
    main()
