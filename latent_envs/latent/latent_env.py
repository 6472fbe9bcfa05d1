"""Latent behaviour optimization as a Gymnasium problem: the action is a latent code.

:class:`LatentActionEnv` wraps a task env and a :class:`~latent_envs.Decoder`. One step decodes
the action ``z`` into the weights of a policy, runs that policy for ``episodes`` episodes of the
task and returns their mean return: a one-step episode (a bandit with no context), so any
black-box optimizer or SB3 algorithm searches the latent behaviour space. :class:`LatentVectorEnv`
evaluates ``num_envs`` codes in one batched rollout of :func:`latent_envs.evaluate`; it is the
``vector_entry_point`` of every latent task id, so ``gym.make_vec(id, num_envs=64)`` is the fast
path for population-based optimizers.

## Description
Every catalogue task ``<Task>-v0`` has a latent twin ``latent_envs/Latent<Task>-v0`` whose
decoder defaults to the family's bundled one (``gym.make(id, decoder=NAME_OR_PATH)`` picks another).

## Action Space
``Box(-1, 1, (k,), float32)`` mapped affinely onto the decoder's latent box (``normalize_action=True``,
SB3's convention), or the latent box itself. Actions outside the space are clipped onto it and
``info["clipped"]`` says so; a NaN/inf or wrongly shaped action raises ``ValueError``.

## Observation Space
``Box(-1, 1, (1,), float32)``, always ``[0.0]``: the problem has no state.

## Rewards
The mean return of the decoded policy over ``episodes`` episodes of the task (its weights are the
decoder's, computed in float64 and rounded to float32: the same alone or in any batch).

## Starting State
``reset(seed=s)`` makes the next step's episodes start as the task env's ``reset(seed=s + j)``,
``j < episodes``; later steps draw their first seed from the env's ``np_random`` (seeded by ``s``),
below 2^31. (As in Gymnasium's vector envs, sub-env ``i`` of a vector env reset with ``s`` starts
from ``s + i``, so with ``episodes > 1`` the first step's episodes of neighbouring sub-envs share seeds.)

## Episode End
Every step terminates (``terminated=True``, ``truncated=False``). A step's task episodes run until
the task ends them, or for at most ``max_steps`` steps where it is set: a first look at a
policy that costs a fraction of its whole episodes (``optimize``'s ``search_steps``).

## Rendering
``render_mode="rgb_array"``: ``render()`` is the final frame of the last step's last episode
(drawn when asked for: a step costs what it does without rendering); ``"rgb_array_list"``: the
frames of the step's episodes, each from its start, that no earlier ``render()`` returned
(Gymnasium's ``RenderCollection`` convention; every frame is kept: a 1000-step MuJoCo episode
at 480x480 is 0.7 GB), which ``imageio.v3.imwrite(path, frames, fps=...)`` writes as a video of
the behaviour a code decodes to (``gymnasium.wrappers.RecordVideo`` writes one frame a step).
After ``reset``, both show the start of the next step's first episode. Only with a render mode
is the task env made with ``render_mode="rgb_array"``. The vector form renders as
``SyncVectorEnv`` does, a tuple of one render per sub-env, replaying every sub-env's episodes in
a rendering single env (with ``rgb_array``, when ``render()`` asks). MuJoCo renders offscreen:
without a display, set ``MUJOCO_GL=egl`` (or ``osmesa``).

## Info
``latent_code`` (the code decoded, after mapping and clipping), ``clipped``, ``episode_seed``,
``episode_returns`` and ``episode_lengths`` (``(episodes,)``), and ``task_returns``: the mean
return of every task of the family that ends on the same condition (the same trajectories score
them all), keyed by task id.

## Pickling and processes
Both forms pickle and copy (the decoder by value, a bundled one by name), as ``SubprocVecEnv``,
Ray and ``AsyncVectorEnv`` with the ``spawn`` context need. A process forked from one that has
run torch, e.g. a worker of ``gym.make_vec(id, n, vectorization_mode="async")``, runs torch on
one thread: GNU OpenMP's thread pool does not survive ``fork()``, and a multi-threaded op in the
child would wait forever for the parent's workers.

## Example
>>> import gymnasium as gym, latent_envs
>>> env = gym.make("latent_envs/LatentMountainCarStandard-v0")
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
>>> terminated, sorted(info["task_returns"])
(True, ['MountainCarHeight-v0', 'MountainCarSpeed-v0', 'MountainCarStandard-v0'])
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers import TimeLimit

from .._checks import check_integer
from ..device import Device, resolve_device
from ..envs import LATENT_ID, Task
from ..envs.catalogue import find_task, names_task
from ..envs.gym_family import import_env_module
from ..rollout.engine import Evaluation, evaluate
from ..rollout.policies import play_episode
from .decoder import Decoder, is_bundled, load_decoder

DecoderLike = Decoder | str | os.PathLike
_OBS = np.zeros(1, dtype=np.float32)
_SEED_RANGE = 2**31
RENDER_MODES = ("rgb_array", "rgb_array_list")


def _single_threaded_torch() -> None:
    torch.set_num_threads(1)


# GNU OpenMP's thread pool does not survive fork(): a forked child's first multi-threaded torch op
# would wait forever for workers it does not have (e.g. in AsyncVectorEnv's workers).
os.register_at_fork(after_in_child=_single_threaded_torch)


def _decoder(decoder: DecoderLike) -> tuple[Decoder, str | None]:
    """The decoder ``decoder`` names, and its bundled name if it is one (it then pickles by name)."""
    return load_decoder(decoder), (decoder if is_bundled(decoder) else None)


def _check_twin(env: Any, twin_of: str | None) -> None:
    """A ValueError if a task's latent twin (registered with ``twin_of``, its task's id) is made with
    another ``env``: a task id never changes meaning."""
    if twin_of is None:
        return
    named = env if isinstance(env, str) else getattr(getattr(env, "spec", None), "id", None)
    if not (isinstance(named, str) and names_task(named) and find_task(named).env_id == twin_of):
        raise ValueError(f"the latent twin of {twin_of} runs that task, not {env!r}: for another env make "
                         f"{LATENT_ID} (env=..., decoder=...) or LatentActionEnv(env, decoder)")


def _has_time_limit(env: gym.Env) -> bool:
    """Whether ``env``'s wrappers include a ``TimeLimit``."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeLimit):
            return True
        env = env.env
    return False


