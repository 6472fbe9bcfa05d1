"""The task catalogue: the data behind every behavioural task.

Each environment family has one JSON file in ``tasks/`` (installed as the package data
``latent_envs.tasks``) holding its horizon, the state bounds that standardise policy inputs,
its action dimension, the layout of its probe states, the engine's chunk of episodes, the
paper's PGPE settings and the package's default search, the policy sizes, the thresholds of its
terminations, the default learning rate of its autoencoder and, per task, a reward
*specification* (and, where it differs from the family's, its default search).
The reward and termination *code* lives once in :mod:`latent_envs.envs.rewards` and the family
modules; the catalogue only names and parameterises it.

Tasks of the user's own (:mod:`latent_envs.envs.registration`) join the catalogue at run time, under
an id of the user's namespace (``"my/HopperBackUpright-v0"``, latent twin
``"my/LatentHopperBackUpright-v0"``); they run wherever a catalogue task runs.
"""

from __future__ import annotations

import functools
import importlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np

from .rewards import make_reward
from .wrappers import act_in_unit_box

NAMESPACE = "latent_envs"
#: every family of the catalogue: one ``tasks/<name>.json`` each, in alphabetical order
FAMILY_NAMES: tuple[str, ...] = tuple(sorted(
    entry.name.removesuffix(".json") for entry in resources.files("latent_envs.tasks").iterdir()
    if entry.name.endswith(".json")))


