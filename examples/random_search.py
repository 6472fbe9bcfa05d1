"""The smallest latent behaviour optimization: random search through the Gymnasium interface.

    python examples/random_search.py --budget 50
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import latent_envs  # noqa: F401  (registers the latent tasks)


def main(
    budget: int = 50, seed: int = 0, env_id: str = "latent_envs/LatentMountainCarStandard-v0"
) -> tuple[np.ndarray, float]:
    """Try ``budget`` random latent codes; return the best code and its return."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    best_code, best_return = None, -np.inf
    for _ in range(budget):
        code = env.action_space.sample()
        _, reward, _, _, _ = env.step(code)  # one step = one episode of the decoded policy
        env.reset()
        if reward > best_return:
            best_code, best_return = code, reward
    return best_code, best_return


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=50, help="codes to try")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    code, ret = main(args.budget, args.seed)
    print(f"best code {np.round(code, 3).tolist()}: return {ret:.2f}")