def _next_seed(pending: int | None, rng: np.random.Generator, episodes: int, peek: bool = False) -> int:
    """The first episode seed of the next step: the pending reset seed, else a draw from ``rng``
    (with ``peek``, from a copy, so that the step draws the same)."""
    if pending is not None:
        return pending
    return int((copy.deepcopy(rng) if peek else rng).integers(_SEED_RANGE - episodes))


class _LatentProblem:
    """What the single and the vector form share: the decoder, the action map, the tasks."""

    def __init__(self, task: Task | None, decoder: Decoder, bundled: str | None, episodes: int, normalize_action: bool,
                 observation_space: spaces.Space, action_space: spaces.Space, env_name: str, max_steps: int | None):
        check_integer("episodes", episodes)
        #: a step's episodes cut at this many steps (None: the task's time limit)
        self.max_steps = None if max_steps is None else check_integer("max_steps", max_steps)
        self.decoder = decoder
        self.bundled = bundled  # a bundled decoder pickles by name, any other by value
        family = self.decoder.family
        obs_shape, act_shape = getattr(observation_space, "shape", None), getattr(action_space, "shape", None)
        if obs_shape != (family.observation_dim,) or act_shape != (family.action_dim,):
            raise ValueError(
                f"decoder {self.decoder!r} makes policies for {family.observation_dim} observations -> "
                f"{family.action_dim} actions; env {env_name} has observation shape {obs_shape} and action "
                f"shape {act_shape}")
        self.task, self.episodes, self.normalize_action = task, int(episodes), bool(normalize_action)
        # The tasks one trajectory scores: the family's ending on the same condition as this one
        # (the catalogue's and the user's own).
        spec = family.spec
        self.tasks = [] if task is None else [
            Task.of(t) for t in spec.find_tasks(spec.task_ids) if t.terminates_when == task.spec.terminates_when]
        #: the id the reward is reported under: the task's, else the env's
        self.own_id = task.spec.id if task is not None else env_name
        #: the ids one batched rollout of :meth:`evaluate` scores (None: the env is no catalogue task,
        #: nor the env of a decoder made for any env, so only a loop over it can score a code)
        self.task_ids: list[str] | None = [t.spec.id for t in self.tasks] or (
            [env_name] if env_name in decoder.family.spec.task_ids else None)
        self.low, self.high = (b.astype(np.float32) for b in self.decoder.latent_box())
        k = self.decoder.latent_dim
        self.action_space = (spaces.Box(-1.0, 1.0, (k,), dtype=np.float32) if self.normalize_action
                             else spaces.Box(self.low, self.high, dtype=np.float32))

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "decoder": None} if self.bundled else self.__dict__

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self.bundled:
            self.decoder = load_decoder(self.bundled)

    def evaluate(self, codes: np.ndarray, seeds: np.ndarray, episodes: int | None = None,
                 device: Device = "cpu", max_steps: int | None = None) -> Evaluation:
        """The one path that scores latent codes: decode ``(n, k)`` codes and run policy ``i``'s
        ``episodes`` (default: the problem's) from ``reset(seed=seeds[i] + j)``, all in one batched
        rollout of :func:`latent_envs.evaluate` (episodes of at most ``max_steps`` steps)."""
        return self.evaluate_params(self.decoder.decode(codes, device), seeds, episodes, device, max_steps)

    def evaluate_params(self, params: np.ndarray, seeds: np.ndarray, episodes: int | None = None,
                        device: Device = "cpu", max_steps: int | None = None) -> Evaluation:
        """:meth:`evaluate` of ``(n, P)`` policy weights of the decoder's family, as they are."""
        if self.task_ids is None:
            raise ValueError(f"{self.own_id} is not a catalogue task: only a loop over the env scores codes")
        episodes = self.episodes if episodes is None else episodes
        return evaluate(self.task_ids, params, policy=self.decoder.family, episodes=episodes,
                        seed=np.asarray(seeds, dtype=np.int64), max_steps=max_steps, progress=False, device=device)

    def codes(self, actions: Any, batch: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Latent codes ``batch + (k,)`` and whether each was clipped, from actions (of any
        leading shape when ``batch`` is None)."""
        k = self.decoder.latent_dim
        a = np.asarray(actions, dtype=np.float64)
        expected = (a.shape[:-1] if batch is None and a.ndim else batch or ()) + (k,)
        if a.shape != expected:
            raise ValueError(f"action must have shape {expected} (latent dimension {k}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action contains NaN or inf: {actions!r}")
        space = self.action_space
        clipped = ((a < space.low) | (a > space.high)).any(axis=-1)
        a = np.clip(a, space.low, space.high)
        if self.normalize_action:
            a = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        return a.astype(np.float32), clipped


class LatentActionEnv(gym.Env[np.ndarray, np.ndarray]):
    """A task env seen through a decoder: the action is a latent code, one step one evaluation.

    Args:
        env: the task env (an id such as ``"latent_envs/MountainCarStandard-v0"``, or an env
            whose episodes end by themselves, e.g. made by ``gym.make``; to render, made with
            ``render_mode="rgb_array"``).
        decoder: a :class:`~latent_envs.Decoder`, a bundled name or a path.
        episodes: episodes per evaluation; the reward is their mean return.
        normalize_action: act in ``[-1, 1]^k`` mapped onto the latent box (else the box itself).
        render_mode: ``None``, ``"rgb_array"`` or ``"rgb_array_list"``.
        max_steps: cut each of a step's episodes after this many steps (None: the task's time limit).
        twin_of: set by a task's latent twin's registration (its task's id): ``env`` may not be
            another (a task id never changes meaning).

    See :mod:`latent_envs.latent.latent_env` for the spaces, seeding, rendering and info.
    """

    metadata = {"render_modes": list(RENDER_MODES)}

    def __init__(self, env: gym.Env | str, decoder: DecoderLike, episodes: int = 1, normalize_action: bool = True,
                 render_mode: str | None = None, max_steps: int | None = None, *, twin_of: str | None = None):
        _check_twin(env, twin_of)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {', '.join(RENDER_MODES)}, got {render_mode!r}")
        own_env = isinstance(env, str)
        if not own_env and not isinstance(env, gym.Env):
            raise TypeError(f"env must be a Gymnasium env or an env id, got {type(env).__name__}")
        loaded, bundled = _decoder(decoder)
        if own_env:
            env = gym.make(env, render_mode="rgb_array") if render_mode else gym.make(env)
        elif not _has_time_limit(env):
            raise ValueError(f"{env} has no time limit, so an episode might never end: make it with gym.make of an "
                             "id registered with max_episode_steps, or wrap it in gymnasium.wrappers.TimeLimit")
        elif render_mode and env.render_mode != "rgb_array":
            raise ValueError(f"to render, the task env must be made with render_mode='rgb_array', not "
                             f"{env.render_mode!r}")
        self.env = loaded.family.spec.wrap_env(env)  # as the policies see it
        task = getattr(self.env.unwrapped, "task", None)
        self._problem = _LatentProblem(task if isinstance(task, Task) else None, loaded, bundled, episodes,
                                       normalize_action, self.env.observation_space, self.env.action_space,
                                       self.env.spec.id if self.env.spec else repr(self.env), max_steps)
        # An env it made itself and does not render is scored by the batched engine, as the vector
        # form scores it; a given env (its wrappers count) or a rendering one by a loop over it.
        self._batched = own_env and render_mode is None and self._problem.task_ids is not None
        self.episodes = self._problem.episodes
        self.normalize_action = self._problem.normalize_action
        self.max_steps = self._problem.max_steps
        self.action_space = self._problem.action_space
        self.observation_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.metadata = {**self.metadata, "render_fps": self.env.metadata.get("render_fps", 30)}
        self.render_mode = render_mode
        self._pending_seed: int | None = None
        self._frames: list[np.ndarray] = []  # rgb_array_list: the frames no render() returned yet
        self._at_start = False  # whether the task env shows the start of the next step's first episode

    @property
    def decoder(self) -> Decoder:
        """The decoder that maps codes to policies."""
        return self._problem.decoder

    def latent_code(self, action: np.ndarray) -> np.ndarray:
        """The latent code(s) ``(..., k)`` a step decodes for ``action`` (mapped and clipped)."""
        return self._problem.codes(action)[0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._pending_seed = seed
        if self.render_mode:
            self._show_start(_next_seed(seed, self.np_random, self.episodes, peek=True))
        return _OBS.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        code, clipped = self._problem.codes(action, ())
        seed = _next_seed(self._pending_seed, self.np_random, self.episodes)
        self._pending_seed = None
        if self._batched:
            result = self._problem.evaluate(code[None], np.array([seed]), max_steps=self.max_steps)
            own, lengths = result.returns[self._problem.own_id][0], result.lengths[self._problem.own_id][0]
            returns = {t: result.returns[t][0] for t in result.tasks}
        else:
            own, lengths, returns = self._play(code, seed)
        info = {
            "latent_code": code,
            "clipped": bool(clipped),
            "episode_seed": seed,
            "episode_returns": own,
            "episode_lengths": lengths,
            "task_returns": (
                {t: float(r.mean()) for t, r in returns.items()} or {self._problem.own_id: float(own.mean())}),
        }
        return _OBS.copy(), float(own.mean()), True, False, info

    def render(self) -> np.ndarray | list[np.ndarray] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to gym.make")
            return None
        if self.render_mode == "rgb_array":  # the task env is where the last episode ended, or at the start
            return self.env.render()
        frames, self._frames = self._frames, []
        return frames

    def close(self) -> None:
        self.env.close()

    def _show_start(self, seed: int) -> None:
        """Put the task env at the start of the episode ``seed`` (and record its frame)."""
        self.env.reset(seed=seed)
        self._frames.clear()
        self._record()
        self._at_start = True

    def _record(self) -> None:
        if self.render_mode == "rgb_array_list":
            self._frames.append(self.env.render())

    def _play(self, code: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Run the policy of ``code`` for the step's episodes from ``seed``: returns and lengths
        ``(episodes,)``, and the returns of every task the trajectories score."""
        problem = self._problem
        net = self.decoder.family.to_module(self.decoder.decode(code))
        returns = {t.spec.id: np.zeros(self.episodes) for t in problem.tasks}
        own = np.zeros(self.episodes)
        lengths = np.zeros(self.episodes, dtype=np.int64)
        def step(_obs: np.ndarray, _reward: float, info: dict[str, Any]) -> None:
            if problem.tasks:  # score the other tasks on the same step's features
                features = {k: np.asarray(v)[None] for k, v in info.items()}
                for task in problem.tasks:
                    returns[task.spec.id][j] += task.score(features)[0][0]
            self._record()

        for j in range(self.episodes):
            obs, _ = self.env.reset(seed=seed + j)
            if j or not self._at_start:
                self._record()
            own[j], lengths[j] = play_episode(self.env, net.act, obs, step, self.max_steps)
        self._at_start = False
        return own, lengths, returns


class LatentVectorEnv(VectorEnv):
    """``num_envs`` :class:`LatentActionEnv` of one task evaluated in one batched rollout.

    Sub-env ``i`` behaves as ``LatentActionEnv`` reset with ``seed + i`` and auto-reset after
    every step (``AutoresetMode.SAME_STEP``: each step evaluates every action; the episode's
    info is in ``info["final_info"]``), so its rewards equal those of
    ``gym.vector.SyncVectorEnv`` over single envs in that mode.

    Args:
        env: a task id, e.g. ``"latent_envs/MountainCarStandard-v0"``.
        decoder, episodes, normalize_action, render_mode, max_steps: as for :class:`LatentActionEnv`.
        num_envs: codes evaluated per step.
        device: where the codes are decoded and the rollout's policy forward runs (see
            :mod:`latent_envs.device`; the physics and the rendering replays stay on the CPU).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": list(RENDER_MODES)}

    def __init__(
        self, env: str, decoder: DecoderLike, num_envs: int = 1, episodes: int = 1, normalize_action: bool = True,
        render_mode: str | None = None, device: Device = "cpu", max_steps: int | None = None, *,
        twin_of: str | None = None,
    ):
        _check_twin(env, twin_of)
        check_integer("num_envs", num_envs)
        if not isinstance(env, str):
            raise TypeError(f"env must be a task id such as 'latent_envs/HopperJump-v0', got {type(env).__name__}")
        self.device = resolve_device(device)  #: where codes are decoded and the policy forward runs
        loaded, bundled = _decoder(decoder)
        # a task, or any Gymnasium env (the caller's own id may name its module)
        env_id = find_task(env).env_id if names_task(env) else import_env_module(env)
        single = loaded.family.spec.make_env(env_id)  # for its spaces; a ValueError if not the decoder's env
        task = getattr(single.unwrapped, "task", None)
        self._problem = _LatentProblem(task if isinstance(task, Task) else None, loaded, bundled, episodes,
                                       normalize_action, single.observation_space, single.action_space, env_id,
                                       max_steps)
        if self._problem.task_ids is None:
            single.close()
            raise ValueError(f"{env} is neither a task nor the env of decoder {loaded!r}: only a loop over the env "
                             "scores codes (LatentActionEnv of a made env)")
        self.metadata = {**self.metadata, "render_fps": single.metadata.get("render_fps", 30)}
        single.close()
        self.render_mode = render_mode
        # Rendering replays each sub-env's episodes in a rendering single env (rgb_array: at render()).
        self._unplayed: list[tuple[np.ndarray, int]] = []
        self._views = [
            LatentActionEnv(env_id, self._problem.bundled or self.decoder, episodes, normalize_action, render_mode,
                            max_steps)
            for _ in range(num_envs)
        ] if render_mode else []
        self.episodes = self._problem.episodes
        self.normalize_action = self._problem.normalize_action
        self.max_steps = self._problem.max_steps
        self.task_id = env_id  #: the task env's id, e.g. "latent_envs/HopperJump-v0" (or "Pendulum-v1")
        self.num_envs = int(num_envs)
        self.single_action_space = self._problem.action_space
        self.single_observation_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(self.num_envs)]
        self._pending: list[int | None] = [None] * self.num_envs

    @property
    def decoder(self) -> Decoder:
        """The decoder that maps codes to policies."""
        return self._problem.decoder

    def latent_code(self, action: np.ndarray) -> np.ndarray:
        """The latent code(s) ``(..., k)`` a step decodes for ``action`` (mapped and clipped)."""
        return self._problem.codes(action)[0]

    def evaluate_codes(self, codes: np.ndarray, seeds: np.ndarray, episodes: int | None = None,
                       max_steps: int | None = None) -> Evaluation:
        """Returns of ``(n, k)`` latent codes (not actions: see :meth:`latent_code`), policy ``i``'s
        episode ``j`` from ``reset(seed=seeds[i] + j)``, ``episodes`` each (default: the env's):
        the rollout a step runs, without the step's seeding, of whole episodes unless ``max_steps``
        cuts them short (the env's own ``max_steps`` does not)."""
        return self._problem.evaluate(codes, seeds, episodes, self.device, max_steps)

    def evaluate_params(self, params: np.ndarray, seeds: np.ndarray, episodes: int | None = None) -> Evaluation:
        """:meth:`evaluate_codes` of ``(n, P)`` policy weights of the decoder's family, not decoded:
        what a search past the decoder scores."""
        return self._problem.evaluate_params(params, seeds, episodes, self.device)

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        if seed is None or isinstance(seed, (int, np.integer)):  # Gymnasium's rule: sub-env i gets seed + i
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset needs {self.num_envs} seeds, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i] = np.random.default_rng(s)  # what gym.Env.reset(seed=s) does
            self._pending[i] = s
        self._unplayed = []
        for view, pending, rng in zip(self._views, self._pending, self._rngs, strict=False):
            view._show_start(_next_seed(pending, rng, self.episodes, peek=True))
        return np.zeros((self.num_envs, 1), dtype=np.float32), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        problem = self._problem
        codes, clipped = problem.codes(actions, (self.num_envs,))
        seeds = np.array(
            [_next_seed(p, rng, self.episodes) for p, rng in zip(self._pending, self._rngs, strict=True)],
            dtype=np.int64,
        )
        self._pending = [None] * self.num_envs
        result = problem.evaluate(codes, seeds, device=self.device, max_steps=self.max_steps)
        own = result.returns[problem.own_id]
        lengths = result.lengths[problem.own_id]
        obs = np.zeros((self.num_envs, 1), dtype=np.float32)
        infos: dict[str, Any] = {}
        for i in range(self.num_envs):
            info = {
                "latent_code": codes[i],
                "clipped": bool(clipped[i]),
                "episode_seed": int(seeds[i]),
                "episode_returns": own[i].copy(),
                "episode_lengths": lengths[i].copy(),
                "task_returns": {t: float(result.returns[t][i].mean()) for t in result.tasks},
            }
            infos = self._add_info(infos, {"final_obs": _OBS.copy(), "final_info": info}, i)
        if self._views:
            self._unplayed = [(code, int(seed)) for code, seed in zip(codes, seeds, strict=True)]
            if self.render_mode == "rgb_array_list":
                self._replay()
        return (obs, own.mean(axis=1), np.ones(self.num_envs, dtype=bool), np.zeros(self.num_envs, dtype=bool), infos)

    def render(self) -> tuple[np.ndarray | list[np.ndarray], ...] | None:
        """One render per sub-env, as :meth:`LatentActionEnv.render` (``None`` without a render mode)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to gym.make_vec")
            return None
        self._replay()
        return tuple(view.render() for view in self._views)

    def _replay(self) -> None:
        for view, (code, seed) in zip(self._views, self._unplayed, strict=False):
            view._play(code, seed)
        self._unplayed = []

    def close_extras(self, **kwargs: Any) -> None:
        for view in self._views:
            view.close()
