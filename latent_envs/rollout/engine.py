"""The batched rollout engine: many policies, full episodes, every task of a family at once.

``evaluate`` runs ``N`` policies for ``episodes`` episodes each. Episode ``j`` of policy ``i``
starts where ``env.reset(seed=seed + i * episodes + j)`` of the registered Gymnasium env
starts, and its observations, rewards and terminations are those of that env step for step
(the physics and the rewards are the same functions, here on a batch). Replay one in the env as
the policies see it (``make_env``: actions in ``[-1, 1]``, rescaled where the env's box is another)::

    env = load_family(family).make_env(task_id)
    obs, _ = env.reset(seed=seed + i * episodes + j)
    net = policy_family(family, size).to_module(policies[i])
    while True:
        obs, r, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).detach().numpy())
        if terminated or truncated:
            break

All tasks are scored from one rollout: an episode runs until every task's termination has
fired (or the time limit), each task counting only its own part. Episodes run in chunks with
one Python loop over time steps: a batched policy forward (torch, on its intra-op threads),
then one batched physics step — vectorized numpy for Mountain Car, ``mujoco.batch.Batch`` of
``frame_skip`` substeps on MuJoCo's thread pool for the others. Finished episodes drop out.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from .._checks import MAX_SEED, check_integer, check_memory
from .._io import read_rows
from ..device import Device, resolve_device
from ..envs.base import Simulator, Task
from ..envs.catalogue import FAMILY_NAMES, find_task, load_family, names_task, parse_task_id
from ..envs.family import Family
from .policies import MLPPolicyFamily, policy_family

_CHUNK_BYTES = 512 * 2**20  # parameter bytes of one chunk, at most
_BLOCK_BYTES = 32 * 2**20  # parameter bytes read from the input at a time
_EPISODES_PER_THREAD = 64  # MuJoCo episodes per simulation thread, at least
_FORWARD_WORK_PER_THREAD = 2**20  # policy parameters x episodes per policy-forward thread, at least


class _ByTask(dict):
    """A dict keyed by short task id that also answers to ``latent_envs/<id>`` and
    ``latent_envs:latent_envs/<id>``."""

    def __missing__(self, key: str) -> np.ndarray:
        try:
            short, latent = parse_task_id(key)
        except (TypeError, ValueError):
            raise KeyError(key) from None
        if latent or short == key or short not in self:
            raise KeyError(key)
        return self[short]


@dataclass(frozen=True)
class Evaluation:
    """Returns and lengths of ``N`` policies x ``episodes`` episodes, per task.

    ``returns[task]`` and ``lengths[task]`` are ``(N, episodes)`` arrays, keyed by the task id
    as in ``tasks`` (``"MountainCarSpeed-v0"``; the namespaced id works too); episode ``j`` of
    policy ``i`` was started with ``reset(seed=seed + i * episodes + j)`` (or ``seed[i] + j``
    for per-policy seeds).
    """

    tasks: tuple[str, ...]
    returns: Mapping[str, np.ndarray]
    lengths: Mapping[str, np.ndarray]
    seed: int | np.ndarray
    episodes: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "returns", _ByTask(self.returns))
        object.__setattr__(self, "lengths", _ByTask(self.lengths))

    def mean_returns(self) -> dict[str, np.ndarray]:
        """``(N,)`` mean return per policy, per task."""
        return {t: r.mean(axis=1) for t, r in self.returns.items()}

    def summary(self) -> str:
        """A plain-text table: per task, the spread of mean returns over policies."""
        rows = [f"{'task':<28}{'mean':>10}{'std':>10}{'min':>10}{'max':>10}{'mean len':>10}"]
        for t in self.tasks:
            r, n = self.returns[t].mean(axis=1), self.lengths[t].mean()
            rows.append(f"{t:<28}{r.mean():>10.3f}{r.std():>10.3f}{r.min():>10.3f}{r.max():>10.3f}{n:>10.1f}")
        return "\n".join(rows)


def resolve_tasks(tasks: str | Sequence[str], policy: str | MLPPolicyFamily | None) -> tuple[Family, list[Task]]:
    """The family the policies belong to and its compiled ``tasks``: the policy family's, else the
    catalogue family of the first task."""
    ids = [tasks] if isinstance(tasks, str) else list(tasks)
    if not ids:
        raise ValueError("no tasks given")
    if isinstance(policy, MLPPolicyFamily):
        family = policy.spec
    else:
        t = ids[0]
        outside = isinstance(t, str) and t in gym.registry and not names_task(t)  # an env outside the catalogue
        on = find_task(t).family if not outside else t  # a ValueError for an unknown task
        if outside or on not in FAMILY_NAMES:  # the env, or a task of the user's on it
            raise ValueError(f"{t!r} is {'a task on ' if not outside else ''}a Gymnasium env outside the catalogue: "
                             "pass its policy family as policy= (a decoder's .family, or "
                             "policy_family(profile_env(id)[0], size))")
        family = load_family(on)
    return family, [Task.of(spec) for spec in family.find_tasks(ids)]


def resolve_policy(family: Family, num_params: int, policy: str | MLPPolicyFamily | None) -> MLPPolicyFamily:
    """The policy family of ``(N, num_params)`` policies of ``family``: ``policy`` itself, the size it
    names, or the size with ``num_params`` parameters."""
    if isinstance(policy, MLPPolicyFamily):
        return policy
    if policy is not None:
        return policy_family(family, policy)
    sizes = {name: policy_family(family, name) for name in family.policy_sizes}
    matches = [f for f in sizes.values() if f.num_params == num_params]
    if not matches:
        known = ", ".join(f"{n}={f.num_params}" for n, f in sizes.items())
        raise ValueError(f"policies have {num_params} parameters; {family.name} policy sizes have {known}")
    return matches[0]


def evaluate(
    tasks: str | Sequence[str],
    policies: np.ndarray | torch.Tensor,
    *,
    policy: str | MLPPolicyFamily | None = None,
    episodes: int = 1,
    seed: int | Sequence[int] | np.ndarray = 0,
    max_steps: int | None = None,
    threads: int | None = None,
    chunk_size: int | None = None,
    progress: bool | None = None,
    device: Device = "cpu",
    vectorization: str = "sync",
    on_observe: Callable[[np.ndarray], object] | None = None,
) -> Evaluation:
    """Evaluate ``policies`` on ``tasks`` for full episodes.

    Args:
        tasks: a task id or ids of one family (``"MountainCarStandard-v0"``, with or without
            the ``latent_envs/`` namespace); or the Gymnasium id of a ``policy`` family made
            from any env (:class:`~latent_envs.envs.gym_family.GymFamily`), its one task.
        policies: ``(N, P)`` flat parameter vectors (numpy, torch or a ``np.memmap``; read
            chunk by chunk).
        policy: the policy size (``"small"``, ``"medium"``, ``"large"``) or family; by default
            the size whose parameter count is ``P``. A GymFamily's policies (e.g. a decoder's
            ``family``) step through Gymnasium's vector envs, ``chunk_size`` sub-envs at once.
        episodes: episodes per policy.
        seed: episode ``j`` of policy ``i`` starts as ``reset(seed=seed + i * episodes + j)``;
            or ``(N,)`` seeds, one per policy: its episode ``j`` starts at ``seed[i] + j``.
        max_steps: each episode ends after at most this many steps (default: the family's
            horizon, which also bounds it), as if its time limit were shorter: a first look at
            many policies.
        threads: threads at most, for the simulation and the policy forward (default: the CPUs
            this process may use, at most ``torch.get_num_threads()``); small chunks use fewer.
        chunk_size: episodes simulated at once (default: the family's, within memory and cache).
        progress: show a progress bar (default: when writing to a terminal).
        device: where the policy forward runs (``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"``,
            see :mod:`latent_envs.device`); the physics stays on the CPU.
        vectorization: for a GymFamily, ``"sync"`` or ``"async"`` sub-envs (Gymnasium's).
        on_observe: called with the ``(n, S)`` observations of the running episodes before each step.

    Returns:
        An :class:`Evaluation` with ``(N, episodes)`` returns and lengths per task.
    """
    family, compiled = resolve_tasks(tasks, policy)
    device = resolve_device(device)
    if not hasattr(policies, "shape") or len(policies.shape) != 2:
        shape = getattr(policies, "shape", None)
        raise ValueError(f"policies must be an (N, P) array, got {type(policies).__name__} of shape {shape}")
    policy_fam = resolve_policy(family, int(policies.shape[1]), policy)
    n_policies = int(policies.shape[0])
    if n_policies == 0:
        raise ValueError("no policies to evaluate (N = 0)")
    check_integer("episodes", episodes)
    horizon = family.max_episode_steps
    if max_steps is not None:
        horizon = min(horizon, check_integer("max_steps", max_steps))
    for name, value in (("chunk_size", chunk_size), ("threads", threads)):
        if value is not None:
            check_integer(name, value)
    starts = episode_seeds(seed, n_policies, episodes)
    policy_fam.check(policies)  # a pass over every row: after the cheap checks
    total = n_policies * episodes

    limit = max(1, _CHUNK_BYTES // (4 * policy_fam.num_params))
    capacity = max(1, min(chunk_size or family.default_chunk(vectorization), limit, total))
    sim_threads, torch_threads = _thread_counts(threads, capacity, policy_fam.num_params)
    source = policies.detach().cpu().numpy() if isinstance(policies, torch.Tensor) else policies
    returns = {t.spec.id: np.zeros(total) for t in compiled}
    lengths = {t.spec.id: np.zeros(total, dtype=np.int64) for t in compiled}
    bar = tqdm(total=total, unit="episode", desc=f"evaluate {family.name}", leave=False,
               disable=(not progress) if progress is not None else None)
    with bar, contextlib.closing(family.simulator(capacity, sim_threads, vectorization)) as sim, \
            _torch_threads(sim.torch_threads or torch_threads):
        _run(sim, policy_fam, source, episodes, starts.ravel(), compiled, horizon, returns, lengths,
             bar.update, device, on_observe)
    shape = (n_policies, episodes)
    return Evaluation(
        tasks=tuple(t.spec.id for t in compiled),
        returns={t: r.reshape(shape) for t, r in returns.items()},
        lengths={t: n.reshape(shape) for t, n in lengths.items()},
        seed=starts[:, 0].copy() if np.ndim(seed) else int(seed),
        episodes=episodes,
    )


def episode_seeds(seed: int | Sequence[int] | np.ndarray, n: int, episodes: int) -> np.ndarray:
    """``(n, episodes)`` int64 reset seeds: ``seed + i * episodes + j``, or ``seed[i] + j`` for
    one seed per policy; every seed must be a non-negative integer below 2**63."""
    wrong = f"seed must be a non-negative integer or {n} of them (one per policy), got {seed!r}"
    # seeds, then returns and lengths per task and their reshaped copies: bound before any of them
    check_memory(f"the seeds and results of {n:,} x {episodes:,} episodes", n * episodes * 8 * 4)
    if np.ndim(seed) == 0:
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(wrong)
        first, last = int(seed), int(seed) + n * episodes - 1
    else:
        first = np.asarray(seed)
        if first.shape != (n,) or first.dtype.kind not in "iu" or (first < 0).any():
            raise ValueError(wrong)
        last = int(first.max()) + episodes - 1
    if last >= MAX_SEED:
        raise ValueError(f"seed {seed!r} is too large: its episode seeds would run to {last}, above 2**63 - 1")
    if np.ndim(first) == 0:
        return first + np.arange(n * episodes, dtype=np.int64).reshape(n, episodes)
    return first.astype(np.int64)[:, None] + np.arange(episodes, dtype=np.int64)


def _thread_counts(threads: int | None, capacity: int, num_params: int) -> tuple[int, int]:
    """``(simulation threads, policy-forward threads)`` for a chunk of ``capacity`` episodes.

    At most ``threads``, by default the CPUs this process may run on capped by
    ``torch.get_num_threads()`` (so ``OMP_NUM_THREADS`` and ``torch.set_num_threads`` bound
    the engine). Fewer for small chunks: a thread pool costs more than it saves on a few
    episodes, and idle OpenMP workers spin, which stalls every other process on the machine.
    """
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    limit = threads or min(cpus, torch.get_num_threads())
    sim = min(limit, max(1, capacity // _EPISODES_PER_THREAD))
    forward = min(limit, max(1, capacity * num_params // _FORWARD_WORK_PER_THREAD))
    return sim, forward


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run(
    sim: Simulator,
    family: MLPPolicyFamily,
    policies: np.ndarray,
    episodes: int,
    seeds: np.ndarray,
    tasks: list[Task],
    horizon: int,
    out_returns: dict[str, np.ndarray],
    out_lengths: dict[str, np.ndarray],
    on_done: Callable[[int], object],
    device: torch.device,
    on_observe: Callable[[np.ndarray], object] | None = None,
) -> None:
    """Run every episode through the simulator's slots, scoring all ``tasks`` at once.

    Tasks that end on the same condition form a group; an episode runs until every group has
    ended (or the horizon), each task counting reward only while its group runs, so the tasks
    share one trajectory exactly as separate Gymnasium episodes from the same reset would.
    A slot whose episode ends starts the next queued episode at once; once the queue is
    empty, the policy forward shrinks to the running slots as they halve.
    """
    ends = list(dict.fromkeys(t.spec.terminates_when for t in tasks))
    group = np.array([ends.index(t.spec.terminates_when) for t in tasks])
    total, capacity = policies.shape[0] * episodes, sim.capacity
    params = torch.zeros(capacity, family.num_params, device=device)
    ret = np.zeros((capacity, len(tasks)))
    running = np.zeros((capacity, len(ends)), dtype=bool)  # which groups are still running
    steps = np.zeros((capacity, len(ends)), dtype=np.int64)
    episode_of = np.zeros(capacity, dtype=np.int64)
    queued = 0
    block_rows = max(1, _BLOCK_BYTES // (4 * family.num_params))

    def launch(slots: np.ndarray) -> None:
        nonlocal queued
        eps = np.arange(queued, queued + len(slots))
        queued += len(slots)
        for block in range(0, len(slots), block_rows):  # a block at a time: no chunk-sized copy
            part = slice(block, block + block_rows)
            rows = torch.from_numpy(read_rows(policies, eps[part] // episodes))
            params[torch.from_numpy(slots[part]).to(device)] = rows.to(device)
        sim.start(slots, seeds[eps])
        ret[slots], steps[slots], running[slots], episode_of[slots] = 0.0, 0, True, eps

    active = np.arange(min(capacity, total))
    launch(active)
    layers = family.layers(params)  # forward rows: every slot, until the tail compacts them
    pos = active  # row of each active (sorted) slot in `layers`
    # observations go to the device once per step, from pinned memory when it is a GPU
    obs = torch.zeros((capacity, family.observation_dim), pin_memory=device.type == "cuda").numpy()
    states = torch.from_numpy(obs).unsqueeze(1)  # the forward's (n, 1, S) view of obs
    with torch.inference_mode():
        while active.size:
            if queued == total and active.size <= len(obs) // 2:
                pos = np.arange(active.size)
                layers = family.layers(params[torch.from_numpy(active).to(device)])
                obs = obs[: active.size]
                states = states[: active.size]
            # A full batch is indexed by a slice: views instead of gathers and scatters.
            sel: np.ndarray | slice = slice(None) if active.size == capacity else active
            row: np.ndarray | slice = slice(None) if pos is active and active.size == capacity else pos
            obs[row] = sim.observe(sel)
            if on_observe is not None:
                on_observe(obs[row].copy())
            actions = family.forward(layers, states.to(device, non_blocking=True)).cpu().numpy()[:, 0]
            if not (np.isfinite(obs[row]).all() and np.isfinite(actions[row]).all()):
                finite = np.isfinite(obs[row]).all(axis=1) & np.isfinite(actions[row]).all(axis=1)
                bad = np.unique(episode_of[active[~finite]] // episodes)
                raise ValueError(
                    f"policy rows {bad.tolist()} produce non-finite observations or actions at step "
                    f"{int(steps[active[~finite]].max()) + 1}: their weights overflow float32")
            features = sim.step(sel, actions[row])
            live = running[sel]
            done = np.zeros(live.shape, dtype=bool)
            for g, end in enumerate(ends):
                if end is not None:
                    done[:, g] = features[end] & live[:, g]
            for k, task in enumerate(tasks):
                g = group[k]
                reward = task.reward(features, done[:, g])
                ret[sel, k] += reward if live[:, g].all() else np.where(live[:, g], reward, 0.0)
            steps[sel] += live
            live &= ~done
            running[sel] = live
            finished = ~live.any(axis=1) | (steps[sel].max(axis=1) >= horizon)
            if not finished.any():
                continue
            ended = active[finished]
            for k, task in enumerate(tasks):
                out_returns[task.spec.id][episode_of[ended]] = ret[ended, k]
                out_lengths[task.spec.id][episode_of[ended]] = steps[ended, group[k]]
            on_done(ended.size)
            active, pos = active[~finished], pos[~finished]
            fresh = ended[: total - queued]
            if fresh.size:  # before the tail, rows are slots
                launch(fresh)
                active = np.sort(np.concatenate([active, fresh]))  # Batch wants sorted ids
                pos = active
