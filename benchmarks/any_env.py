"""Rollouts of any Gymnasium env: the vector-env path against a plain Gymnasium loop, side by side.

The baseline is what a user writes without latent-envs: one ``gym.make`` env and the policy
module called on every step. The generic path (``latent_envs.evaluate`` with a GymFamily's
policies) runs Gymnasium's vector envs with one batched policy forward per step, in one process
(``sync``) or with worker processes for the env steps (``async``). All three run the same random
Medium MLP policies for one full episode each; the returns are checked to agree.

    python benchmarks/any_env.py [--policies 256] [--baseline-policies 32] [--envs Pendulum-v1 ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import latent_envs
from latent_envs.envs.gym_family import NUM_ENVS
from latent_envs.pretraining.probes import profile_env

ENVS = ("Pendulum-v1", "InvertedPendulum-v5", "Swimmer-v5")


def plain_loop(family, policy, params: np.ndarray, seeds: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Returns, env steps and seconds of the user's loop: one env, the policy called per step."""
    env = family.make_env()
    returns, steps = np.zeros(len(params)), 0
    start = time.perf_counter()
    for i, row in enumerate(params):
        net = policy.to_module(row)
        obs, _ = env.reset(seed=int(seeds[i]))
        done = False
        while not done:
            with torch.no_grad():
                obs, reward, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).numpy())
            returns[i] += reward
            steps += 1
            done = terminated or truncated
    return returns, steps, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=list(ENVS), help="Gymnasium ids")
    parser.add_argument("--policies", type=int, default=256, help="policies of the vector-env runs")
    parser.add_argument("--baseline-policies", type=int, default=32, help="policies of the plain loop")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"random Medium policies, one episode each; plain loop: {args.baseline_policies} policies, vector envs: "
          f"{args.policies} (sync: {NUM_ENVS['sync']} sub-envs, async: {NUM_ENVS['async']} worker processes)")
    print(f"| {'Gymnasium id':<22} | {'plain loop':>11} | {'sync':>11} | {'async':>11} | sync/plain | async/plain |")
    print(f"|{'-' * 24}|{'-' * 12}:|{'-' * 12}:|{'-' * 12}:|-----------:|------------:|")
    for env_id in args.envs:
        family, _ = profile_env(env_id)
        policy = latent_envs.policy_family(family, "medium")
        params = policy.init(1, range(args.policies))
        seeds = np.arange(args.policies)
        base_returns, base_steps, base_s = plain_loop(family, policy, params[: args.baseline_policies],
                                                      seeds[: args.baseline_policies])
        rates = {}
        for mode in ("sync", "async"):
            start = time.perf_counter()
            result = latent_envs.evaluate(env_id, params, policy=policy, vectorization=mode)
            returns, lengths = result.returns[env_id][:, 0], result.lengths[env_id][:, 0]
            rates[mode] = lengths.sum() / (time.perf_counter() - start)
            if not np.array_equal(returns[: args.baseline_policies], base_returns):
                raise SystemExit(f"{env_id}: {mode} returns differ from the plain loop's")
        plain = base_steps / base_s
        print(f"| {env_id:<22} | {plain:>11,.0f} | {rates['sync']:>11,.0f} | {rates['async']:>11,.0f} | "
              f"{rates['sync'] / plain:>10.1f} | {rates['async'] / plain:>11.1f} |", flush=True)
    print("(env-steps/s)")


if __name__ == "__main__":
    main()
