"""CMA-ES (the ``cma`` package) on a latent task's vector env.

    python examples/cma_es.py --generations 30
"""

from __future__ import annotations

import argparse

import cma
import gymnasium as gym
import numpy as np

import latent_envs  # noqa: F401  (registers the latent tasks)


def main(generations: int = 30, seed: int = 0, popsize: int = 8,
         env_id: str = "latent_envs/LatentMountainCarStandard-v0") -> tuple[np.ndarray, float]:
    """Minimise the negative return of ``popsize`` codes per generation; return the mean and its return."""
    envs = gym.make_vec(env_id, num_envs=popsize)
    space = envs.single_action_space
    es = cma.CMAEvolutionStrategy(np.zeros(space.shape), 0.5, {
        "popsize": popsize, "seed": seed + 1, "bounds": [list(space.low), list(space.high)], "verbose": -9})
    envs.reset(seed=seed)
    for _ in range(generations):
        codes = np.asarray(es.ask())
        _, returns, _, _, _ = envs.step(codes)
        es.tell(list(codes), list(-returns))
    _, returns, _, _, _ = envs.step(np.repeat(np.asarray(es.result.xfavorite)[None], popsize, axis=0))
    return np.asarray(es.result.xfavorite), float(returns.mean())


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generations", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    mean, ret = main(args.generations, args.seed)
    print(f"mean {np.round(mean, 3).tolist()}: return {ret:.2f}")
