"""The task catalogue: the data behind every behavioural task.

Each environment family has one JSON file in ``tasks/`` (installed as the package data
``latent_envs.tasks``) holding its horizon, the state bounds that standardise policy inputs,
its action dimension, the layout of its probe states, the engine's chunk of episodes, the
paper's PGPE settings and the package's default search, the policy sizes, the thresholds of its
terminations, the default learning rate of its autoencoder and, per task, a reward
*specification* (and, where it differs from the family's, its default search).
The reward and termination *code* lives once in :mod:`latent_envs.rewards` and the family
modules; the catalogue only names and parameterises it.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from types import MappingProxyType
from typing import Any

import numpy as np

NAMESPACE = "latent_envs"
#: every family of the catalogue: one ``tasks/<name>.json`` each, in alphabetical order
FAMILY_NAMES: tuple[str, ...] = tuple(sorted(
    entry.name.removesuffix(".json") for entry in resources.files("latent_envs.tasks").iterdir()
    if entry.name.endswith(".json")))


@dataclass(frozen=True)
class TaskSpec:
    """One behavioural task: a reward over the family's features and the feature that ends it."""

    id: str  #: registered Gymnasium id without namespace, e.g. ``"HopperJump-v0"``
    family: str
    description: str
    reward: Mapping[str, Any]
    terminates_when: str | None  #: name of a boolean feature, or ``None`` (time limit only)
    reward_threshold: float | None = None  #: the return at which the task counts as solved, where one is set
    #: the package's default search of its latent twin: the family's ``search`` entry, the task's over it
    search: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def env_id(self) -> str:
        """The full Gymnasium id, e.g. ``"latent_envs/HopperJump-v0"``."""
        return f"{NAMESPACE}/{self.id}"

    @property
    def latent_env_id(self) -> str:
        """The id of its latent twin, e.g. ``"latent_envs/LatentHopperJump-v0"``."""
        return f"{NAMESPACE}/Latent{self.id}"

    @property
    def pgpe(self) -> Mapping[str, Any]:
        """The paper's Latent PGPE settings of its latent twin: its family's."""
        return load_family(self.family).pgpe

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        """Pickle (and copy) by reference: the catalogue entry of the same id."""
        return find_task, (_catalogue_id(self, find_task, self.id),)


@dataclass(frozen=True)
class ProbeSpec:
    """How a family's probe states are laid out over its observation box: a ``"grid"`` of
    ``ceil(sqrt(count))`` points per axis (2-D boxes), or ``count`` ``"uniform"`` draws of ``seed``."""

    kind: str
    count: int
    seed: int = 0


@dataclass(frozen=True)
class FamilySpec:
    """An environment family's catalogue entry."""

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
        """Its tasks' ids (without namespace), in catalogue order."""
        return tuple(self.tasks)

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        """Pickle (and copy) by reference: the catalogue entry of the same name."""
        return load_family, (_catalogue_id(self, load_family, self.name),)


def _catalogue_id(entry: TaskSpec | FamilySpec, lookup: Any, key: str) -> str:
    """``key``, after checking that ``lookup(key)`` is ``entry`` (only catalogue entries pickle by reference)."""
    if lookup(key) is not entry:
        raise TypeError(f"cannot pickle {type(entry).__name__} {key!r}: it is not the catalogue's entry of that name")
    return key


def _freeze(array: list[float]) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64)
    out.setflags(write=False)
    return out


def _probes(family: str, raw: Mapping[str, Any]) -> ProbeSpec:
    probes = ProbeSpec(**raw)
    if probes.kind not in ("grid", "uniform") or probes.count < 1:
        raise ValueError(f"tasks/{family}.json: probes must be a 'grid' or 'uniform' kind with count >= 1, got {raw}")
    return probes


@functools.cache
def load_family(name: str) -> FamilySpec:
    """The catalogue entry of family ``name`` (one of :data:`FAMILY_NAMES`)."""
    if name not in FAMILY_NAMES:
        raise ValueError(f"unknown environment family {name!r}; known: {', '.join(FAMILY_NAMES)}")
    return family_from_json(json.loads(resources.files("latent_envs.tasks").joinpath(f"{name}.json").read_text()))


def family_from_json(raw: Mapping[str, Any]) -> FamilySpec:
    """A :class:`FamilySpec` from the contents of a catalogue file ``tasks/<name>.json``; a
    ValueError naming the file and the key if one is missing."""
    name = raw.get("family", "?")
    try:
        return _family(name, raw)
    except KeyError as error:
        raise ValueError(f"tasks/{name}.json: missing key {error}") from None


def _family(name: str, raw: Mapping[str, Any]) -> FamilySpec:
    bounds = raw["observation_bounds"]
    low, high = _freeze(bounds["low"]), _freeze(bounds["high"])
    if low.shape != high.shape or not np.all(high > low):
        raise ValueError(f"tasks/{name}.json: observation bounds must have equal length and high > low")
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
        probes=_probes(name, raw["probes"]),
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
    """Every task of the catalogue, by its id without namespace."""
    return {tid: task for fam in FAMILY_NAMES for tid, task in load_family(fam).tasks.items()}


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
    if namespace not in (None, NAMESPACE) or version is None:
        raise ValueError(f"{env_id!r} is not a {NAMESPACE} task id such as '{NAMESPACE}/HopperJump-v0'")
    latent = name.startswith("Latent") and f"{name}-v{version}" not in all_tasks()
    return f"{name.removeprefix('Latent') if latent else name}-v{version}", latent


def find_task(task_id: str) -> TaskSpec:
    """Look a task up by ``"HopperJump-v0"``, ``"latent_envs/HopperJump-v0"`` or
    ``"latent_envs:latent_envs/HopperJump-v0"`` (see :func:`parse_task_id`)."""
    tasks = all_tasks()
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
