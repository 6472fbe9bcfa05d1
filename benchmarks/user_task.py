"""A task of one's own against the catalogue task it copies, in the batched engine, side by side.

    python benchmarks/user_task.py [--policies 256] [--rounds 3]

The same random Medium Hopper policies (seed 0), one episode each, on the catalogue's
``HopperForward-v0`` and on two tasks registered from code with its reward and termination: as a
reward entry and as a reward function. Rounds alternate between the three; the median of each is
kept, and the returns must be equal.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import latent_envs

CATALOGUE, ENTRY, FUNCTION = "HopperForward-v0", "bench/HopperForwardEntry-v0", "bench/HopperForwardFunction-v0"


def forward(features: dict[str, np.ndarray], terminated: np.ndarray) -> np.ndarray:
    """HopperForward-v0's reward, written by hand: 1 per step while the x-velocity exceeds 1."""
    return (features["x_velocity"] > 1.0) * 1.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", type=int, default=256, help="random Medium Hopper policies, one episode each")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (the median is reported)")
    args = parser.parse_args()
    latent_envs.register_task(ENTRY, "hopper", {"kind": "indicator", "feature": "x_velocity", "above": 1.0},
                              terminates_when="unhealthy")
    latent_envs.register_task(FUNCTION, "hopper", forward, terminates_when="unhealthy")
    policies = latent_envs.policy_family("hopper", "medium").init(0, range(args.policies))
    rates: dict[str, list[float]] = {t: [] for t in (CATALOGUE, ENTRY, FUNCTION)}
    returns = {}
    for _ in range(args.rounds):
        for task in rates:
            start = time.perf_counter()
            result = latent_envs.evaluate(task, policies, progress=False)
            rates[task].append(result.lengths[task].sum() / (time.perf_counter() - start))
            returns[task] = result.returns[task]
    for task in (ENTRY, FUNCTION):
        if not np.array_equal(returns[task], returns[CATALOGUE]):
            raise SystemExit(f"{task}: returns differ from {CATALOGUE}'s")
    base = statistics.median(rates[CATALOGUE])
    print(f"{args.policies} random Medium Hopper policies, one episode each, median of {args.rounds} "
          "alternating rounds")
    print(f"| {'task':<32} | {'reward':<16} | env-steps/s | vs catalogue |")
    print(f"|{'-' * 34}|{'-' * 18}|------------:|-------------:|")
    for task, kind in ((CATALOGUE, "catalogue entry"), (ENTRY, "reward entry"), (FUNCTION, "reward function")):
        rate = statistics.median(rates[task])
        print(f"| {task:<32} | {kind:<16} | {rate:>11,.0f} | {rate / base:>11.2f}x |")


if __name__ == "__main__":
    main()
