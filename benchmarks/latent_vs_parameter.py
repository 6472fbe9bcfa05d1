"""Latent PGPE against parameter-space baselines, at the paper's budgets.

    python benchmarks/latent_vs_parameter.py                 # everything (hours on 2 cores)
    python benchmarks/latent_vs_parameter.py --only mc-latent-pgpe reacher-latent-pgpe
    python benchmarks/latent_vs_parameter.py --table         # print what is finished

Mountain Car (``MountainCarStandard-v0``): Latent PGPE with the bundled ``mountaincar-medium-2d``
decoder, 10 seeds, 50 generations x 4 (the paper's settings); success = the solution's
100-episode return >= 90. Against it, in parameter space with Medium policies (32-32 ELU):
Parameter PGPE (same settings, 10 seeds) and SB3 PPO / SAC with the paper's hyper-parameters
(appendix "Baseline Hyperparameters"; 8 envs for PPO so that a rollout fills its batch of 256),
3 seeds, at the PGPE budget of 50 x 4 x 999 env steps (PPO also at 10x).
Reacher speed (``ReacherSpeed-v0``): Latent PGPE with the bundled ``reacher-medium-5d`` decoder
against Parameter PGPE (4,738 weights), 200 generations x 10, 10 seeds each.

Every run is one JSON file in ``runs/latent_vs_parameter/`` (atomic, skipped when present): an
interrupted benchmark resumes. Finished runs are summarised side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import latent_envs  # noqa: E402
from latent_envs._io import atomic_write  # noqa: E402
from latent_envs.optim import PAPER_SETTINGS, PGPE  # noqa: E402
from latent_envs.optimize import EVAL_SEED, optimize  # noqa: E402

OUT = ROOT / "runs" / "latent_vs_parameter"
MC, REACHER = "MountainCarStandard-v0", "ReacherSpeed-v0"
MC_BUDGET = 50 * 4 * 999  # generations x popsize x horizon
SUCCESS = 90.0


def latent_pgpe(task: str, decoder: str, seed: int) -> dict:
    result = optimize(f"latent_envs/Latent{task}", decoder, "pgpe", seed=seed, out=OUT / "optimize" / f"{task}-{seed}",
                      curve_episodes=0, progress=False, overwrite=True)
    return {"final_returns": result.final_returns.tolist(), "env_steps": result.env_steps}


def parameter_pgpe(task: str, seed: int) -> dict:
    """PGPE on the Medium policy weights, initial centre one U[-1, 1) policy, the paper's settings."""
    family_name = latent_envs.find_task(task).family
    family = latent_envs.policy_family(family_name, "medium")
    settings = dict(PAPER_SETTINGS[family_name])
    generations = settings.pop("generations")
    es = PGPE(family.init(seed, [0])[0], **settings, generations=generations, seed=seed)
    used = 0
    for g in range(generations):
        candidates = es.ask().astype(np.float32)
        result = latent_envs.evaluate(task, candidates, policy=family, seed=seed * 10**6 + g * es.popsize)
        es.tell(result.returns[task][:, 0])
        used += int(result.lengths[task].sum())
    final = latent_envs.evaluate(task, es.center[None].astype(np.float32), policy=family, episodes=100, seed=EVAL_SEED)
    return {"final_returns": final.returns[task][0].tolist(), "env_steps": used}


