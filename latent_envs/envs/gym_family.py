"""Any Gymnasium env as a policy family: the method beyond the catalogue.

A :class:`GymFamily` is what the pipeline needs to know of an env it was not written for: the
box that standardises policy inputs, the action box the policies' ``tanh`` outputs are mapped
onto, the time limit, and the defaults of the paper's settings. The env's own reward is its one
task. :func:`latent_envs.pretraining.probes.profile_env` measures it, from the states random behaviour visits::

    family, probes = profile_env("Pendulum-v1", seed=0)
    policies = policy_family(family, "medium")        # an MLPPolicyFamily like any other

Its episodes run through Gymnasium's own vector envs (:class:`VectorEnvSimulator`, a backend of
the engine), one batched policy forward per step for all sub-envs. Every env goes through
:func:`adapt` first: a ``Dict`` observation is flattened (``FlattenObservation``) and, unless the action box is
already ``[-1, 1]``, actions are rescaled onto it (``RescaleAction``), so a policy acting in
``[-1, 1]`` drives any bounded ``Box`` action space.

Standardisation: observation dimensions whose box is finite use it, as the catalogue's state
boxes do; unbounded ones use the mean and standard deviation of the states visited under
uniformly random actions, written as the box ``mean -+ sqrt(3) std`` whose uniform distribution
has them. Probe states, on which behaviours are compared, are drawn (seeded) from the states the
dataset's first random MLP policies visit (:mod:`latent_envs.pretraining.probes`).

Env ids and imports: a Gymnasium id may name the module that registers it (``"mymod:my/Env-v0"``)
only where the user types it (``profile_env``, the command line). A family stores the plain
id, and the module as information only: a family read from a file (a decoder card, a dataset,
a run folder's ``env.json``) never makes anything be imported, and one whose env is not
registered says which module to import (``--gym-packages`` on the command line).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces, utils
from gymnasium.vector import AutoresetMode

from .._checks import check_integer, check_number
from .base import Simulator, Slots, Task
from .catalogue import TaskSpec, find_task, user_tasks
from .rewards import Features
from .wrappers import Flattened, act_in_unit_box

#: policy sizes of a family outside the catalogue: the paper's Reacher sizes
POLICY_SIZES: Mapping[str, tuple[int, ...]] = MappingProxyType({"small": (4,), "medium": (64, 64), "large": (400, 300)})
#: Latent PGPE settings of a family outside the catalogue: the paper's Reacher settings
PGPE_SETTINGS: Mapping[str, Any] = MappingProxyType(
    {"popsize": 10, "std_init": 0.3, "center_lr": 0.1, "std_lr": 0.1, "center_lr_final": 0.2, "generations": 200})
#: the default search of a family outside the catalogue's env (``latent-envs optimize``): a warm start, then CMA-ES
SEARCH_SETTINGS: Mapping[str, Any] = MappingProxyType(
    {"algo": "cma", "popsize": 8, "std_init": 0.15, "generations": 50, "warm_start": 200, "warm_top": 10,
     "warm_episodes": 10})
#: the autoencoder's Adam rate outside the catalogue: the paper's (on Pendulum-v1 and InvertedPendulum-v5
#: it recovers far more than 1e-3 does, docs/any-env.md; pass a config's lr for envs like Hopper's)
AUTOENCODER_LR = 1e-4
#: bounds of what a family read from a file may ask for (a time limit, observation and action
#: dimensions, hidden layers and their widths)
MAX_EPISODE_STEPS, MAX_DIMS, MAX_LAYERS, MAX_WIDTH = 10**6, 10**4, 8, 4096
#: the largest learning rate of the autoencoder's Adam, from an argument or a file
MAX_LR = 1.0
#: packages whose envs resolve without being named: Gymnasium-Robotics, a dependency
KNOWN_PACKAGES = ("gymnasium_robotics",)


def split_env_id(env_id: str) -> tuple[str | None, str]:
    """``(module, plain id)`` of a Gymnasium id such as ``"mymod:my/Env-v0"`` (module None if it names none)."""
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"an env id must be a non-empty string, got {env_id!r}")
    module, _, plain = env_id.rpartition(":")
    return module or None, plain


def import_env_module(env_id: str) -> str:
    """The plain id of ``env_id``, after importing the module it names (the user's own id only:
    never call this with an id read from a file)."""
    module, plain = split_env_id(env_id)
    if module is not None:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ValueError(f"cannot import {module!r}, the module of env id {env_id!r}: {error}") from None
    return plain


def import_gym_packages(modules: Sequence[str]) -> None:
    """Import the user's env modules (``--gym-packages``), which register their envs with Gymnasium; a
    ValueError naming one that does not import."""
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ValueError(f"--gym-packages {module}: cannot import it ({error})") from None


def registered_id(env_id: str, module: str | None = None) -> str:
    """``env_id``, a plain Gymnasium id, once it is registered (Gymnasium-Robotics' ids are, on
    first use); a ValueError that says which module to import if it is not."""
    if env_id not in gym.registry:
        for package in KNOWN_PACKAGES:
            try:  # its import prints a notice of its own versions' history on stderr: not the user's concern
                with contextlib.redirect_stderr(io.StringIO()):
                    gym.register_envs(importlib.import_module(package))
            except ImportError:
                continue
    if env_id not in gym.registry:
        name = module or "MODULE"
        raise ValueError(f"{env_id} is not a registered Gymnasium env: import the module that registers it first "
                         f"(on the command line --gym-packages {name}; in Python, import {name})")
    return env_id


def adapt(env: gym.Env) -> gym.Env:
    """``env`` as the policies of a :class:`GymFamily` see it: a flat ``Box`` observation and a
    ``[-1, 1]`` action box (Gymnasium's ``FlattenObservation`` and ``RescaleAction`` where needed)."""
    name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    if isinstance(env.observation_space, spaces.Dict) and all(
            isinstance(s, spaces.Box) for s in env.observation_space.spaces.values()):
        env = Flattened(env)
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        raise ValueError(f"{name}: the observation space must be a 1-D Box or a Dict of Boxes, got {obs}")
    if not isinstance(act, spaces.Box) or len(act.shape) != 1:
        raise ValueError(f"{name}: the action space must be a 1-D Box, got {act}")
    if not (np.isfinite(act.low).all() and np.isfinite(act.high).all()):
        raise ValueError(f"{name}: the action box must be bounded (policies act in [-1, 1], rescaled onto it), "
                         f"got {act}")
    return act_in_unit_box(env)


#: sub-envs of a rollout by default ("sync"); "async" starts one worker process per sub-env
NUM_ENVS: Mapping[str, int] = MappingProxyType({"sync": 64, "async": 2})


def env_features(observation: Any, reward: Any, terminated: Any, truncated: Any, info: Mapping[str, Any]) -> Features:
    """A Gymnasium env's step as the features its tasks read: every number of ``info`` by its key,
    ``reward`` (the env's own), ``terminated`` (by the env), ``ended`` (terminated or truncated)
    and ``observation`` (as the policies see it). One step's scalars, or a vector env's ``(n,)``
    arrays (its info's ``_key`` masks left out)."""
    if np.ndim(reward):
        numbers = {k: v for k, v in info.items() if not k.startswith("_") and isinstance(v, np.ndarray)
                   and v.shape == np.shape(reward) and v.dtype.kind in "biuf"}
    else:
        numbers = {k: v for k, v in info.items() if isinstance(v, (bool, int, float, np.bool_, np.number))}
    return {**numbers, "reward": reward, "terminated": terminated, "ended": terminated | truncated,
            "observation": observation}


@functools.cache
def env_feature_names(env_id: str) -> tuple[str, ...]:
    """The features (:func:`env_features`) of one step of ``env_id``, an env outside the catalogue."""
    with contextlib.closing(adapt(gym.make(env_id))) as env:
        env.reset(seed=0)
        return tuple(env_features(*env.step(np.zeros(env.action_space.shape, env.action_space.dtype))))


class GymTaskEnv(gym.Env, utils.EzPickle):
    """An env outside the catalogue (:func:`adapt`-ed) scored by a task of the user's own:
    ``gym.make`` of such a task makes one. Each step's :func:`env_features` are its ``info`` and
    the task's reward of them its reward; the env ends its episodes (``kwargs``: the env's)."""

    def __init__(self, task: str | TaskSpec, **kwargs: Any):
        spec = find_task(task) if isinstance(task, str) else task
        self.task = Task.of(spec)
        self.env = adapt(gym.make(registered_id(spec.family), **kwargs))
        utils.EzPickle.__init__(self, spec, **kwargs)  # a user's task pickles by value
        self.observation_space, self.action_space = self.env.observation_space, self.env.action_space
        self.metadata, self.render_mode = self.env.metadata, self.env.render_mode

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return self.env.reset(seed=seed, options=options)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        features = env_features(obs, reward, terminated, truncated, info)
        return obs, float(self.task.reward(features, features["ended"])), terminated, truncated, features

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def own_reward(features: Features, terminated: np.ndarray) -> np.ndarray:
    """The reward of an env's own task: the env's."""
    return features["reward"]


@dataclass(frozen=True)
class EnvTaskSpec(TaskSpec):
    """An env's own task, named by the env id: the env's reward until the env ends its episode."""

    @classmethod
    def of(cls, env_id: str) -> EnvTaskSpec:
        return cls(id=env_id, family=env_id, description=f"{env_id}'s own reward", reward=own_reward,
                   terminates_when="ended")

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        """Pickle (and copy) as its env id."""
        return EnvTaskSpec.of, (self.id,)


@dataclass(frozen=True, eq=False)
class GymFamily:
    """A Gymnasium env outside the catalogue, as a policy family (see the module docstring).

    It offers what a catalogue :class:`~latent_envs.envs.catalogue.FamilySpec` offers the policies,
    the pipeline and the optimizers, and is stored as JSON (:meth:`to_json`) in datasets and
    decoder cards. Two families are equal when their JSON is.
    """

    env_id: str  #: the plain Gymnasium id
    observation_low: np.ndarray  #: the standardisation box (see the module docstring)
    observation_high: np.ndarray
    action_low: np.ndarray  #: the env's action box, onto which ``[-1, 1]`` is mapped
    action_high: np.ndarray
    max_episode_steps: int
    policy_sizes: Mapping[str, tuple[int, ...]] = field(default_factory=lambda: POLICY_SIZES)
    pgpe: Mapping[str, Any] = field(default_factory=lambda: PGPE_SETTINGS)  #: its ``"paper"`` search settings
    search: Mapping[str, Any] = field(default_factory=lambda: SEARCH_SETTINGS)  #: its ``"default"`` search settings
    autoencoder_lr: float = AUTOENCODER_LR
    module: str | None = None  #: the module that registers the env: information, never imported from a file

    def __post_init__(self) -> None:
        module, plain = split_env_id(self.env_id)
        if module is not None:
            raise ValueError(f"env id {self.env_id!r} names a module to import ({module!r}): a family holds the plain "
                             f"id {plain!r}; import the module yourself (--gym-packages {module} on the command line)")
        if self.module is not None and not (isinstance(self.module, str) and self.module.isascii()
                                            and all(part.isidentifier() for part in self.module.split("."))):
            raise ValueError(f"{self.env_id}: module must be a dotted Python module name, got {self.module!r}")
        for name in ("observation_low", "observation_high", "action_low", "action_high"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
            if value.size > MAX_DIMS:
                raise ValueError(f"{self.env_id}: {name} has {value.size} dimensions (at most {MAX_DIMS})")
        object.__setattr__(self, "policy_sizes", MappingProxyType(
            {k: _hidden_sizes(self.env_id, k, v) for k, v in dict(self.policy_sizes).items()}))
        object.__setattr__(self, "pgpe", MappingProxyType(dict(self.pgpe)))
        object.__setattr__(self, "search", MappingProxyType(dict(self.search)))
        check_number(f"{self.env_id}: autoencoder_lr", self.autoencoder_lr, high=MAX_LR)
        low, high = self.observation_low, self.observation_high
        if low.ndim != 1 or low.shape != high.shape or not np.all(high > low) or not np.isfinite(low + high).all():
            raise ValueError(f"{self.env_id}: the standardisation box must be finite, 1-D, with high > low")
        if self.action_low.ndim != 1 or self.action_low.shape != self.action_high.shape:
            raise ValueError(f"{self.env_id}: action_low and action_high must be 1-D of one length")
        object.__setattr__(self, "max_episode_steps", check_integer(
            f"{self.env_id}: max_episode_steps", self.max_episode_steps, 1, MAX_EPISODE_STEPS + 1))

    @property
    def name(self) -> str:
        """The family's name: the env id."""
        return self.env_id

    @property
    def observation_dim(self) -> int:
        return len(self.observation_low)

    @property
    def action_dim(self) -> int:
        return len(self.action_low)

    @property
    def task_ids(self) -> tuple[str, ...]:
        """Its own task, the env's reward, named by the env id; then the user's own tasks on the env
        (:func:`~latent_envs.envs.registration.register_task`)."""
        return tuple(self._tasks())

    def _tasks(self) -> dict[str, TaskSpec]:
        """Its tasks by id: its own, then the user's on its env (their ids are their env ids)."""
        return {self.env_id: self.task, **{t.id: t for t in user_tasks() if t.family == self.env_id}}

    @property
    def id(self) -> str:
        """The id of its one task (the family is its own task, as a catalogue ``TaskSpec`` is one of
        its family's): the env id."""
        return self.env_id

    def gym_id(self) -> str:
        """The env id, checked to be registered (see :func:`registered_id`) with a time limit."""
        env_id = registered_id(self.env_id, self.module)
        if not gym.spec(env_id).max_episode_steps:
            raise ValueError(f"{env_id}: the env is registered without a time limit (max_episode_steps): its "
                             "episodes might never end")
        return env_id

    def make_env(self, env_id: str | None = None, **kwargs: Any) -> gym.Env:
        """``gym.make(env_id, **kwargs)`` of its env or of a task of the user's on it, :func:`adapt`-ed
        (``env_id``: its own, the default)."""
        (task,) = self.find_tasks([self.env_id if env_id is None else env_id])  # a ValueError for another env
        return adapt(gym.make(self.gym_id(), **kwargs)) if task is self.task else gym.make(task.env_id, **kwargs)

    def check_env(self, env: gym.Env) -> None:
        """A ValueError unless ``env`` (adapted) is this family's env, or a task of the user's on it:
        its id and spaces."""
        own = env.spec.id if env.spec is not None else None
        if own is not None and own not in self.task_ids:
            raise ValueError(f"the env is {own}; the decoder's policies are for {self.env_id}")
        obs, act = env.observation_space.shape, env.action_space
        if obs != (self.observation_dim,) or act.shape != (self.action_dim,):
            raise ValueError(f"the env has observation shape {obs} and action shape {act.shape}; the decoder's "
                             f"policies are for {self.observation_dim} observations -> {self.action_dim} actions")

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """``env`` as the policies see it (:func:`adapt`), checked to be this family's env."""
        env = adapt(env)
        self.check_env(env)
        return env

    # -- rollouts -------------------------------------------------------------------------------------
    def find_tasks(self, ids: Sequence[str]) -> list[TaskSpec]:
        """The tasks ``ids`` name, each its own (the env id) or a task of the user's on it; a
        ValueError otherwise."""
        own = self._tasks()
        if not ids or not all(isinstance(i, str) and i in own for i in ids):
            raise ValueError(f"{self.env_id}'s tasks are {', '.join(own)}; got tasks {list(ids)}")
        return [own[i] for i in ids]

    @functools.cached_property
    def task(self) -> TaskSpec:
        """Its one task: the env's own reward until the env ends its episode."""
        return EnvTaskSpec.of(self.env_id)

    def probe_states(self) -> np.ndarray:
        """A ValueError: an env outside the catalogue has the probe states that
        :func:`~latent_envs.pretraining.probes.profile_env` measured (a run folder's ``probes.npy``),
        which are passed as ``states``."""
        raise ValueError(f"{self.env_id} is outside the catalogue: pass the probe states profile_env measured "
                         "(states=)")

    def default_chunk(self, vectorization: str = "sync") -> int:
        """Sub-envs stepped together by default: :data:`NUM_ENVS` of the vectorization."""
        if vectorization not in NUM_ENVS:
            raise ValueError(f"vectorization must be one of {', '.join(NUM_ENVS)}, got {vectorization!r}")
        return NUM_ENVS[vectorization]

    def simulator(self, capacity: int, threads: int = 1, vectorization: str = "sync") -> VectorEnvSimulator:
        """``capacity`` sub-envs of Gymnasium's vector env as the engine's episode slots (``threads``:
        unused, each sub-env steps on its own)."""
        self.default_chunk(vectorization)  # a ValueError for an unknown vectorization
        return VectorEnvSimulator(self, capacity, vectorization)

    # -- storage -------------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "observation_low": self.observation_low.tolist(),
            "observation_high": self.observation_high.tolist(),
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "max_episode_steps": self.max_episode_steps,
            "policy_sizes": {k: list(v) for k, v in self.policy_sizes.items()},
            "pgpe": dict(self.pgpe),
            "search": dict(self.search),
            "autoencoder_lr": self.autoencoder_lr,
            **({"module": self.module} if self.module else {}),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> GymFamily:
        """The family :meth:`to_json` wrote; a ValueError if ``data`` is not one. Nothing is imported."""
        if not isinstance(data, Mapping):
            raise ValueError(f"not a latent-envs env family (a {type(data).__name__}, not an object)")
        try:
            return cls(**data)
        except (TypeError, ValueError, OverflowError) as error:
            raise ValueError(f"not a latent-envs env family ({error})") from None

    def __reduce__(self) -> tuple[Any, tuple[dict[str, Any]]]:
        """Pickle (and copy) as its JSON."""
        return GymFamily.from_json, (self.to_json(),)

    def _key(self) -> str:
        return json.dumps(self.to_json(), sort_keys=True)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GymFamily) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


class VectorEnvSimulator(Simulator):
    """``capacity`` sub-envs of ``gym.make_vec`` (``"sync"``, or ``"async"`` worker processes), autoreset
    disabled, as the engine's episode slots: slot ``k`` starts an episode with ``reset(seed=...)`` of its
    sub-env, and its features are :func:`env_features` (the env's ``reward``, whether the env
    ``ended`` the episode, ...). Gymnasium steps every sub-env at once: a slot without an episode
    restarts unseeded when its episode ends and steps on, ignored."""

    def __init__(self, family: GymFamily, capacity: int, vectorization: str = "sync"):
        self.family, self.capacity = family.env_id, capacity
        self.torch_threads = torch.get_num_threads()  # the policy forward's, as set
        self._envs = gym.make_vec(family.gym_id(), num_envs=capacity, vectorization_mode=vectorization,
                                  wrappers=[adapt],
                                  vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED, "copy": False})
        self._obs = np.zeros((capacity, family.observation_dim))
        self._actions = np.zeros((capacity, family.action_dim), dtype=np.float32)
        self._ended = np.zeros(capacity, dtype=bool)  # sub-envs to reset before they step again
        self._first = True

    def start(self, slots: Slots, seeds: np.ndarray) -> None:
        mask = np.zeros(self.capacity, dtype=bool)
        mask[slots] = True
        reset_seeds: list[int | None] = [None] * self.capacity
        for slot, seed in zip(np.arange(self.capacity)[slots], seeds, strict=True):
            reset_seeds[slot] = int(seed)
        if self._first:  # every sub-env starts here
            self._obs[:], _ = self._envs.reset(seed=reset_seeds)
            self._first = False
        else:
            self._reset(reset_seeds, mask | self._ended)

    def observe(self, slots: Slots) -> np.ndarray:
        return self._obs[slots]

    def step(self, slots: Slots, actions: np.ndarray) -> Features:
        if self._ended.any():  # slots left without an episode restart, unseeded
            self._reset([None] * self.capacity, self._ended)
        self._actions[slots] = actions
        obs, reward, terminated, truncated, info = self._envs.step(self._actions)
        self._obs[:] = obs
        features = env_features(self._obs.copy(), np.asarray(reward, dtype=np.float64), terminated, truncated, info)
        self._ended = features["ended"].copy()
        return {name: value[slots] for name, value in features.items()}

    def _reset(self, seeds: list[int | None], mask: np.ndarray) -> None:
        obs, _ = self._envs.reset(seed=seeds, options={"reset_mask": mask})
        self._obs[mask] = obs[mask]
        self._ended &= ~mask

    def close(self) -> None:
        self._envs.close()


def _hidden_sizes(env_id: str, size: str, hidden: Any) -> tuple[int, ...]:
    """``hidden``, a policy size's hidden layer widths, checked to be within the bounds."""
    if not isinstance(size, str) or not isinstance(hidden, (list, tuple)) or not 1 <= len(hidden) <= MAX_LAYERS:
        raise ValueError(f"{env_id}: policy size {size!r} must list 1 to {MAX_LAYERS} hidden widths, got {hidden!r}")
    return tuple(check_integer(f"{env_id}: a hidden width of {size!r}", w, 1, MAX_WIDTH + 1) for w in hidden)
