"""The paper's comparison (its Q3, Fig. 4 and 5): learning curves of Latent PGPE against parameter-space baselines.

Methods, on each task, at the budget of the family's Latent PGPE (generations x popsize x horizon):

- ``latent-pgpe``: Latent PGPE on the task's bundled decoder with the paper's settings
  (``latent-envs optimize --settings paper``); ``latent-pgpe@<decoder>`` on another decoder (the
  latent dimension's effect); ``latent-default``: the package's default search of the task
  (``latent-envs optimize``: a warm start, then CMA-ES, at its own budget);
- ``parameter-pgpe``: the same PGPE on the weights of a Medium policy, started at one U[-1, 1) policy;
- ``ppo``, ``sac``, ``td3``, ``ddpg``: Stable-Baselines3 on the plain task env, Medium-shaped
  networks (ELU), the paper's hyper-parameters (appendix "Baseline Hyperparameters").

Every run records its learning curve, the return of its current solution on 10 fresh episodes
against the env steps used (PGPE: after every generation; SB3: every ``budget / 50`` steps, its
deterministic policy), and a final return on 100 episodes (seeds from 2^31). Each run is one Ray
task writing one JSON file, ``OUT/<task>/<method>-seed<S>.json`` (``OUT``: ``docs/compare/runs``,
kept in the repository, so the report is remade from them), atomically, with the search
settings it ran with; finished runs are skipped, so the benchmark resumes (a run killed mid-way
starts again, and so does a run whose method's settings have changed since, e.g. the defaults).
The figures and the table come from the finished runs: per task, mean and 95% confidence
interval over seeds (stratified bootstrap of ``rliable``) of the curves, interpolated on a common
grid of env steps from the step at which every run has its first point (after a warm start) and
extended at their final value (as the paper does); the table gives the final return, the success
rate (where the task sets a threshold) and the median env steps to the threshold.

    python benchmarks/compare.py --tasks MountainCarStandard-v0 --methods latent-pgpe ppo --seeds 0-2
    python benchmarks/compare.py --report docs/compare      # figures + table of the finished runs
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import latent_envs
from latent_envs._io import atomic_write
from latent_envs.distributed import connect, parse_seeds
from latent_envs.optim import PAPER_SETTINGS, PGPE, search_settings
from latent_envs.optimize import EVAL_SEED, optimize

PAPER_TASKS = ("MountainCarStandard-v0", "MountainCarLeft-v0", "MountainCarSpeed-v0", "MountainCarHeight-v0",
               "ReacherSpeed-v0", "ReacherClockwise-v0", "ReacherCounterClockwise-v0", "ReacherRadial-v0")
METHODS = ("latent-pgpe", "latent-default", "parameter-pgpe", "ppo", "sac", "td3", "ddpg")
CURVE_EPISODES, FINAL_EPISODES, CURVE_POINTS = 10, 100, 50
Curve = list[tuple[int, float]]


def generations(task: str, scale: float) -> int:
    """The family's PGPE generations at the paper's settings, times ``scale`` (at least 1)."""
    return max(1, round(PAPER_SETTINGS[latent_envs.find_task(task).family]["generations"] * scale))


def budget(task: str, scale: float = 1.0) -> int:
    """The env steps of the family's Latent PGPE (generations x popsize x horizon; an upper bound, as
    episodes may end early), times ``scale``."""
    family = latent_envs.load_family(latent_envs.find_task(task).family)
    return generations(task, scale) * family.pgpe["popsize"] * family.max_episode_steps


def _returns(task: str, params: np.ndarray, policy: latent_envs.MLPPolicyFamily, episodes: int, seed: int) -> float:
    return float(latent_envs.evaluate(task, params[None].astype(np.float32), policy=policy, episodes=episodes,
                                      seed=seed).returns[task].mean())


# -- the methods: each returns (curve, final returns, env steps used) -----------------------------
def latent_search(task: str, seed: int, folder: Path, scale: float, decoder: str | None = None,
                  settings: str = "paper") -> tuple[Curve, list[float], int]:
    planned = search_settings(latent_envs.find_task(task), settings).generations
    result = optimize(latent_envs.find_task(task).latent_env_id, decoder, generations=max(1, round(planned * scale)),
                      seed=seed, out=folder, final_episodes=FINAL_EPISODES, curve_episodes=CURVE_EPISODES,
                      progress=False, overwrite=True, settings=settings)
    curve = [(int(row["env_steps"]), float(row["solution_return"])) for row in result.curve]
    return curve, result.final_returns.tolist(), result.env_steps


def parameter_pgpe(task: str, seed: int, folder: Path, scale: float) -> tuple[Curve, list[float], int]:
    family_name = latent_envs.find_task(task).family
    policy = latent_envs.policy_family(family_name, "medium")
    settings = {k: v for k, v in PAPER_SETTINGS[family_name].items() if k != "generations"}
    es = PGPE(policy.init(seed, [0])[0], **settings, generations=generations(task, scale), seed=seed)
    used, curve = 0, []
    for g in range(es.generations):
        result = latent_envs.evaluate(task, es.ask().astype(np.float32), policy=policy,
                                      seed=seed * 10**6 + g * es.popsize)
        es.tell(result.returns[task][:, 0])
        used += int(result.lengths[task].sum())
        curve.append((used, _returns(task, es.center, policy, CURVE_EPISODES,
                                     EVAL_SEED + FINAL_EPISODES + g * CURVE_EPISODES)))
    final = latent_envs.evaluate(task, es.center[None].astype(np.float32), policy=policy, episodes=FINAL_EPISODES,
                                 seed=EVAL_SEED).returns[task][0]
    return curve, final.tolist(), used


def sb3_model(algo: str, env_id: str, seed: int) -> object:
    """An SB3 model with the paper's hyper-parameters (MC's; Reacher changes DDPG's noise to 0.5)."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise

    arch = {"net_arch": [32, 32], "activation_fn": torch.nn.ELU}
    if algo == "ppo":  # 8 envs: a rollout of 32 steps fills the batch of 256
        return sb3.PPO("MlpPolicy", make_vec_env(env_id, n_envs=8, seed=seed), learning_rate=1e-4, n_steps=32,
                       batch_size=256, n_epochs=4, gae_lambda=0.9, clip_range=0.1, ent_coef=0.1, vf_coef=0.19,
                       max_grad_norm=5.0, use_sde=True, policy_kwargs=arch, seed=seed, verbose=0)
    env = make_vec_env(env_id, n_envs=1, seed=seed)
    if algo == "sac":
        return sb3.SAC("MlpPolicy", env, tau=0.01, train_freq=32, gradient_steps=32, ent_coef=0.1,
                       buffer_size=50_000, use_sde=True, policy_kwargs=arch, seed=seed, verbose=0)
    dim = env.action_space.shape[0]
    reacher = latent_envs.find_task(env_id).family == "reacher"
    sigma = {"td3": 0.75, "ddpg": 0.5 if reacher else 0.65}[algo]
    noise = NormalActionNoise(np.zeros(dim), sigma * np.ones(dim))
    extra = {"buffer_size": 50_000} if algo == "ddpg" else {}
    return getattr(sb3, algo.upper())("MlpPolicy", env, action_noise=noise, policy_kwargs=arch, seed=seed, verbose=0,
                                      **extra)


