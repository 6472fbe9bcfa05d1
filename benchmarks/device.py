"""CPU against GPU: the Mountain Car Large 10k pipeline and the engine on Large policies.

Run:  python benchmarks/device.py [--n 10000] [--epochs 50] [--cpu-epochs 2] [--policies 10000] [--threads 2]
      python benchmarks/device.py --n 200 --epochs 1 --policies 200        # a quick check

Runs the same work on the CPU and, when torch sees a CUDA GPU, on it (``device="cuda"``), and
prints the two side by side with the targets:
- the pipeline ``pretrain("mountaincar", "large", n, latent_dim=2)``: the policies' action
  signatures, the novelty filter and ``--epochs`` epochs of training (target: 10,000 policies
  and 50 epochs in at most 5 minutes on an H100-class GPU). Every epoch does the same work, so
  the CPU trains ``--cpu-epochs`` of them and its training time is scaled to ``--epochs``
  (marked "scaled"): 50 Large epochs take hours on two cores;
- the engine: ``latent_envs.evaluate`` of ``--policies`` random Large policies on every Mountain
  Car task, in env-steps per second (target: at least 20x the 2-core CPU figure).
The CPU work of both runs (the CPU run, and the physics, the novelty filter and the policy draws
of the GPU run) uses ``--threads`` torch threads, by default the 2 cores of the CPU figures in
docs/performance.md. The GPU is warmed up (CUDA context, kernels) before anything is timed.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch

import latent_envs
from latent_envs.pretraining.autoencoder import TrainConfig
from latent_envs.pretraining.pretrain import pretrain

PIPELINE_TARGET_S = 300  # the Large 10k pipeline on an H100-class GPU
ENGINE_TARGET_X = 20  # GPU engine throughput over the 2-core CPU's


def pipeline(device: str, n: int, epochs: int, measured: int) -> dict[str, float]:
    """Seconds of each stage of the Large pipeline on ``device``, training ``measured`` epochs
    and scaling the training time to ``epochs``."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        decoder = pretrain("mountaincar", "large", n, latent_dim=2, seed=0, out=out,
                           config=TrainConfig(epochs=measured), progress=False, device=device)
        wall = time.perf_counter() - start
    t = decoder.card["timings_s"]
    train = t["train_this_run"] * epochs / measured
    return {"generate": t["generate"], "novelty": t["novelty"], "train": train,
            "total": wall - t["train_this_run"] + train}


def engine(device: str, policies: np.ndarray, threads: int) -> tuple[float, float]:
    """``(seconds, env-steps/s)`` of the engine on ``policies`` on every Mountain Car task."""
    start = time.perf_counter()
    result = latent_envs.evaluate(latent_envs.list_tasks("mountaincar"), policies, policy="large", threads=threads,
                                  progress=False, device=device)
    seconds = time.perf_counter() - start
    steps = int(np.maximum.reduce([result.lengths[t] for t in result.tasks]).sum())  # an episode's longest task
    return seconds, steps / seconds


def measure(device: str, args: argparse.Namespace) -> dict[str, float]:
    """The pipeline's stages and the engine's wall time and rate on ``device``."""
    measured = min(args.cpu_epochs, args.epochs) if device == "cpu" else args.epochs
    result = {**pipeline(device, args.n, args.epochs, measured), "measured_epochs": measured}
    policies = latent_envs.policy_family("mountaincar", "large").init(1, range(args.policies))
    result["engine"], result["rate"] = engine(device, policies, args.threads)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=10_000, help="Large policies of the pipeline (default 10000)")
    parser.add_argument("--epochs", type=int, default=50, help="training epochs of the pipeline (default 50)")
    parser.add_argument("--cpu-epochs", type=int, default=2,
                        help="epochs the CPU trains, its time scaled to --epochs (default 2; at most --epochs)")
    parser.add_argument("--policies", type=int, default=10_000, help="Large policies of the engine (default 10000)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the CPU work (default 2)")
    args = parser.parse_args()
    for name in ("n", "epochs", "cpu_epochs", "policies", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    torch.set_num_threads(args.threads)
    devices = {"cpu": f"cpu, {args.threads} thread" + "s" * (args.threads > 1)}
    if torch.cuda.is_available():
        devices["cuda"] = torch.cuda.get_device_name(0)
        large = latent_envs.policy_family("mountaincar", "large")
        latent_envs.evaluate("MountainCarStandard-v0", large.init(0, range(8)), device="cuda", progress=False)
    print(f"torch {torch.__version__}, float32 matmul precision {torch.get_float32_matmul_precision()!r}; "
          + (f"CPU against {devices['cuda']}" if "cuda" in devices else "torch sees no CUDA GPU: CPU only"))
    results = {device: measure(device, args) for device in devices}

    def seconds(key: str) -> Callable[[dict[str, float]], str]:
        def show(r: dict[str, float]) -> str:
            scaled = key in ("train", "total") and r["measured_epochs"] < args.epochs
            return f"{r[key]:,.1f} s" + (f" (scaled from {r['measured_epochs']:.0f})" if scaled else "")
        return show

    rows = [  # label, value, GPU speed-up (CPU / GPU time, or GPU / CPU rate), target
        (f"generate {args.n:,} Large signatures", seconds("generate"), None, ""),
        ("novelty filter", seconds("novelty"), None, ""),
        (f"train {args.epochs} epoch" + "s" * (args.epochs > 1), seconds("train"), None, ""),
        ("whole pipeline", seconds("total"), lambda c, g: c["total"] / g["total"],
         f"<= {PIPELINE_TARGET_S} s on an H100-class GPU (10,000 policies, 50 epochs)"),
        (f"engine, {args.policies:,} Large policies", lambda r: f"{r['rate']:,.0f} env-steps/s",
         lambda c, g: g["rate"] / c["rate"], f">= {ENGINE_TARGET_X}x the 2-core CPU"),
        ("engine wall time", seconds("engine"), None, ""),
    ]
    cells = [[show(results[d]) for d in devices] for _, show, _, _ in rows]
    label_width = max(len(label) for label, *_ in rows) + 2
    widths = [max(len(devices[d]), *(len(row[i]) for row in cells)) + 2 for i, d in enumerate(devices)]
    print(f"{'measure':<{label_width}}" + "".join(f"{devices[d]:>{w}}" for d, w in zip(devices, widths, strict=True))
          + (f"{'GPU speed-up':>14}" if "cuda" in devices else "") + "  target")
    for (label, _, speedup, target), row in zip(rows, cells, strict=True):
        ratio = f"{speedup(results['cpu'], results['cuda']):.1f}x" if speedup and "cuda" in devices else ""
        print(f"{label:<{label_width}}" + "".join(f"{c:>{w}}" for c, w in zip(row, widths, strict=True))
              + (f"{ratio:>14}" if "cuda" in devices else "") + (f"  {target}" if target else ""))


if __name__ == "__main__":
    main()
