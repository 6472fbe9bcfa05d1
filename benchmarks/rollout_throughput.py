"""Rollout throughput: the batched engine against a plain Gymnasium loop, per family.

Run:  python benchmarks/rollout_throughput.py [--quick] [--families swimmer walker2d ...]

For each family, on the same random Medium policies (seed 0) and the family's first task:
- engine: ``latent_envs.evaluate`` over N policies, env-steps simulated per second;
- Gymnasium loop: one ``gym.make`` env, the policy called at every step (``to_module``),
  and the same loop without the policy (pre-drawn random actions: the env's own cost);
- Gymnasium's own env (the family's ``base_env``, with the keywords the family fixes), the
  same loop without the policy;
- for the MuJoCo families, the raw ``mj_step`` limit: one MjData stepped ``frame_skip``
  substeps per env-step with random controls and nothing else, on one core times the
  number of cores (perfect scaling); and a bare ``mujoco.batch.Batch`` of the engine's
  default chunk (1,024 simulations, or N if fewer) stepped the same way on every core: the
  physics the engine runs, without the policy, the resets and the features.
For reference, the env-only loop of Gymnasium's own scalar ``MountainCarContinuous-v0``; the
Mountain Car engine at other chunk sizes (episodes simulated at once: at 512 the chunk's
weights fit in the two cores' L2 caches, at 4,096, the default, they do not); its time per step
for 8 episodes at once (a search's generation: the per-step fixed cost); and the wall
time of evaluating 10,000 Medium Mountain Car policies on all four tasks (with Mountain Car
among ``--families``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import time

import gymnasium as gym
import mujoco
import mujoco.batch
import numpy as np
import torch

import latent_envs

POLICIES = {"mountaincar": 10_000, "reacher": 2_048, "hopper": 4_096, "halfcheetah": 512, "swimmer": 512,
            "walker2d": 4_096, "ant": 1_024, "inverteddoublependulum": 8_192, "pusher": 2_048}


def engine_rate(task: str, policies: np.ndarray, chunk_size: int | None = None) -> float:
    start = time.perf_counter()
    result = latent_envs.evaluate(task, policies, chunk_size=chunk_size, progress=False)
    elapsed = time.perf_counter() - start
    return result.lengths[latent_envs.find_task(task).id].sum() / elapsed


def gym_loop_rate(task: str, policies: np.ndarray, family: latent_envs.MLPPolicyFamily | None, budget: float,
                  **kwargs) -> float:
    """Env-steps/s of one env, calling the policy every step (or, with no family, random actions)."""
    env = gym.make(task, **kwargs)
    if family is not None:
        env = family.spec.wrap_env(env)  # as the policies see it
    actions = np.random.default_rng(0).uniform(-1, 1, (1000, *env.action_space.shape)).astype(np.float32)
    steps, start = 0, time.perf_counter()
    with torch.no_grad():
        for i, theta in enumerate(policies):
            net = family.to_module(theta) if family is not None else None
            obs, _ = env.reset(seed=i)
            for t in range(1000):
                action = net(torch.as_tensor(obs)).numpy() if net is not None else actions[t]
                obs, _, terminated, truncated, _ = env.step(action)
                steps += 1
                if terminated or truncated:
                    break
            if time.perf_counter() - start > budget:
                break
    return steps / (time.perf_counter() - start)


def raw_mj_step_rate(task: str, budget: float) -> float:
    """Env-steps/s of bare ``mj_step`` on one MjData (``frame_skip`` substeps, random controls)."""
    env = gym.make(task).unwrapped
    env.reset(seed=0)
    model, skip, data = env.model, env.frame_skip, mujoco.MjData(env.model)
    controls = np.random.default_rng(0).uniform(-1, 1, (4096, model.nu))
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < budget:
        for u in controls:
            data.ctrl[:] = u
            mujoco.mj_step(model, data, nstep=skip)
        steps += len(controls)
        mujoco.mj_resetData(model, data)
    return steps / (time.perf_counter() - start)


def raw_batch_rate(task: str, nsim: int, budget: float) -> float:
    """Env-steps/s of a bare ``mujoco.batch.Batch`` of ``nsim`` simulations on every core:
    random controls, ``frame_skip`` substeps a call, a reset every 1,000 steps; no policy."""
    env = gym.make(task).unwrapped
    env.reset(seed=0)
    batch = mujoco.batch.Batch(env.model, nsim)
    ctrl = batch.bind("ctrl")
    controls = np.random.default_rng(0).uniform(-1, 1, (16, nsim, env.model.nu))
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < budget:
        for t in range(1000):
            ctrl[:] = controls[t % 16]
            batch.step(nstep=env.frame_skip)
        steps += 1000 * nsim
        batch.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a tenth of the policies and time budgets")
    parser.add_argument("--families", nargs="+", choices=list(POLICIES), default=list(POLICIES), metavar="FAMILY",
                        help=f"the families to measure (default: all of {', '.join(POLICIES)})")
    args = parser.parse_args()
    scale = 0.1 if args.quick else 1.0
    cores = os.cpu_count() or 1
    print(
        f"{cores} CPU cores, torch {torch.__version__} ({torch.get_num_threads()} threads), mujoco {mujoco.__version__}"
    )
    header = (
        f"{'family':<24}{'task':<36}{'engine':>11}{'gym loop':>10}{'ratio':>8}{'env only':>10}{'ratio':>7}"
        f"{'Gymnasium':>11}{'ratio':>7}"
        f"{'raw 1 core x' + str(cores):>15}{'engine/it':>10}{'raw Batch':>16}{'engine/it':>10}"
        "   (env-steps/s)"
    )
    print(header)
    for name in args.families:
        n = POLICIES[name]
        family = latent_envs.policy_family(name, "medium")
        policies = family.init(0, range(max(8, int(n * scale))))
        task = latent_envs.list_tasks(name)[0]
        engine = engine_rate(task, policies)
        loop = gym_loop_rate(task, policies, family, budget=10 * scale)
        bare = gym_loop_rate(task, policies, None, budget=5 * scale)
        entry = latent_envs.load_family(name)
        own = gym_loop_rate(entry.base_env, policies, None, budget=5 * scale,
                            **getattr(importlib.import_module(entry.module).ENV, "env_kwargs", {}))
        if name == "mountaincar":
            raw_cols = f"{'-':>15}{'-':>10}{'-':>16}{'-':>10}"
        else:
            ideal = raw_mj_step_rate(task, budget=5 * scale) * cores
            measured = raw_batch_rate(task, min(len(policies), 1024), budget=5 * scale)
            raw_cols = f"{ideal:>15,.0f}{engine / ideal:>10.0%}{measured:>16,.0f}{engine / measured:>10.0%}"
        print(
            f"{name:<24}{task.split('/')[1]:<36}{engine:>11,.0f}{loop:>10,.0f}{engine / loop:>7.0f}x"
            f"{bare:>10,.0f}{engine / bare:>6.1f}x{own:>11,.0f}{engine / own:>6.1f}x{raw_cols}"
        )
    if "mountaincar" not in args.families:
        return
    reference = gym_loop_rate("MountainCarContinuous-v0", np.zeros((10_000, 1)), None, budget=5 * scale)
    print(f"Gymnasium's MountainCarContinuous-v0, env only: {reference:,.0f} env-steps/s")
    policies = latent_envs.policy_family("mountaincar", "medium").init(0, range(10_000))
    rates = {
        c: engine_rate(latent_envs.list_tasks("mountaincar")[0], policies, chunk_size=c)
        for c in (512, 1024, 2048, 4096, 8192)
    }
    print(
        "Mountain Car engine by chunk size: "
        + ", ".join(f"{c:,}: {r / 1e6:.2f}M" for c, r in rates.items())
        + " env-steps/s"
    )
    few = policies[:8]  # what one generation of a search runs: the engine's fixed cost per step
    start = time.perf_counter()
    lengths = latent_envs.evaluate(latent_envs.list_tasks("mountaincar")[0], few, progress=False).lengths
    per_step = (time.perf_counter() - start) / max(int(v.max()) for v in lengths.values())
    print(f"Mountain Car engine, {len(few)} episodes at once: {per_step * 1e3:.2f} ms per step")
    start = time.perf_counter()
    latent_envs.evaluate(latent_envs.list_tasks("mountaincar"), policies, progress=False)
    print(f"10,000 Medium Mountain Car policies on all four tasks: {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
