"""Step-by-step speed of the plain task envs against their Gymnasium counterparts, side by side.

Each pair runs the same number of random-action steps through ``gym.make`` (so both carry the
same wrappers), resetting when an episode ends; the actions are drawn beforehand, so only
``step`` and ``reset`` are timed. Rounds alternate between the two envs and the median is
kept, which keeps a busy machine from favouring either.

    python benchmarks/env_step.py [--steps 20000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym

import latent_envs  # noqa: F401  (registers the task ids)

PAIRS = (
    ("MountainCarContinuous-v0", "latent_envs/MountainCarStandard-v0"),
    ("Reacher-v5", "latent_envs/ReacherSpeed-v0"),
    ("Hopper-v5", "latent_envs/HopperForward-v0"),
    ("HalfCheetah-v5", "latent_envs/HalfCheetahForward-v0"),
    ("Swimmer-v5", "latent_envs/SwimmerStandard-v0"),
    ("Walker2d-v5", "latent_envs/Walker2dStandard-v0"),
    ("Ant-v5", "latent_envs/AntStandard-v0"),
    ("InvertedDoublePendulum-v5", "latent_envs/InvertedDoublePendulumStandard-v0"),
    ("Pusher-v5", "latent_envs/PusherStandard-v0"),
)


def steps_per_second(env_id: str, steps: int, seed: int = 0) -> float:
    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(min(steps, 1000))]
    start = time.perf_counter()
    for i in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[i % len(actions)])
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds per env (the median is reported)")
    args = parser.parse_args()
    print(f"{args.steps:,} random-action steps, median of {args.rounds} alternating rounds")
    print(f"| {'Gymnasium id':<26} | {'env-steps/s':>11} | {'latent-envs id':<46} | {'env-steps/s':>11} | ratio |")
    print(f"|{'-' * 28}|{'-' * 12}:|{'-' * 48}|{'-' * 12}:|------:|")
    for theirs, ours in PAIRS:
        rates: dict[str, list[float]] = {theirs: [], ours: []}
        for _ in range(args.rounds):
            for env_id in (theirs, ours):
                rates[env_id].append(steps_per_second(env_id, args.steps))
        a, b = (statistics.median(rates[i]) for i in (theirs, ours))
        print(f"| {theirs:<26} | {a:>11,.0f} | {ours:<46} | {b:>11,.0f} | {b / a:>5.2f} |", flush=True)


if __name__ == "__main__":
    main()
