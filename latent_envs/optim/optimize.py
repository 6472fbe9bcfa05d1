"""Latent behaviour optimization end to end: search a latent task, evaluate, save (``latent-envs optimize``).

``optimize(ID)`` searches the latent codes of a latent task (``latent_envs/Latent<Task>-v0``, or
any Gymnasium id with a decoder of its own, through ``latent_envs/Latent-v0``) with one of four
algorithms and writes, into ``out``:

- ``curve.csv`` / ``curve.png``: per generation, the environment steps used so far, the best
  and mean return of the generation's evaluations, and the current solution's return on
  ``curve_episodes`` fresh episodes (evaluation steps are not counted as used). The solutions
  of :data:`CURVE_BATCH` generations are scored together, in one batched rollout (the same
  episodes as one by one, at a fraction of the wall time), so the latest rows' solution return
  is NaN until their batch is scored (with ``until_solved``, every generation is scored at once);
- ``solution.npz``: the solution's latent code, its action in the env's action space and the
  policy weights (decoded, or refined past the decoder with ``refine``);
  ``summary.json``: the run and its final ``final_episodes``-episode return;
- with ``video``, the solution's first final-evaluation episode rendered to a GIF (or MP4).

The folder is validated, created and locked before the search, ``curve.csv`` is rewritten
(atomically) every generation, and a folder that holds another run is refused unless
``overwrite``. Latent codes and actions are float32; ``summary.json`` and the printed
solution hold each as the shortest decimal that reads back as the same float32.

Settings (:mod:`latent_envs.optim.settings`): ``"default"``, the package's per task (a warm
start, then CMA-ES), or ``"paper"``, the paper's Latent PGPE of the family; ``algo``,
``generations``, ``warm_start`` and ``refine`` change them (see :func:`resolve_settings`). Algorithms: ``pgpe``
(:class:`latent_envs.optim.PGPE`) and ``cma`` (CMA-ES of the ``cma`` package, the settings'
population and initial spread), both on the vector env, one batched rollout per generation;
``ppo`` and ``sac`` (Stable-Baselines3 on :class:`~latent_envs.LatentActionEnv`, one code per
step, ``generations x popsize`` steps). With ``refine`` the search goes on in the decoded
policy's weights (``"weights"``: Parameter PGPE; ``"sac"``: SAC with the decoded policy as its
actor; see :mod:`latent_envs.optim.settings`): its rows continue the curve, and the solution's
latent code is then where the refinement started.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from .._checks import check_integer
from .._io import atomic_write, run_lock, safe_name, writable_folder
from ..device import Device, resolve_device
from ..envs import LATENT_ID
from ..envs.catalogue import find_task, load_family, names_task, parse_task_id
from ..envs.gym_family import import_env_module
from ..latent.decoder import load_decoder
from ..latent.latent_env import LatentActionEnv, LatentVectorEnv
from ..rollout.policies import MLPPolicyFamily, play_episode
from . import PGPE
from .settings import ALGOS, SAC_REFINE, SearchSettings, SearchSource, SettingsName, search_settings

#: what ``latent-envs optimize`` searches without an id
QUICK_TRIAL = "latent_envs/LatentMountainCarStandard-v0"
#: the most episodes of the final and of each curve evaluation
MAX_EPISODES = 1_000_000
#: evaluation episodes start from seeds at and above this; the latent envs draw training seeds below it
EVAL_SEED = 2**31
#: generations whose curve evaluations share one batched rollout (one with ``until_solved``)
CURVE_BATCH = 8


@dataclass
class OptimizeResult:
    """What :func:`optimize` found and measured."""

    env_id: str
    algo: str
    decoder: str
    seed: int
    latent_code: np.ndarray  #: the latent search's solution, in the decoder's latent space
    action: np.ndarray  #: the same, in the env's action space
    final_returns: np.ndarray  #: ``(final_episodes,)`` returns of the solution
    env_steps: int  #: environment steps used by the search
    curve: list[dict[str, float]] = field(default_factory=list)
    out: Path | None = None
    settings: SearchSettings | None = None  #: the search's settings, ``algo`` and ``generations`` included
    budget: int | None = None  #: the env steps the search was allowed (None: its generations bound it)
    #: why the search stopped before its settings' end: ``"budget"`` (the next batch might not have
    #: fitted) or ``"solved"`` (``until_solved``); None: it ran to its end
    stopped: str | None = None
    #: the solution's policy weights: the latent code decoded, or the refinement's (``refine``)
    params: np.ndarray | None = None

    @property
    def final_return(self) -> float:
        """The mean of ``final_returns``."""
        return float(self.final_returns.mean())


def latent_ids(env_id: str) -> tuple[str, str]:
    """``(latent id, task id)`` of a latent id, or of a plain task id (taken as its twin); a ValueError
    naming ``list_tasks(latent=True)`` for any other id."""
    try:
        task = find_task(parse_task_id(env_id)[0])
    except ValueError:
        raise ValueError(f"unknown latent task {env_id!r}; see latent_envs.list_tasks(latent=True)") from None
    return task.latent_env_id, task.id


def optimize(
    env_id: str = QUICK_TRIAL,
    decoder: str | os.PathLike | None = None,
    algo: str | None = None,
    generations: int | None = None,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    final_episodes: int = 100,
    curve_episodes: int = 10,
    progress: bool | None = None,
    overwrite: bool = False,
    video: str | os.PathLike | None = None,
    device: Device = "cpu",
    warm_start: int | None = None,
    settings: SettingsName | SearchSettings = "default",
    budget: int | None = None,
    until_solved: bool = False,
    refine: str | None = None,
) -> OptimizeResult:
    """Search ``env_id``'s latent codes with ``algo``; see the module docstring for the outputs.

    Args:
        env_id: a latent task id (a plain task id means its latent twin), or the Gymnasium id
            of an env outside the catalogue whose ``decoder`` ``pretrain(env=...)`` made.
        decoder: a bundled name or a path (default: the task's bundled decoder).
        algo: one of :data:`ALGOS` (default: the settings').
        generations: search generations (default: the settings'); SB3 algorithms take
            ``generations x popsize`` steps.
        seed: seed of the search and its episodes. The vector env is reset with ``seed`` (sub-env
            ``i`` from ``seed + i``, Gymnasium's rule; restart ``r`` with ``seed + r``, so the
            restarts share their generations' start states, shifted by ``r`` sub-envs); the warm
            start, the choice among restarts and the refinement run their episodes from the
            seeds after the first generation's, in that order.
        out: output folder (default ``runs/optimize/<task>-<algo>-seed<seed>``).
        final_episodes: episodes of the final evaluation (their seeds start at :data:`EVAL_SEED`).
        curve_episodes: episodes of the per-generation evaluation of the current solution (0: none).
        progress: a progress bar per generation (default: on a terminal).
        overwrite: replace the outputs of another run in ``out`` (otherwise a ValueError).
        video: a ``.gif`` (or ``.mp4``, with imageio-ffmpeg) path for the solution's episode.
        device: where the codes are decoded, the rollouts' policy forward runs and SB3's networks
            train (see :mod:`latent_envs.device`); the physics and the video stay on the CPU.
        warm_start: codes of the warm start (default: the settings'; 0: none, PGPE and CMA-ES
            start at the box's centre). They are drawn uniformly from the action space (seeded by
            ``seed``) and scored in one batched rollout (in batches under a budget), the settings'
            ``warm_top`` best again on ``warm_episodes`` episodes; the best is where the search
            starts. Their env steps count in the budget, as generation 0 of the curve.
        settings: ``"default"`` (the package's for the task), ``"paper"`` (the paper's Latent PGPE
            of the family) or a :class:`~latent_envs.optim.SearchSettings`.
        budget: the most env steps the whole search may use (warm start, generations, restarts,
            selection, refinement; the curve's and the final evaluation's episodes are not counted). A batch of
            episodes runs only if it fits in the worst case, every episode running the whole time
            limit (a first look its ``warm_steps``, a generation's episode its ``search_steps``), so
            the search never exceeds it; the warm start takes at most half of it, looking at its codes
            in batches, as many as still fit. The search then stops where it is, with the solution it holds
            (see :class:`OptimizeResult` ``stopped``); a latent search that the budget stops is not
            refined. The budget must pay for one generation and, with a warm start, for one first
            look in its half. Default: none, the settings' generations bound the search.
        until_solved: stop as soon as the curve's evaluation of the solution reaches the task's
            ``reward_threshold`` (needs one, and ``curve_episodes``).
        refine: ``"weights"`` (Parameter PGPE) or ``"sac"`` (SAC, its actor the decoded policy):
            once the latent search ends, go on in the decoded policy's weights (see
            :mod:`latent_envs.optim.settings`); default: the settings' (``"none"``: no refinement).
    """
    if algo is not None and algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; known: {', '.join(ALGOS)}")
    device = resolve_device(device)
    loaded = load_decoder(decoder) if decoder is not None else None
    task: SearchSource
    if loaded is None or names_task(env_id):  # a task, through its latent twin
        latent_id, task_id = latent_ids(env_id)
        task = find_task(task_id)
        if loaded is None and "decoder" not in gym.spec(latent_id).kwargs:
            raise ValueError(f"{task_id} is a task on {task.family}, an env outside the catalogue: pass the decoder "
                             f"pretrain made for {task.family} (decoder=, --decoder)")
        kwargs = {} if decoder is None else {"decoder": decoder}
        threshold = success_threshold(task_id)
    else:  # any Gymnasium env, through the generic latent env on the decoder made for it
        family = loaded.family.spec
        task_id = import_env_module(env_id)
        if task_id not in family.task_ids:
            raise ValueError(f"decoder {loaded!r} is for {family.name}, not {env_id}")
        latent_id, task = LATENT_ID, family  # the family holds its env's search settings
        kwargs = {"env": task_id, "decoder": loaded}
        with contextlib.closing(family.make_env(task_id)) as env:
            threshold = env.spec.reward_threshold if env.spec is not None else None
    spec = loaded.family.spec if loaded is not None else load_family(task.family)

    def make_env() -> gym.Env:
        return spec.make_env(task_id, render_mode="rgb_array")
    settings = resolve_settings(settings, task, algo, generations, warm_start, refine)
    refiner = settings.refiner(task.pgpe)  # Parameter PGPE around the decoded policy
    check_integer("final_episodes", final_episodes, 1, MAX_EPISODES + 1)
    check_integer("curve_episodes", curve_episodes, 0, MAX_EPISODES + 1)
    algo, generations, warm_start = settings.algo, settings.generations, settings.warm_start
    if until_solved and (threshold is None or not curve_episodes):
        raise ValueError(f"until_solved needs a reward_threshold ({task_id} has {threshold}) and curve_episodes "
                         f"(got {curve_episodes}): the curve's evaluation of the solution is what reaches it")
    if video is not None:
        _check_video(Path(video), task_id, make_env)
    envs: LatentVectorEnv = gym.make_vec(latent_id, num_envs=settings.popsize, device=device,
                                         max_steps=settings.search_steps, **kwargs).unwrapped
    # the search's and the warm start's episode seeds stay below EVAL_SEED
    seed_limit = (EVAL_SEED - settings.restarts - envs.num_envs * envs.episodes - settings.warm_start_episodes
                  - settings.selection_episodes - settings.refine_episodes(refiner["popsize"], envs.episodes))
    seed = check_integer("seed", seed, 0, seed_limit)
    dec = envs.decoder
    name = str(decoder) if decoder is not None else gym.spec(latent_id).kwargs["decoder"]
    if out is not None and not str(out):
        raise ValueError("out must name the run's folder, got ''")
    out = Path(out) if out is not None else Path("runs/optimize") / f"{safe_name(task_id)}-{algo}-seed{seed}"

    horizon = spec.max_episode_steps
    ledger = _Budget(budget, horizon, settings.popsize * envs.episodes, settings.search_steps,
                     look=min(settings.warm_steps or horizon, horizon) if warm_start else 0)
    curve: list[dict[str, float]] = []
    trail: list[tuple[np.ndarray, float]] = []  # each restart's latest solution and generation mean
    unscored: list[np.ndarray] = []  # the policy weights of the curve's latest rows' solutions, to score
    every = 1 if until_solved else CURVE_BATCH
    shown: dict[str, str] = {}  # the progress bar's latest scored solution return

    def score_curve() -> None:
        """Score the solutions of the curve's unscored rows on ``curve_episodes`` episodes each, row
        ``g``'s from seed ``EVAL_SEED + final_episodes + g * curve_episodes`` on (after the final
        evaluation's), all in one batched rollout."""
        if not unscored:
            return
        rows = curve[len(curve) - len(unscored):]
        first = EVAL_SEED + final_episodes + (len(curve) - len(unscored)) * curve_episodes
        seeds = first + np.arange(len(unscored) * curve_episodes)
        returns = envs.evaluate_params(np.repeat(unscored, curve_episodes, axis=0), seeds, 1).returns[task_id]
        for row, value in zip(rows, returns[:, 0].reshape(len(unscored), curve_episodes).mean(axis=1), strict=True):
            row["solution_return"] = float(value)
        unscored.clear()
        shown["solution"] = f"{rows[-1]['solution_return']:.2f}"

    def record(rewards: np.ndarray, steps: int, solution: np.ndarray, restart: int | None = None,
               weights: bool = False) -> None:
        used = ledger.spend(steps)
        if restart is not None:
            trail[restart:] = [(solution, float(np.mean(rewards)))]
        curve.append({"generation": len(curve) + (0 if warm_start else 1), "env_steps": used,
                      "best": float(np.max(rewards)), "mean": float(np.mean(rewards)), "solution_return": math.nan})
        if curve_episodes:  # weights copied: the search may update them in place
            unscored.append(np.array(solution) if weights else dec.decode(envs.latent_code(solution)[None], device)[0])
        if len(unscored) >= every:
            score_curve()
        _write_curve(out / "curve.csv", curve)
        bar.update()
        bar.set_postfix(best=f"{np.max(rewards):.2f}", mean=f"{np.mean(rewards):.2f}", **shown, steps=used)
        if until_solved and curve[-1]["solution_return"] >= threshold:
            raise _Stopped("solved", solution)

    with run_lock(out):
        _claim(out, overwrite)
        if video is not None:
            writable_folder(Path(video).parent, "the --video folder")
        began = time.perf_counter()
        refining = {None: 0, "weights": settings.refine_generations,
                    "sac": -(-settings.refine_steps // (settings.popsize * horizon))}[settings.refine]
        total = (generations * (1 + settings.restarts) + (1 if warm_start else 0) + (1 if settings.restarts else 0)
                 + (refining + 1 if settings.refine else 0))
        bar = tqdm(total=total, desc=f"{algo} on {task_id}", unit="gen",
                   disable=(not progress) if progress is not None else None)
        starts: list[np.ndarray | None] = [None]
        stopped, params = None, None
        try:
            try:
                starts = _warm_start(envs, settings, seed, record, ledger) if warm_start else starts
                runner = {"pgpe": _pgpe, "cma": _cma, "ppo": _sb3, "sac": _sb3}[algo]
                solutions = [runner(algo, envs, settings, seed + r, functools.partial(record, restart=r), start,
                                    ledger) for r, start in enumerate(starts[:1 + settings.restarts])]
                solution = (_select(envs, settings, solutions, seed, record, ledger) if len(solutions) > 1
                            else solutions[0])
            except _Stopped as stop:
                stopped, solution = stop.reason, stop.solution
                if stop.reason == "budget":
                    solution = _held(envs, settings, seed, record, ledger, trail, starts[0])
            space = envs.single_action_space
            action = np.clip(np.asarray(solution, dtype=np.float32), space.low, space.high)  # what a step applies
            code = envs.latent_code(action)
            if settings.refine and stopped is None:
                first = (seed + envs.num_envs * envs.episodes + settings.warm_start_episodes
                         + settings.selection_episodes)
                start, rows = dec.decode(code, device), functools.partial(record, weights=True)
                params, stopped = (_refine(envs, settings, refiner, first, rows, start, ledger)
                                   if settings.refine == "weights" else
                                   _refine_sac(envs, settings, first, rows, start, ledger))
        except _Stopped as stop:  # the refinement reached the threshold (every row is scored by then)
            stopped, params = stop.reason, stop.solution
        else:
            score_curve()
        finally:
            bar.close()
        params = dec.decode(code, device) if params is None else params
        final = envs.evaluate_params(params[None], np.array([EVAL_SEED]), final_episodes).returns[task_id][0]
        result = OptimizeResult(latent_id if latent_id != LATENT_ID else task_id, algo, name, seed, code, action,
                                final, ledger.used, curve, out, settings, budget, stopped, params)
        _save(result, time.perf_counter() - began, task_id, threshold)
        if video is not None:
            write_video(make_env, dec.family, params, Path(video), EVAL_SEED)
    return result


def resolve_settings(settings: SettingsName | SearchSettings, task: SearchSource, algo: str | None = None,
                     generations: int | None = None, warm_start: int | None = None,
                     refine: str | None = None) -> SearchSettings:
    """The search settings of ``task`` (a ``TaskSpec``, or a Gymnasium env's family): ``settings`` (a name:
    the task's) with the arguments that change them: an ``algo`` without a starting point (ppo, sac)
    drops the warm start and the restarts, ``warm_start`` caps ``warm_top`` at itself and the
    restarts at ``warm_top - 1``, ``refine="none"`` drops the refinement."""
    base = settings if isinstance(settings, SearchSettings) else search_settings(task, settings)
    changes: dict[str, Any] = {}
    if refine is not None:
        changes["refine"] = None if refine == "none" else refine
    if algo is not None:
        changes["algo"] = algo
    if generations is not None:
        changes["generations"] = generations
    if warm_start is not None:
        check_integer("warm_start", warm_start, 0)
        top = min(base.warm_top, warm_start)
        changes.update(warm_start=warm_start, warm_top=top, restarts=min(base.restarts, max(top - 1, 0)))
    return base.replace(**changes)


# -- the algorithms: each returns its solution (an action of the latent env) ----------------------
Record = Callable[[np.ndarray, int, np.ndarray], None]


class _Stopped(Exception):
    """The search stops before its settings' end: ``reason`` is ``"budget"`` or ``"solved"``, with
    the ``solution`` that reached the threshold."""

    def __init__(self, reason: str, solution: np.ndarray | None = None):
        super().__init__(reason)
        self.reason, self.solution = reason, solution


class _Budget:
    """The env steps a search has used against its ``limit`` (None: no limit). A batch of episodes
    runs only if it fits in the worst case, every episode running the whole ``horizon`` (a
    generation's episodes their ``search_steps``); the limit must pay for one ``generation`` of
    episodes and, in its half, for a warm start's first ``look`` at one code (0: no warm start)."""

    def __init__(self, limit: int | None, horizon: int, generation: int, search_steps: int | None = None,
                 look: int = 0):
        self.limit, self.horizon, self.used = limit, horizon, 0
        self.search_horizon = min(horizon, search_steps or horizon)  #: a generation's episodes' worst case
        if limit is None:
            return
        least = generation * self.search_horizon
        if check_integer("budget", limit) < least:
            raise ValueError(f"budget must pay for one generation: at least {least:,} env steps "
                             f"({generation} episodes of up to {self.search_horizon} steps), got {limit:,}")
        if limit < 2 * look:
            raise ValueError(f"budget must pay for the warm start's first look at a code in half of it: at least "
                             f"{2 * look:,} env steps (an episode of up to {look} steps), got {limit:,}")

    def spend(self, steps: int) -> int:
        self.used += steps
        return self.used

    def room(self, share: float = 1.0) -> float:
        """The env steps in ``share`` of what is left (inf without a limit)."""
        return math.inf if self.limit is None else max(0, int((self.limit - self.used) * share))

    def affordable(self, episodes: int, share: float = 1.0, horizon: int | None = None) -> int:
        """How many of ``episodes`` (of up to ``horizon`` steps, default the whole time limit) fit,
        in the worst case, in ``share`` of what is left."""
        return episodes if self.limit is None else min(episodes, int(self.room(share)) // (horizon or self.horizon))

    def require(self, episodes: int, horizon: int | None = None) -> None:
        """Stop the search (:class:`_Stopped`) unless ``episodes`` (of up to ``horizon`` steps) fit."""
        if self.affordable(episodes, horizon=horizon) < episodes:
            raise _Stopped("budget")


def _held(envs: LatentVectorEnv, settings: SearchSettings, seed: int, record: Record, budget: _Budget,
          trail: list[tuple[np.ndarray, float]], start: np.ndarray | None) -> np.ndarray:
    """The solution a search holds when its budget stops it: the restarts' solutions compared as
    :func:`_select` does if that fits, else the one whose latest generation scored best; the warm
    start's best code if no generation ran (the box's centre without a warm start)."""
    if len(trail) > 1:
        try:
            return _select(envs, settings, [solution for solution, _ in trail], seed, record, budget)
        except _Stopped as stop:  # the selection does not fit, or its best reached the threshold
            if stop.solution is not None:
                return stop.solution
    if trail:
        return max(trail, key=lambda entry: entry[1])[0]
    return np.zeros(envs.single_action_space.shape, np.float32) if start is None else start


def _steps(info: dict[str, Any]) -> int:
    return int(info["final_info"]["episode_lengths"].sum())


def _warm_start(envs: LatentVectorEnv, settings: SearchSettings, seed: int, record: Record,
                budget: _Budget) -> list[np.ndarray]:
    """The warm start's best actions (codes), best first: ``warm_start`` uniform ones scored on
    one episode each (of at most ``warm_steps`` steps), code ``i`` from seed ``first + i`` (the
    seeds after the search's first generation's), then the ``warm_top`` best on ``warm_episodes``
    episodes each, from the seeds after all the codes', ranked by that mean (without
    ``warm_top``, the one best); one generation of the curve. Under a budget the warm start has
    half of it, counted in the worst case (every first look all its ``warm_steps``, every second
    one the whole horizon): the codes run in batches, each as many as still fit beside the second
    looks the same proportions would reserve (all of them if everything fits), then the second
    looks in batches in what is left. Where episodes end early, most of the codes get looked at."""
    space, n, task = envs.single_action_space, settings.warm_start, envs.task_id
    actions = np.random.default_rng([seed, n]).uniform(space.low, space.high, (n, *space.shape)).astype(np.float32)
    codes = envs.latent_code(actions)
    top, k = settings.warm_top, settings.warm_episodes
    look = min(settings.warm_steps or budget.horizon, budget.horizon)
    worst, room = n * look + top * k * budget.horizon, budget.room(share=0.5)
    again = top if worst <= room else int(top * room) // worst  # the second looks reserved
    first = seed + envs.num_envs * envs.episodes

    def first_looks(i: int, j: int) -> tuple[np.ndarray, int]:
        result = envs.evaluate_codes(codes[i:j], first + np.arange(i, j), 1, settings.warm_steps)
        return result.returns[task][:, 0], int(result.lengths[task].sum())

    rewards, steps = _while_it_fits(first_looks, n, look, room, reserve=again * k * budget.horizon)
    order = np.argsort(-rewards, kind="stable")
    ranked = actions[order[:1]]
    if again:
        best = order[:top]

        def second_looks(i: int, j: int) -> tuple[np.ndarray, int]:
            result = envs.evaluate_codes(codes[best[i:j]], first + n + k * np.arange(i, j), k)
            return result.returns[task].mean(axis=1), int(result.lengths[task].sum())

        means, more = _while_it_fits(second_looks, len(best), k * budget.horizon, room - steps)
        steps += more
        ranked = actions[best[:len(means)][np.argsort(-means, kind="stable")]]
    record(rewards, steps, ranked[0])
    return list(ranked)


def _while_it_fits(score: Callable[[int, int], tuple[np.ndarray, int]], count: int, cost: int, room: float,
                   reserve: int = 0) -> tuple[np.ndarray, int]:
    """``score(i, j)`` (the values of items ``i..j-1`` and the env steps used) over ``range(count)``
    in batches, each of as many items as still fit, at ``cost`` env steps an item in the worst
    case, in ``room`` beside ``reserve`` after the steps used so far (all at once when ``room`` is
    unbounded; the first batch at least one item). The values, concatenated, and the steps."""
    values, used, i = [], 0, 0
    while i < count:
        fits = count - i if math.isinf(room) else int(room - used - reserve) // cost
        if fits < 1 and values:
            break
        j = min(count, i + max(fits, 1))
        batch, steps = score(i, j)
        values.append(batch)
        used, i = used + steps, j
    return np.concatenate(values), used


def _select(envs: LatentVectorEnv, settings: SearchSettings, solutions: list[np.ndarray], seed: int,
            record: Record, budget: _Budget) -> np.ndarray:
    """The best of the restarts' ``solutions``, each scored on ``warm_episodes`` episodes from the
    seeds after the warm start's; one generation of the curve."""
    space, task, k = envs.single_action_space, envs.task_id, settings.warm_episodes
    budget.require(len(solutions) * k)
    actions = np.clip(np.asarray(solutions, dtype=np.float32), space.low, space.high)
    first = seed + envs.num_envs * envs.episodes + settings.warm_start_episodes
    result = envs.evaluate_codes(envs.latent_code(actions), first + k * np.arange(len(actions)), k)
    means = result.returns[task].mean(axis=1)
    best = solutions[int(np.argmax(means))]
    record(means, int(result.lengths[task].sum()), best)
    return best


def _refine(envs: LatentVectorEnv, settings: SearchSettings, pgpe: dict[str, Any], first: int, record: Record,
            start: np.ndarray, budget: _Budget) -> tuple[np.ndarray, str | None]:
    """Parameter PGPE (``pgpe``: its keyword arguments) on the policy weights from ``start``, the
    decoded latent solution, candidate ``i`` of generation ``g`` scored on the latent env's episodes
    from seed ``first + (g * popsize + i) * episodes``; then the refined centre against ``start``
    on ``warm_episodes`` episodes (the same seeds). Returns the better of the two and ``"budget"``
    if the budget stopped the generations (each generation runs only if the comparison still fits
    after it; ``start`` itself, unscored again, if none fits)."""
    task, k, compare = envs.task_id, envs.episodes, 2 * settings.warm_episodes
    es = PGPE(start.astype(np.float64), **pgpe, seed=first)
    stopped = None
    for g in range(es.generations):
        if budget.affordable(es.popsize * k + compare) < es.popsize * k + compare:
            if g == 0:
                return start, "budget"
            stopped = "budget"
            break
        seeds = first + (g * es.popsize + np.arange(es.popsize)) * k
        result = envs.evaluate_params(es.ask().astype(np.float32), seeds, k)
        rewards = result.returns[task].mean(axis=1)
        es.tell(rewards)
        record(rewards, int(result.lengths[task].sum()), es.center.astype(np.float32))
    seed = first + es.generations * es.popsize * k
    return _best(envs, settings, [es.center.astype(np.float32), start], seed, record), stopped


def _best(envs: LatentVectorEnv, settings: SearchSettings, policies: list[np.ndarray], seed: int,
          record: Record) -> np.ndarray:
    """The best of ``policies`` (the refined ones, then their start) on ``warm_episodes`` episodes
    from ``seed`` (the same for each; a tie goes to the first); one generation of the curve."""
    scored = envs.evaluate_params(np.stack(policies), np.full(len(policies), seed), settings.warm_episodes)
    means = scored.returns[envs.task_id].mean(axis=1)
    best = policies[int(np.argmax(means))]
    record(means, int(scored.lengths[envs.task_id].sum()), best)
    return best


def _refine_sac(envs: LatentVectorEnv, settings: SearchSettings, first: int, record: Record, start: np.ndarray,
                budget: _Budget) -> tuple[np.ndarray, str | None]:
    """SAC (:data:`~latent_envs.optim.settings.SAC_REFINE`) on the task's plain env, seeded with
    ``first``, its actor the decoded policy ``start``, for ``refine_steps`` env steps (fewer where
    the budget, less the final comparison, holds fewer); a curve row every ``popsize`` episodes'
    worth of the time limit, with the actor's policy and the returns of the training episodes
    that ended in it. The actor's Gaussian starts at ``refine_action_std`` where it is set. Then
    the actor's last policy (with ``refine_keep="best"`` also that of the row whose training
    episodes scored best, where it is another) against ``start``, as :func:`_refine` compares them."""
    sb3 = _require("stable_baselines3", "stable-baselines3")
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    compared = 3 if settings.refine_keep == "best" else 2  # the policies of the final comparison, at most
    family, compare = envs.decoder.family, compared * settings.warm_episodes * budget.horizon
    steps = min(settings.refine_steps, budget.room() - compare)
    if steps < 1:
        return start, "budget"
    env = family.spec.make_env(envs.task_id)
    model = _quiet(sb3.SAC("MlpPolicy", env, seed=first, verbose=0, device=envs.device, **SAC_REFINE,
                           policy_kwargs={"net_arch": list(family.hidden), "activation_fn": torch.nn.ELU}))
    actor = model.actor
    linears = [*(m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)), actor.mu]
    with torch.no_grad():
        for module, (weight, bias) in zip(linears, family.linear_layers(start), strict=True):
            module.weight.copy_(weight)
            module.bias.copy_(bias)
        if settings.refine_action_std is not None:  # log_std is a linear head: a constant spread to start
            actor.log_std.weight.zero_()
            actor.log_std.bias.fill_(math.log(settings.refine_action_std))

    def policy() -> np.ndarray:
        return family.from_linear_layers([(m.weight, m.bias) for m in linears])

    row = envs.num_envs * budget.horizon

    class Rows(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.returns: list[float] = []  # of the episodes that ended since the last row
            self.current, self.last = 0.0, 0
            self.best: tuple[float, np.ndarray] | None = None  # the best row's mean and its policy

        def _on_step(self) -> bool:
            self.current += float(self.locals["rewards"][0])
            if self.locals["dones"][0]:
                self.returns.append(self.current)
                self.current = 0.0
            if self.num_timesteps - self.last >= row or self.num_timesteps == steps:
                returns, now = np.array(self.returns or [self.current]), policy()
                if self.best is None or returns.mean() > self.best[0]:
                    self.best = (float(returns.mean()), now)
                record(returns, self.num_timesteps - self.last, now)
                self.returns, self.last = [], self.num_timesteps
            return self.num_timesteps < steps  # SB3 would finish its rollout of train_freq steps

    rows = Rows()
    try:
        model.learn(total_timesteps=steps, callback=rows)
    finally:
        env.close()
    refined = [policy()]
    if settings.refine_keep == "best" and rows.best is not None and not np.array_equal(rows.best[1], refined[0]):
        refined.append(rows.best[1])
    return (_best(envs, settings, [*refined, start], first + 1, record),
            "budget" if steps < settings.refine_steps else None)


def _pgpe(algo: str, envs: LatentVectorEnv, settings: SearchSettings, seed: int, record: Record,
          start_at: np.ndarray | None, budget: _Budget) -> np.ndarray:
    center = np.zeros(envs.single_action_space.shape) if start_at is None else start_at.astype(np.float64)
    es = PGPE(center, **settings.pgpe, seed=seed)
    envs.reset(seed=seed)
    for _ in range(es.generations):
        budget.require(envs.num_envs * envs.episodes, budget.search_horizon)
        _, rewards, _, _, info = envs.step(es.ask())
        es.tell(rewards)
        record(rewards, _steps(info), es.center)
    return es.center


def _cma(algo: str, envs: LatentVectorEnv, settings: SearchSettings, seed: int, record: Record,
         start_at: np.ndarray | None, budget: _Budget) -> np.ndarray:
    cma = _require("cma", "cma")
    space = envs.single_action_space
    es = cma.CMAEvolutionStrategy(
        np.zeros(space.shape) if start_at is None else start_at.astype(np.float64),
        settings.std_init,
        {
            "popsize": envs.num_envs,
            "seed": seed + 1,  # cma reads seed 0 as "random"
            "bounds": [list(space.low), list(space.high)],
            "verbose": -9,
        },
    )
    envs.reset(seed=seed)
    for _ in range(settings.generations):
        budget.require(envs.num_envs * envs.episodes, budget.search_horizon)
        candidates = np.asarray(es.ask())
        _, rewards, _, _, info = envs.step(candidates)
        es.tell(list(candidates), list(-rewards))
        record(rewards, _steps(info), np.asarray(es.result.xfavorite))
    return np.asarray(es.result.xfavorite)


def _sb3(algo: str, envs: LatentVectorEnv, settings: SearchSettings, seed: int, record: Record,
         start_at: np.ndarray | None, budget: _Budget) -> np.ndarray:
    sb3 = _require("stable_baselines3", "stable-baselines3")
    from stable_baselines3.common.callbacks import BaseCallback

    popsize = envs.num_envs
    env = LatentActionEnv(envs.task_id, envs.decoder, episodes=envs.episodes, normalize_action=envs.normalize_action,
                          max_steps=envs.max_steps)
    if algo == "ppo":  # a one-step bandit: short rollouts, no discounting
        model = sb3.PPO(
            "MlpPolicy", env, n_steps=popsize, batch_size=popsize, gamma=0.0, learning_rate=1e-3, seed=seed, verbose=0,
            device=envs.device,
        )
    else:
        model = sb3.SAC(
            "MlpPolicy",
            env,
            learning_starts=2 * popsize,
            batch_size=32,
            gamma=0.0,
            learning_rate=1e-3,
            seed=seed,
            verbose=0,
            device=envs.device,
        )
    _quiet(model)
    obs0 = np.zeros((1,) + env.observation_space.shape, dtype=np.float32)

    class Recorder(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rewards: list[float] = []
            self.steps = 0

        def _on_step(self) -> bool:
            self.rewards.append(float(self.locals["rewards"][0]))
            self.steps += int(self.locals["infos"][0]["episode_lengths"].sum())
            if len(self.rewards) == popsize:
                record(np.array(self.rewards), self.steps, model.predict(obs0, deterministic=True)[0][0])
                self.rewards, self.steps = [], 0
                if self.num_timesteps < total:  # the next generation's steps
                    budget.require(popsize * envs.episodes, budget.search_horizon)
            return True

    total = settings.generations * popsize
    try:  # whole rollouts of popsize steps
        model.learn(total_timesteps=total, callback=Recorder())
    finally:
        env.close()
    return model.predict(obs0, deterministic=True)[0][0]


def _quiet(model: Any) -> Any:
    """``model`` (an SB3 algorithm) with a logger that writes nowhere: SB3's own, at ``verbose=0``,
    makes an empty ``SB3-<date>`` folder in the temporary directory on every ``learn``."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _require(module: str, package: str, install: str = "pip install 'latent-envs[optim]'") -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ValueError(f"this needs {package}: {install}") from None


# -- outputs ----------------------------------------------------------------------------------
#: the files of a run; a folder holding any of them holds a run
OUTPUTS = ("curve.csv", "curve.png", "solution.npz", "summary.json")
_CURVE_FIELDS = ["generation", "env_steps", "best", "mean", "solution_return"]


def _claim(out: Path, overwrite: bool) -> None:
    """Refuse ``out`` if it holds another run's outputs, unless ``overwrite`` (they are removed)."""
    found = [name for name in OUTPUTS if (out / name).exists()]
    if found and not overwrite:
        raise ValueError(f"{out} holds another run ({', '.join(found)}); use another --out or pass --overwrite")
    for name in found:
        (out / name).unlink()


def float32_values(values: np.ndarray) -> list[float]:
    """float32 ``values`` as the shortest decimals that read back as the same float32s."""
    return [float(str(v)) for v in np.asarray(values, dtype=np.float32).ravel()]


_RENDER = "pip install 'latent-envs[render]'"


def _check_video(path: Path, task_id: str, make_env: Callable[[], gym.Env]) -> None:
    """A ValueError before the search unless ``path`` names a video file and the env of
    ``task_id``, ``make_env()``, renders here (one frame)."""
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"--video {path}: the file name must end in .gif or .mp4")
    _require("imageio", "imageio", _RENDER)
    if path.suffix.lower() == ".mp4":
        _require("imageio_ffmpeg", "imageio-ffmpeg for .mp4 (.gif needs none)", "pip install imageio-ffmpeg")
    if path.is_dir():
        raise ValueError(f"--video {path}: a folder, not a file path")
    env = None
    try:
        env = make_env()
        env.reset(seed=0)
        env.render()
    except Exception as error:  # the renderers fail in their own ways (mujoco.FatalError, pygame.error, ...)
        hint = "" if "pygame" in str(error) else " (a MuJoCo env without a display: set MUJOCO_GL=egl or osmesa)"
        raise ValueError(f"--video {path}: cannot render {task_id}{hint}: {type(error).__name__}: {error} "
                         f"({_RENDER} installs the renderers' packages)") from None
    finally:
        if env is not None:
            env.close()


def write_video(make_env: Callable[[], gym.Env], family: MLPPolicyFamily, params: np.ndarray, path: Path,
                seed: int) -> Path:
    """Render one episode (reset with ``seed``) of policy ``params`` on ``make_env()``, an env made
    with ``render_mode="rgb_array"``, to ``path`` (GIF or MP4, by its suffix), at its frame rate."""
    iio = _require("imageio.v3", "imageio", _RENDER)
    env = make_env()
    policy = family.to_module(params)
    try:
        obs, _ = env.reset(seed=seed)
        frames = [env.render()]
        play_episode(env, policy.act, obs, lambda *_: frames.append(env.render()))
        fps = env.metadata.get("render_fps") or 30
    finally:
        env.close()
    suffix = path.suffix.lower()
    options = {"duration": 1000 / fps, "loop": 0} if suffix == ".gif" else {"fps": fps}
    atomic_write(path, lambda tmp: iio.imwrite(tmp, np.stack(frames), extension=suffix, **options))
    return path


def _write_curve(path: Path, curve: list[dict[str, float]]) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=_CURVE_FIELDS)
            writer.writeheader()
            writer.writerows(curve)

    atomic_write(path, write)


def _save(result: OptimizeResult, seconds: float, task_id: str, threshold: float | None) -> None:
    out = result.out
    _write_curve(out / "curve.csv", result.curve)

    def write_npz(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(
                f,
                latent_code=result.latent_code,
                action=result.action,
                params=result.params,
                env_id=result.env_id,
                decoder=result.decoder,
            )

    atomic_write(out / "solution.npz", write_npz)
    summary = {k: v for k, v in asdict(result).items()
               if k not in ("curve", "out", "final_returns", "settings", "params")}
    summary.update(
        latent_code=float32_values(result.latent_code),
        action=float32_values(result.action),
        final_return_mean=result.final_return,
        final_return_std=float(result.final_returns.std()),
        final_episodes=len(result.final_returns),
        seconds=round(seconds, 2),
        settings=asdict(result.settings),
    )
    atomic_write(out / "summary.json", lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2) + "\n"))
    plot_curve(result.curve, out / "curve.png", f"{result.algo} on {task_id}", threshold=threshold)


def success_threshold(task_id: str) -> float | None:
    """The return at which task ``task_id`` counts as solved: its registered ``reward_threshold``."""
    return gym.spec(find_task(task_id).env_id).reward_threshold


def plot_curve(curve: list[dict[str, float]], path: Path, title: str, threshold: float | None = None) -> None:
    """Return against environment steps: the generation's best and mean, the solution's, and a
    dashed line at the success ``threshold`` if there is one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [row["env_steps"] for row in curve]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, [row["solution_return"] for row in curve], label="solution", lw=2)
    ax.plot(steps, [row["best"] for row in curve], label="generation best", alpha=0.6)
    ax.plot(steps, [row["mean"] for row in curve], label="generation mean", alpha=0.6)
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=1, label=f"solved ({threshold:g})")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title(title, fontsize=9)
    ax.legend()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight"))
    plt.close(fig)