Method = Callable[[str, int, Path, float], tuple[Curve, list[float], int]]


def sb3_method(algo: str) -> Method:
    def run(task: str, seed: int, folder: Path, scale: float) -> tuple[Curve, list[float], int]:
        from stable_baselines3.common.callbacks import BaseCallback

        env_id = latent_envs.find_task(task).env_id
        model = sb3_model(algo, env_id, seed)
        test = gym.make(env_id)

        def score(episodes: int, first: int) -> list[float]:
            returns = []
            for j in range(episodes):
                obs, _ = test.reset(seed=first + j)
                total, done = 0.0, False
                while not done:
                    obs, r, terminated, truncated, _ = test.step(model.predict(obs, deterministic=True)[0])
                    total, done = total + float(r), terminated or truncated
                returns.append(total)
            return returns

        steps = budget(task, scale)
        every, curve = max(1, steps // CURVE_POINTS), []

        class Curves(BaseCallback):
            def _on_step(self) -> bool:
                if self.num_timesteps // every > len(curve):
                    first = EVAL_SEED + FINAL_EPISODES + len(curve) * CURVE_EPISODES
                    curve.append((self.num_timesteps, float(np.mean(score(CURVE_EPISODES, first)))))
                return True

        model.learn(total_timesteps=steps, callback=Curves())
        return curve, score(FINAL_EPISODES, EVAL_SEED), int(model.num_timesteps)

    return run


def method(name: str) -> Method:
    """The run function of a method name (see the module docstring)."""
    if name.startswith("latent-pgpe@"):
        decoder = name.partition("@")[2]
        return lambda task, seed, folder, scale: latent_search(task, seed, folder, scale, decoder)
    runs: dict[str, Method] = {"latent-pgpe": latent_search, "parameter-pgpe": parameter_pgpe,
                               "latent-default": lambda *a: latent_search(*a, settings="default")}
    if name in runs:
        return runs[name]
    if name in ("ppo", "sac", "td3", "ddpg"):
        return sb3_method(name)
    raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)}, latent-pgpe@<decoder>")


