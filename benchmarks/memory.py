"""Peak resident memory of evaluating Large policies from a memmap (Linux: reads /proc).

Writes ``--n`` random Large Mountain Car policies to a ``.npy`` file (once; reused after), opens
it with ``mmap_mode="r"`` and evaluates them on one task, printing the process's peak resident
memory (VmHWM) before and after the call and the engine's chunk of weights for comparison.

    python benchmarks/memory.py [--n 2000] [--file runs/memory/large.npy]
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import numpy as np

import latent_envs
from latent_envs.engine import _CHUNK_BYTES


def peak_mib() -> float:
    return int(re.search(r"VmHWM:\s+(\d+)", Path("/proc/self/status").read_text()).group(1)) / 1024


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
    before, start = peak_mib(), time.perf_counter()
    result = latent_envs.evaluate("MountainCarStandard-v0", policies, progress=False)
    chunk = min(args.n, _CHUNK_BYTES // (4 * family.num_params)) * family.num_params * 4 / 2**20
    seconds, mean = time.perf_counter() - start, result.returns["MountainCarStandard-v0"].mean()
    print(f"{args.n:,} Large policies ({policies.nbytes / 2**20:,.0f} MiB on disk) in {seconds:.0f} s: peak resident "
          f"{peak_mib():,.0f} MiB, {before:,.0f} MiB before the call; a chunk's weights {chunk:,.0f} MiB; "
          f"mean return {mean:.4f}")


if __name__ == "__main__":
    main()