def sb3_baseline(algo: str, budget: int, seed: int) -> dict:
    """SB3 in parameter space on the plain task env, Medium-shaped networks, paper hyper-parameters."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)  # tensors this small gain nothing from more; two runs can share 2 cores
    arch = dict(net_arch=[32, 32], activation_fn=torch.nn.ELU)
    env_id = f"latent_envs/{MC}"
    if algo == "ppo":
        env = make_vec_env(env_id, n_envs=8, seed=seed)
        model = PPO("MlpPolicy", env, learning_rate=1e-4, n_steps=32, batch_size=256, n_epochs=4, gae_lambda=0.9,
                    clip_range=0.1, ent_coef=0.1, vf_coef=0.19, max_grad_norm=5.0, use_sde=True, policy_kwargs=arch,
                    seed=seed, verbose=0)
    else:
        env = make_vec_env(env_id, n_envs=1, seed=seed)
        model = SAC("MlpPolicy", env, tau=0.01, train_freq=32, gradient_steps=32, ent_coef=0.1, buffer_size=50_000,
                    use_sde=True, policy_kwargs=arch, seed=seed, verbose=0)
    model.learn(total_timesteps=budget)
    test = gym.make(env_id)
    returns = []
    for j in range(100):
        obs, _ = test.reset(seed=EVAL_SEED + j)
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = test.step(model.predict(obs, deterministic=True)[0])
            total, done = total + r, terminated or truncated
        returns.append(total)
    return {"final_returns": returns, "env_steps": int(model.num_timesteps)}


def runs() -> dict[str, tuple[str, list[int], Callable[[int], dict]]]:
    """Experiment name -> (label, seeds, run(seed))."""
    return {
        "mc-latent-pgpe": ("MC: Latent PGPE, mountaincar-medium-2d", list(range(10)),
                           lambda s: latent_pgpe(MC, "mountaincar-medium-2d", s)),
        "mc-parameter-pgpe": ("MC: Parameter PGPE, Medium (1,185 weights)", list(range(10)),
                              lambda s: parameter_pgpe(MC, s)),
        "mc-ppo": ("MC: PPO, Medium, same budget", [0, 1, 2], lambda s: sb3_baseline("ppo", MC_BUDGET, s)),
        "mc-sac": ("MC: SAC, Medium, same budget", [0, 1, 2], lambda s: sb3_baseline("sac", MC_BUDGET, s)),
        "mc-ppo-10x": ("MC: PPO, Medium, 10x budget", [0, 1, 2], lambda s: sb3_baseline("ppo", 10 * MC_BUDGET, s)),
        "reacher-latent-pgpe": ("Reacher speed: Latent PGPE, reacher-medium-5d", list(range(10)),
                                lambda s: latent_pgpe(REACHER, "reacher-medium-5d", s)),
        "reacher-parameter-pgpe": ("Reacher speed: Parameter PGPE, Medium (4,738 weights)", list(range(10)),
                                   lambda s: parameter_pgpe(REACHER, s)),
    }


def table() -> str:
    lines = [f"{'experiment':<52}{'seeds':>6}{'success':>9}{'final return':>18}{'env steps':>12}{'s/run':>7}"]
    for name, (label, seeds, _) in runs().items():
        done = [json.loads(p.read_text()) for p in sorted((OUT / name).glob("seed*.json"))]
        if not done:
            lines.append(f"{label:<52}{'0/' + str(len(seeds)):>6}{'-':>9}")
            continue
        finals = np.array([np.mean(d["final_returns"]) for d in done])
        success = f"{np.mean(finals >= SUCCESS):.0%}" if name.startswith("mc-") else "-"
        steps = np.mean([d["env_steps"] for d in done])
        secs = np.mean([d["seconds"] for d in done])
        lines.append(f"{label:<52}{f'{len(done)}/{len(seeds)}':>6}{success:>9}"
                     f"{f'{finals.mean():.2f} +- {finals.std():.2f}':>18}{steps:>12,.0f}{secs:>7.0f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", nargs="+", choices=list(runs()), help="experiments to run (default: all)")
    parser.add_argument("--seeds", nargs="+", type=int, help="only these seeds (e.g. to share the cores between runs)")
    parser.add_argument("--table", action="store_true", help="only print the finished runs")
    args = parser.parse_args()
    if not args.table:
        for name, (label, seeds, run) in runs().items():
            if args.only and name not in args.only:
                continue
            for seed in seeds:
                if args.seeds and seed not in args.seeds:
                    continue
                path = OUT / name / f"seed{seed}.json"
                if path.exists():
                    continue
                start = time.perf_counter()
                record = {"seed": seed, **run(seed)}
                record["seconds"] = time.perf_counter() - start
                atomic_write(path, lambda tmp, record=record: Path(tmp).write_text(json.dumps(record)))
                print(f"{label} seed {seed}: final {np.mean(record['final_returns']):.2f}, "
                      f"{record['env_steps']:,} steps, {record['seconds']:.0f} s", flush=True)
    print(table())


if __name__ == "__main__":
    main()