def method_settings(task: str, name: str, scale: float) -> dict | None:
    """The search settings method ``name`` runs with on ``task`` (``None`` for SB3, whose
    hyper-parameters are :func:`sb3_model`'s): recorded with each run, and a finished run whose
    settings differ (the package's defaults changed since) runs again."""
    spec = latent_envs.find_task(task)
    if name == "parameter-pgpe":
        return {**PAPER_SETTINGS[spec.family], "generations": generations(task, scale)}
    if name == "latent-default" or name.startswith("latent-pgpe"):
        settings = search_settings(spec, "default" if name == "latent-default" else "paper")
        return dataclasses.asdict(settings.replace(generations=max(1, round(settings.generations * scale))))
    return None


def run_one(task: str, name: str, seed: int, path: str, scale: float) -> str:
    """One run into the JSON file ``path`` (a Ray task)."""
    torch.set_num_threads(1)
    start = time.perf_counter()
    curve, final, used = method(name)(task, seed, Path(path).with_suffix(""), scale)
    record = {"task": task, "method": name, "seed": seed, "scale": scale, "curve": curve, "final_returns": final,
              "env_steps": used, "seconds": time.perf_counter() - start,
              "settings": method_settings(task, name, scale)}
    atomic_write(Path(path), lambda tmp: Path(tmp).write_text(json.dumps(record)))
    return path


def _check(task: str, name: str) -> None:
    """A ValueError before anything runs if ``name`` is not a method or cannot run on ``task``."""
    method(name)
    if name.startswith("latent-pgpe@"):
        decoder = latent_envs.load_decoder(name.partition("@")[2])
        if decoder.family.family != latent_envs.find_task(task).family:
            raise ValueError(f"{name}: a decoder of {decoder.family.family}, not of {task}'s family")


def run(tasks: list[str], names: list[str], seeds: list[int], out: Path, scale: float, address: str | None,
        num_cpus: int | None) -> None:
    for t in tasks:
        for name in names:
            _check(t, name)
    todo = [(t, m, s, out / t / f"{m}-seed{s}.json") for t in tasks for m in names for s in seeds]
    stale = [job for job in todo if job[3].exists()
             and json.loads(job[3].read_text()).get("settings") != method_settings(job[0], job[1], scale)]
    todo = [job for job in todo if not job[3].exists()] + stale
    print(f"{len(todo)} runs to do in {out}/" + (f" ({len(stale)} of them finished with other settings)"
                                                 if stale else ""))
    if not todo:
        return
    ray = connect(address, num_cpus)
    task = ray.remote(num_cpus=1)(run_one)
    refs = [task.remote(t, m, s, str(p), scale) for t, m, s, p in todo]
    jobs = dict(zip(refs, todo, strict=True))
    while refs:
        (done,), refs = ray.wait(refs)
        try:
            print(f"finished {ray.get(done)}", flush=True)
        except Exception as error:  # the run's own, or a lost worker's: the others go on
            print(f"failed {jobs[done][3]}: {type(error).__name__}: {error}", flush=True)