@dataclass(frozen=True)
class TaskSpec:
    """One behavioural task: a reward over the family's features and the feature that ends it."""

    #: the catalogue's id without namespace, e.g. ``"HopperJump-v0"``; a user's task's whole id
    id: str
    family: str
    description: str
    #: a catalogue reward entry (:mod:`latent_envs.envs.rewards`), or a user's ``reward(features, terminated)``
    reward: Mapping[str, Any] | Callable[..., Any]
    terminates_when: str | None  #: name of a boolean feature, or ``None`` (time limit only)
    reward_threshold: float | None = None  #: the return at which the task counts as solved, where one is set
    #: the package's default search of its latent twin: the family's ``search`` entry, the task's over it
    search: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    decoder: str | None = None  #: its latent twin's decoder (default: the family's bundled one)

    @property
    def env_id(self) -> str:
        """The full Gymnasium id, e.g. ``"latent_envs/HopperJump-v0"``."""
        return self.id if "/" in self.id else f"{NAMESPACE}/{self.id}"

    @property
    def latent_env_id(self) -> str:
        """The id of its latent twin, e.g. ``"latent_envs/LatentHopperJump-v0"``."""
        namespace, _, name = self.env_id.rpartition("/")
        return f"{namespace}/Latent{name}"

    @property
    def pgpe(self) -> Mapping[str, Any]:
        """The paper's Latent PGPE settings of its latent twin: its family's."""
        return load_family(self.family).pgpe

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Pickle (and copy) by reference: the catalogue entry of the same id."""
        return find_task, (_catalogue_id(self, find_task, self.id),)


@dataclass(frozen=True)
class ProbeSpec:
    """How a family's probe states are laid out over its observation box: a ``"grid"`` of
    ``ceil(sqrt(count))`` points per axis (2-D boxes), or ``count`` ``"uniform"`` draws of ``seed``."""

    kind: str
    count: int
    seed: int = 0


@dataclass(frozen=True, eq=False)
class FamilySpec:
    """An environment family's catalogue entry: a :class:`~latent_envs.envs.family.Family`."""

    name: str
    title: str
    module: str  #: the module that defines the family's code (:class:`latent_envs.envs.FamilyModule`)
    base_env: str
    max_episode_steps: int
    observation_low: np.ndarray
    observation_high: np.ndarray
    observation_names: tuple[str, ...]
    action_dim: int
    probes: ProbeSpec  #: the states on which policies' behaviours are compared
    engine_chunk: int  #: episodes the engine simulates at once by default (the fastest measured)
    pgpe: Mapping[str, Any]  #: the paper's Latent PGPE settings for this family (``generations`` included)
    search: Mapping[str, Any]  #: the package's default search of its latent tasks (:mod:`latent_envs.optim.settings`)
    policy_sizes: Mapping[str, tuple[int, ...]]
    latent_decoder: str  #: the bundled decoder of the family's latent tasks
    autoencoder_lr: float  #: the Adam rate ``pretrain`` trains this family's autoencoders at by default
    parameters: Mapping[str, Any]
    tasks: Mapping[str, TaskSpec]

    @property
    def observation_dim(self) -> int:
        return len(self.observation_low)

    @property
    def task_ids(self) -> tuple[str, ...]:
        """Its tasks' ids (without namespace), in catalogue order, then those of the user's own
        registered on it (:func:`register_task`)."""
        return (*self.tasks, *(t.id for t in _USER_TASKS.values() if t.family == self.name))

    def find_tasks(self, ids: Sequence[str]) -> list[TaskSpec]:
        """The tasks ``ids`` name (see :func:`find_task`); a ValueError unless they are this family's."""
        if not ids:
            raise ValueError(f"no tasks given: name at least one of {self.name}'s ({', '.join(self.task_ids)})")
        specs = [find_task(i) for i in ids]
        families = sorted({s.family for s in specs})
        if len(families) > 1:
            raise ValueError(f"tasks of one family only, got {families}: evaluate each family separately")
        if families != [self.name]:
            raise ValueError(f"the policy family is for {self.name}; the tasks {', '.join(ids)} are {families[0]}'s")
        return specs

    def probe_states(self) -> np.ndarray:
        """``(M, S)`` float32 probe states, laid out over the box as its ``probes`` say (read-only)."""
        return _probe_states(self.name)

    def default_chunk(self, vectorization: str = "sync") -> int:
        """Episodes the engine simulates at once by default: :attr:`engine_chunk`."""
        _check_vectorization(self.name, vectorization)
        return self.engine_chunk

    def simulator(self, capacity: int, threads: int = 1, vectorization: str = "sync") -> Any:
        """Its batched simulator (:class:`latent_envs.envs.Simulator`) of ``capacity`` episodes at once, on at
        most ``threads`` threads: the ``simulator`` of its module (:class:`latent_envs.envs.FamilyModule`)."""
        _check_vectorization(self.name, vectorization)
        return importlib.import_module(self.module).simulator(capacity, threads)

    def make_env(self, env_id: str, **kwargs: Any) -> gym.Env:
        """``gym.make`` of its task ``env_id`` (``"HopperJump-v0"`` or ``"latent_envs/HopperJump-v0"``),
        as its policies see it (:meth:`wrap_env`)."""
        return self.wrap_env(gym.make(self.find_tasks([env_id])[0].env_id, **kwargs))

    def feature_names(self) -> tuple[str, ...]:
        """The names of the features its tasks' rewards and terminations read (a step's ``info``)."""
        return tuple(_features(self.name))

    def boolean_features(self) -> tuple[str, ...]:
        """Those of :meth:`feature_names` that a termination may name: the boolean ones."""
        return tuple(name for name, is_bool in _features(self.name).items() if is_bool)

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """``env`` as its policies see it: its own observations, and actions in ``[-1, 1]``
        (Gymnasium's ``RescaleAction`` where the env's box is another, as Pusher's ``[-2, 2]``;
        :mod:`latent_envs.envs.wrappers`)."""
        return act_in_unit_box(env)

    def to_json(self) -> str:
        """Its form in datasets and decoder cards: its name."""
        return self.name

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        """Pickle (and copy) by reference: the catalogue entry of the same name."""
        return load_family, (_catalogue_id(self, load_family, self.name),)


def _check_vectorization(family: str, vectorization: str) -> None:
    if vectorization != "sync":
        raise ValueError(f"{family} steps in one batched simulator: vectorization {vectorization!r} is for Gymnasium "
                         "envs outside the catalogue (sync or async sub-envs)")


@functools.cache
def _features(name: str) -> dict[str, bool]:
    """What one step of the family's env measures, in its order: each feature's name, and whether it is boolean."""
    family = load_family(name)
    env = family.make_env(next(iter(family.tasks)))
    try:
        env.reset(seed=0)
        info = env.step(np.zeros(env.action_space.shape, env.action_space.dtype))[4]
        return {key: np.asarray(value).dtype == bool for key, value in info.items()}
    finally:
        env.close()


@functools.cache
def _probe_states(name: str) -> np.ndarray:
    spec = load_family(name)
    low, high, probes = spec.observation_low, spec.observation_high, spec.probes
    if probes.kind == "grid":
        side = int(np.ceil(np.sqrt(probes.count)))
        axes = [np.linspace(lo, hi, side) for lo, hi in zip(low, high, strict=True)]
        states = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(low))
    else:
        states = np.random.default_rng(probes.seed).uniform(low, high, size=(probes.count, len(low)))
    states = states.astype(np.float32)
    states.setflags(write=False)
    return states


