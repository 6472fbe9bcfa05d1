"""Latent optimization with the package's defaults on every latent task, over seeds, on Ray.

Each run is ``latent-envs optimize <latent id> --seed S`` (bundled decoder, the task's default
search, 100 final episodes, no per-generation curve as only the final return is read;
``--settings paper``: the paper's Latent PGPE), one Ray task of a
:func:`latent_envs.distributed.run_grid` grid in ``OUT/<settings>[-warm<N>]/``; finished runs
are read, not run again, so the benchmark resumes where it stopped. A solution is scored by its
**normalised return**, ``(R - lb_D) / (ub_D - lb_D)`` with the decoder's dataset bounds (its
card's ``recovery.bounds``), beside two measures of what the decoder holds: its recovery (the
best code of its grid, on that code's one episode) and the **ceiling**, the grid's five best codes
scored again on 100 fresh episodes (the protocol that scores a solution), the best of their means
(cached in ``OUT/ceiling-<task>.json``). The target is :data:`TARGET`, or :data:`SLACK` below the
ceiling where the ceiling is below :data:`TARGET` (below the recovery where no ceiling was
computed): one lucky episode of a grid code is no bar for a 100-episode mean.

    python benchmarks/defaults.py [--tasks ID ...] [--seeds 10] [--settings paper] [--warm-start N]
    python benchmarks/defaults.py --out runs/defaults --table   # only read finished runs
    python benchmarks/defaults.py --tasks Pendulum-v1 --decoder runs/pendulum   # any env, its decoder
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import latent_envs
from latent_envs._io import atomic_write
from latent_envs.distributed import GridRun, run_grid
from latent_envs.optim import SETTINGS
from latent_envs.optim.optimize import EVAL_SEED
from latent_envs.pretraining.latent_space import latent_grid

TARGET = 0.9  #: normalised return a run must reach, where the decoder's best codes reach it
SLACK = 0.05  #: elsewhere, a run must come this close to them
TOP = 5  #: grid codes scored again for the ceiling


def ceiling(task: str, decoder: str | None, cache: Path, compute: bool = True) -> float | None:
    """The best 100-episode mean return of the decoder grid's :data:`TOP` best single-episode codes.

    The grid is rolled out once for every task of the decoder's family (one batched evaluation
    scores them all); each task's ceiling is cached beside ``cache``, as ``ceiling-<Task>.json``,
    with the decoder it is of (a cache of another decoder is computed again); None if it is not
    cached and not ``compute``.
    """
    catalogue = decoder is None
    named = gym.spec(task).kwargs["decoder"] if catalogue else decoder
    if cache.exists() and json.loads(cache.read_text()).get("decoder") == named:
        return json.loads(cache.read_text())["ceiling"]
    if not compute:
        return None
    if catalogue:
        decoder, task = named, latent_envs.find_task(gym.spec(task).kwargs["env"]).id
    dec = latent_envs.load_decoder(decoder)
    tasks = list(dec.card["recovery"]["bounds"]) if catalogue else [task]
    box, seed = dec.card["recovery"]["box"], dec.card["recovery"]["episode_seed"]  # the recovery's grid and episodes
    codes = latent_grid(dec, box, seed)
    once = latent_envs.evaluate(tasks, dec.decode(codes), policy=dec.family, seed=seed).returns
    for name in tasks:
        best = codes[np.argsort(-once[name][:, 0], kind="stable")[:TOP]]
        value = float(latent_envs.evaluate(name, dec.decode(best), policy=dec.family, episodes=100,
                                           seed=EVAL_SEED).returns[name].mean(axis=1).max())
        path = cache.with_name(f"ceiling-Latent{name.removesuffix('-v0')}.json") if catalogue else cache
        atomic_write(path, lambda tmp, v=value: Path(tmp).write_text(json.dumps({"ceiling": v, "decoder": named})))
    return json.loads(cache.read_text())["ceiling"]


def bounds(task: str, decoder: str | None) -> tuple[float, float, float]:
    """``(lb_D, ub_D, recovery)`` of ``task`` in the card of ``decoder`` (default: its bundled one)."""
    if decoder is None:
        decoder, task = gym.spec(task).kwargs["decoder"], latent_envs.find_task(gym.spec(task).kwargs["env"]).id
    lb, ub, _, recovery = latent_envs.load_decoder(decoder).card["recovery"]["bounds"][task]
    return lb, ub, recovery


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=latent_envs.list_tasks(latent=True),
                        help="latent ids (default: all), or Gymnasium ids of --decoder")
    parser.add_argument("--decoder", help="a decoder made by pretrain --env, for Gymnasium ids")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--settings", choices=SETTINGS, default="default", help="optimize --settings")
    parser.add_argument("--warm-start", type=int, help="optimize --warm-start N (default: the settings')")
    parser.add_argument("--out", default="runs/defaults", help="one grid folder per variant")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default all)")
    parser.add_argument("--table", action="store_true", help="read finished runs only")
    parser.add_argument("--no-ceiling", action="store_true",
                        help="skip the ceiling (it rolls out the decoder's whole grid once: minutes)")
    args = parser.parse_args()
    root = Path(args.out) / (args.settings + (f"-warm{args.warm_start}" if args.warm_start is not None else ""))
    runs = {task: [GridRun(task, None, s, decoder=args.decoder, curve_episodes=0,
                           warm_start=args.warm_start, settings=args.settings)
                   for s in range(args.seeds)] for task in args.tasks}
    if not args.table:
        run_grid([r for rs in runs.values() for r in rs], root, num_cpus=args.num_cpus)
    print(f"| latent task | seeds | normalised return | median | target | seeds >= target | decoder recovery | "
          f"best of {TOP} grid codes, 100 episodes |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for task, task_runs in runs.items():
        lb, ub, recovery = bounds(task, args.decoder)
        summaries = [root / run.name / "summary.json" for run in task_runs]
        finals = [json.loads(path.read_text())["final_return_mean"] for path in summaries if path.exists()]
        scores = (np.array(finals) - lb) / (ub - lb)
        shown = f"{scores.mean():.2f} +- {scores.std():.2f} | {np.median(scores):.2f}" if scores.size else "- | -"
        name = task.removeprefix("latent_envs/").removesuffix("-v0")
        cache = Path(args.out) / f"ceiling-{name}.json"  # the decoder's, whatever the search
        compute = not (args.table or args.no_ceiling)
        best = ceiling(task, args.decoder, cache, compute)
        top = (best - lb) / (ub - lb) if best is not None else None
        shown_top = f"{top:.2f}" if top is not None else "-"
        held = top if top is not None else recovery
        target = TARGET if held >= TARGET else held - SLACK
        print(f"| `{name}` | {scores.size}/{args.seeds} | {shown} | {target:.2f} | {(scores >= target).sum()} | "
              f"{recovery:.2f} | {shown_top} |", flush=True)

if __name__ == "__main__":
    main()