# -- the report --------------------------------------------------------------------------------------
def _load(out: Path, task: str, methods: list[str]) -> dict[str, list[dict]]:
    runs: dict[str, list[dict]] = {name: [] for name in methods}
    for path in sorted((out / task).glob("*.json")):
        record = json.loads(path.read_text())
        if record["method"] in runs:
            runs[record["method"]].append(record)
    return {name: records for name, records in runs.items() if records}


def report(out: Path, folder: Path, tasks: list[str], methods: list[str]) -> None:
    """One learning-curve PNG per task and a markdown table of the finished runs of ``methods``
    (in that order), into ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly

    if not any(_load(out, task, methods) for task in tasks):
        raise SystemExit(f"no finished runs of {', '.join(methods)} in {out}/: nothing to report")
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["| task | method | seeds | final return | success | median steps to threshold |",
            "|---|---|---:|---:|---:|---:|"]
    for task in tasks:
        runs = _load(out, task, methods)
        if not runs:
            continue
        threshold = gym.spec(latent_envs.find_task(task).env_id).reward_threshold
        grid = np.linspace(0, max(r["env_steps"] for rs in runs.values() for r in rs), 101)
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, records in runs.items():
            # from every run's first point (a warm start's steps come before it) on, flat beyond its last
            started = grid >= max(r["curve"][0][0] for r in records)
            curves = np.array([np.interp(grid[started], *np.array(r["curve"]).T) for r in records])
            point, interval = rly.get_interval_estimates({name: curves}, lambda x: np.mean(x, axis=0), reps=2000)
            ax.plot(grid[started], point[name], label=f"{name} ({len(records)})")
            ax.fill_between(grid[started], interval[name][0], interval[name][1], alpha=0.2)
            finals = np.array([np.mean(r["final_returns"]) for r in records])
            success, steps = "-", "-"
            if threshold is not None:
                success = f"{np.mean(finals >= threshold):.0%}"
                reached = [next((x for x, y in r["curve"] if y >= threshold), None) for r in records]
                reached = [x for x in reached if x is not None]
                steps = f"{np.median(reached):,.0f}" if reached else "-"
            rows.append(f"| `{task}` | {name} | {len(records)} | {finals.mean():.2f} ± {finals.std():.2f} | "
                        f"{success} | {steps} |")
        if threshold is not None:
            ax.axhline(threshold, color="k", ls="--", lw=1)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("return (10 episodes)")
        ax.set_title(f"{task}: mean and 95% CI over seeds", fontsize=9)
        ax.legend(fontsize=7)
        fig.savefig(folder / f"{task.removesuffix('-v0')}.png", dpi=100, bbox_inches="tight")
        plt.close(fig)
    (folder / "table.md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS), help="task ids (default: the paper's 8)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), help="methods (see the docstring)")
    parser.add_argument("--seeds", nargs="+", default=["0-9"], help="seeds and ranges (default 0-9)")
    parser.add_argument("--out", default="docs/compare/runs", help="one JSON per run (the report's records are kept "
                        "in the repository, the latent searches' output folders beside them are not)")
    parser.add_argument("--scale", type=float, default=1.0, help="budget factor (1: the paper's; small for a check)")
    parser.add_argument("--address", help="an existing Ray cluster (default: a local Ray)")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default all)")
    parser.add_argument("--report", help="write the figures and table of the finished runs of --methods into this "
                        "folder")
    args = parser.parse_args()
    out = Path(args.out)
    if args.report:
        report(out, Path(args.report), args.tasks, args.methods)
    else:
        run(args.tasks, args.methods, parse_seeds(args.seeds), out, args.scale, args.address, args.num_cpus)


if __name__ == "__main__":
    main()