def _catalogue_id(entry: TaskSpec | FamilySpec, lookup: Any, key: str) -> str:
    """``key``, after checking that ``lookup(key)`` is ``entry`` (only catalogue entries pickle by reference)."""
    if lookup(key) is not entry:
        raise TypeError(f"cannot pickle {type(entry).__name__} {key!r}: it is not the catalogue's entry of that name")
    return key


def _freeze(array: list[float]) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64)
    out.setflags(write=False)
    return out


def _probes(raw: Mapping[str, Any]) -> ProbeSpec:
    _known("probes", raw, _PROBE_KEYS)
    probes = ProbeSpec(**raw)
    if probes.kind not in ("grid", "uniform") or not isinstance(probes.count, int) or probes.count < 1:
        raise ValueError(f"probes must be a 'grid' or 'uniform' kind with an integer count >= 1, got {raw}")
    return probes


#: the keys of a catalogue file, of its tasks, of its observation bounds and of its probes
_FAMILY_KEYS = ("family", "title", "module", "base_env", "max_episode_steps", "observation_bounds", "action_dim",
                "probes", "engine_chunk", "pgpe", "search", "policy_sizes", "latent_decoder", "autoencoder_lr",
                "parameters", "tasks")
_TASK_KEYS = ("description", "reward", "terminates_when", "reward_threshold", "search")
_BOUNDS_KEYS, _PROBE_KEYS = ("low", "high", "names"), ("kind", "count", "seed")
#: the package that holds the families' modules: the only one a catalogue file may name
_MODULES = "latent_envs.envs."


def _known(where: str, raw: Mapping[str, Any], keys: tuple[str, ...]) -> None:
    """A ValueError naming the keys of ``raw`` (found at ``where``) that are not ``keys``."""
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where} must be an object, got {raw!r}")
    unknown = sorted(map(str, set(raw) - set(keys)))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; known: {', '.join(keys)}")


@functools.cache
def load_family(name: str) -> FamilySpec:
    """The catalogue entry of family ``name`` (one of :data:`FAMILY_NAMES`)."""
    if name not in FAMILY_NAMES:
        raise ValueError(f"unknown environment family {name!r}; known: {', '.join(FAMILY_NAMES)}")
    return family_from_json(json.loads(resources.files("latent_envs.tasks").joinpath(f"{name}.json").read_text()))


def family_from_json(raw: Mapping[str, Any]) -> FamilySpec:
    """A :class:`FamilySpec` from the contents of a catalogue file ``tasks/<name>.json``; a
    ValueError naming the file and the key if one is missing, unknown or malformed."""
    name = raw.get("family", "?") if isinstance(raw, Mapping) else "?"
    try:
        _known("the file", raw, _FAMILY_KEYS)
        return _family(name, raw)
    except KeyError as error:
        raise ValueError(f"tasks/{name}.json: missing key {error}") from None
    except (TypeError, ValueError) as error:
        raise ValueError(f"tasks/{name}.json: {error}") from None


def _family(name: str, raw: Mapping[str, Any]) -> FamilySpec:
    bounds = raw["observation_bounds"]
    _known("observation_bounds", bounds, _BOUNDS_KEYS)
    low, high = _freeze(bounds["low"]), _freeze(bounds["high"])
    if low.ndim != 1 or low.shape != high.shape or len(bounds["names"]) != len(low) or not np.all(high > low):
        raise ValueError("observation bounds must be lists of one length, low, high and names, with high > low")
    if not isinstance(raw["module"], str) or not raw["module"].startswith(_MODULES):
        raise ValueError(f"module must name a module of {_MODULES.rstrip('.')}, got {raw['module']!r}")
    if not isinstance(raw["tasks"], Mapping) or not raw["tasks"]:
        raise ValueError(f"tasks must be an object of task ids, got {raw['tasks']!r}")
    for task_id, entry in raw["tasks"].items():
        _known(f"task {task_id}", entry, _TASK_KEYS)
        missing = sorted({"description", "reward", "terminates_when"} - set(entry))
        if missing:
            raise ValueError(f"task {task_id}: missing keys {missing}")
        try:
            make_reward(entry["reward"])
        except ValueError as error:
            raise ValueError(f"task {task_id}: {error}") from None
    tasks = {
        task_id: TaskSpec(
            id=task_id,
            family=name,
            description=entry["description"],
            reward=MappingProxyType(dict(entry["reward"])),
            terminates_when=entry["terminates_when"],
            reward_threshold=entry.get("reward_threshold"),
            search=MappingProxyType({**raw["search"], **entry.get("search", {})}),
        )
        for task_id, entry in raw["tasks"].items()
    }
    return FamilySpec(
        name=name,
        title=raw["title"],
        module=raw["module"],
        base_env=raw["base_env"],
        max_episode_steps=int(raw["max_episode_steps"]),
        observation_low=low,
        observation_high=high,
        observation_names=tuple(bounds["names"]),
        action_dim=int(raw["action_dim"]),
        probes=_probes(raw["probes"]),
        engine_chunk=int(raw["engine_chunk"]),
        pgpe=MappingProxyType(dict(raw["pgpe"])),
        search=MappingProxyType(dict(raw["search"])),
        policy_sizes=MappingProxyType({k: tuple(v) for k, v in raw["policy_sizes"].items()}),
        latent_decoder=raw["latent_decoder"],
        autoencoder_lr=float(raw["autoencoder_lr"]),
        parameters=MappingProxyType(dict(raw["parameters"])),
        tasks=MappingProxyType(tasks),
    )


