"""Memory and time of evaluating Large policies from a memmap, beside the same policies in memory
(Linux: reads /proc).

Writes ``--n`` random Large Mountain Car policies to a ``.npy`` file (once; reused after), opens
it with ``mmap_mode="r"`` and evaluates them on one task, printing the process's peak resident
memory (VmHWM) before and after the call, the engine's chunk of weights for comparison, and the
seconds spent reading policies from the file. It then loads the same policies into memory and
evaluates them again: the difference in time is what reading from the file costs. Episodes that
run to the 999-step time limit end together, a chunk of slots at a time; the progress bar moves
in those steps.

    python benchmarks/memory.py [--n 2000] [--file runs/memory/large.npy]
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import numpy as np

import latent_envs
from latent_envs.rollout import engine
from latent_envs.rollout.engine import _CHUNK_BYTES

TASK = "MountainCarStandard-v0"


def peak_mib() -> float:
    return int(re.search(r"VmHWM:\s+(\d+)", Path("/proc/self/status").read_text()).group(1)) / 1024


def timed_reads() -> list[float]:
    """Seconds of every policy read the engine makes from now on (appended to the list returned)."""
    spent: list[float] = []
    read = engine.read_rows

    def timed(policies: np.ndarray, rows: np.ndarray | slice) -> np.ndarray:
        start = time.perf_counter()
        out = read(policies, rows)
        spent.append(time.perf_counter() - start)
        return out

    engine.read_rows = timed
    return spent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="Large Mountain Car policies")
    parser.add_argument("--file", type=Path, default=Path("runs/memory/large.npy"), help="the policies' file")
    args = parser.parse_args()
    family = latent_envs.policy_family("mountaincar", "large")
    shape = (args.n, family.num_params)
    if not args.file.exists() or np.load(args.file, mmap_mode="r").shape != shape:
        args.file.parent.mkdir(parents=True, exist_ok=True)
        out = np.lib.format.open_memmap(args.file, mode="w+", dtype=np.float32, shape=shape)
        for start in range(0, args.n, 100):
            out[start : start + 100] = family.init(0, range(start, min(args.n, start + 100)))
        out.flush()
        print(f"wrote {args.file}; run again for a process that has not touched it")
        return
    policies = np.load(args.file, mmap_mode="r")
    chunk = min(args.n, _CHUNK_BYTES // (4 * family.num_params))
    print(f"{args.n:,} Large policies ({policies.nbytes / 2**20:,.0f} MiB on disk), {TASK}, chunks of "
          f"{chunk:,} slots ({chunk * family.num_params * 4 / 2**20:,.0f} MiB of weights)")
    reads = timed_reads()
    before, start = peak_mib(), time.perf_counter()
    mapped = latent_envs.evaluate(TASK, policies, progress=False)
    seconds = time.perf_counter() - start
    at_limit = (mapped.lengths[TASK] == 999).mean()
    print(f"  memmap:    {seconds:6.0f} s, {args.n / seconds:5.1f} episodes/s; {sum(reads):5.1f} s in "
          f"{len(reads):,} reads; peak resident {peak_mib():,.0f} MiB ({before:,.0f} MiB before the call); "
          f"{at_limit:.0%} of episodes run to the time limit")
    in_memory = np.array(policies)
    reads.clear()
    start = time.perf_counter()
    loaded = latent_envs.evaluate(TASK, in_memory, progress=False)
    seconds = time.perf_counter() - start
    same = np.array_equal(loaded.returns[TASK], mapped.returns[TASK])
    print(f"  in memory: {seconds:6.0f} s, {args.n / seconds:5.1f} episodes/s; {sum(reads):5.1f} s in "
          f"{len(reads):,} reads; returns {'equal' if same else 'DIFFER'}")


if __name__ == "__main__":
    main()
