"""Stable-Baselines3 (PPO or SAC) on LatentActionEnv: a one-step bandit over latent codes.

    python examples/sb3_latent.py --algo sac --steps 400
"""

from __future__ import annotations

import argparse

import numpy as np
from stable_baselines3 import PPO, SAC

from latent_envs import LatentActionEnv


def main(
    algo: str = "sac",
    steps: int = 400,
    seed: int = 0,
    task: str = "latent_envs/MountainCarStandard-v0",
    decoder: str = "mountaincar-medium-2d",
) -> tuple[np.ndarray, float]:
    """Train ``algo`` for ``steps`` evaluations; return its deterministic code and that code's return."""
    env = LatentActionEnv(task, decoder)
    if algo == "ppo":  # every episode is one step: short rollouts, no discounting
        model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, gamma=0.0, learning_rate=1e-3, seed=seed)
    else:
        model = SAC("MlpPolicy", env, learning_starts=16, gamma=0.0, learning_rate=1e-3, seed=seed)
    model.learn(total_timesteps=steps)
    obs, _ = env.reset(seed=seed)
    code = model.predict(obs, deterministic=True)[0]
    return code, env.step(code)[1]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=("ppo", "sac"), default="sac")
    parser.add_argument("--steps", type=int, default=400, help="evaluations (one episode each)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    code, ret = main(args.algo, args.steps, args.seed)
    print(f"{args.algo} code {np.round(code, 3).tolist()}: return {ret:.2f}")