def all_tasks() -> dict[str, TaskSpec]:
    """Every task of the catalogue, by its id without namespace, and every user's task, by its id."""
    return {**{tid: task for fam in FAMILY_NAMES for tid, task in load_family(fam).tasks.items()}, **_USER_TASKS}


#: tasks of the user's own code (:func:`latent_envs.envs.registration.register_task`), by id
_USER_TASKS: dict[str, TaskSpec] = {}


def user_tasks() -> tuple[TaskSpec, ...]:
    """The tasks registered with :func:`~latent_envs.envs.registration.register_task`, in order."""
    return tuple(_USER_TASKS.values())


def parse_task_id(env_id: str) -> tuple[str, bool]:
    """``(task id, latent)`` of an id as Gymnasium spells it, with Gymnasium's ``parse_env_id``.

    ``"HopperJump-v0"``, ``"latent_envs/HopperJump-v0"`` and ``"latent_envs:latent_envs/HopperJump-v0"``
    (a module to import first, as ``gym.make`` takes it) give ``("HopperJump-v0", False)``; the
    latent twin ``"latent_envs/LatentHopperJump-v0"`` gives ``("HopperJump-v0", True)``. The
    task is not looked up (:func:`find_task` does).
    """
    from gymnasium.envs.registration import parse_env_id

    try:
        namespace, name, version = parse_env_id(env_id.rpartition(":")[2])
    except Exception:  # gymnasium.error.Error: not an id at all
        raise ValueError(f"{env_id!r} is not a task id such as 'latent_envs/HopperJump-v0'") from None
    if version is None or (namespace not in (None, NAMESPACE) and not any(
            t.startswith(f"{namespace}/") for t in _USER_TASKS)):
        raise ValueError(f"{env_id!r} is not a task id such as '{NAMESPACE}/HopperJump-v0'")
    prefix = "" if namespace in (None, NAMESPACE) else f"{namespace}/"
    latent = name.startswith("Latent") and f"{prefix}{name}-v{version}" not in all_tasks()
    return f"{prefix}{name.removeprefix('Latent') if latent else name}-v{version}", latent


def names_task(env_id: str) -> bool:
    """Whether ``env_id`` names a task of the catalogue or of the user's, or its latent twin."""
    try:
        return parse_task_id(env_id)[0] in all_tasks()
    except ValueError:
        return False


def find_task(task_id: str) -> TaskSpec:
    """Look a task up by ``"HopperJump-v0"``, ``"latent_envs/HopperJump-v0"`` or
    ``"latent_envs:latent_envs/HopperJump-v0"`` (see :func:`parse_task_id`)."""
    tasks = all_tasks()
    if not isinstance(task_id, str):
        raise ValueError(f"a task id is a string such as 'HopperJump-v0', got {task_id!r}; "
                         "see latent_envs.list_tasks()")
    try:
        short, latent = parse_task_id(task_id)
    except ValueError:
        short, latent = task_id, False
    if latent or short not in tasks:
        import difflib

        close = [short] if latent and short in tasks else difflib.get_close_matches(short, tasks, n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        kind = "a latent task id where a task id is wanted" if latent and short in tasks else "unknown task"
        raise ValueError(f"{kind} {task_id!r}.{hint} See latent_envs.list_tasks().")
    return tasks[short]
