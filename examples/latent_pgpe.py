"""Latent PGPE written out: ask/tell on the vector env, one batched rollout per generation.

    python examples/latent_pgpe.py --generations 50
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import latent_envs  # noqa: F401  (registers the latent tasks)
from latent_envs.optim import PAPER_SETTINGS, PGPE


def main(
    generations: int = 50, seed: int = 0, env_id: str = "latent_envs/LatentMountainCarStandard-v0"
) -> tuple[np.ndarray, float]:
    """Run Latent PGPE with the paper's Mountain Car settings; return the centre and its last return."""
    settings = {k: v for k, v in PAPER_SETTINGS["mountaincar"].items() if k != "generations"}
    envs = gym.make_vec(env_id, num_envs=settings["popsize"])
    es = PGPE(np.zeros(envs.single_action_space.shape), **settings, generations=generations, seed=seed)
    envs.reset(seed=seed)
    for _ in range(generations):
        codes = es.ask()
        _, returns, _, _, _ = envs.step(codes)  # same-step autoreset: every step evaluates the codes
        es.tell(returns)
    _, returns, _, _, _ = envs.step(np.repeat(es.center[None], envs.num_envs, axis=0))
    return es.center, float(returns.mean())


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generations", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    center, ret = main(args.generations, args.seed)
    print(f"centre {np.round(center, 3).tolist()}: return {ret:.2f}")
