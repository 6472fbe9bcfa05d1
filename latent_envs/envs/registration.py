"""Tasks of the user's own: a new reward on a learnt behaviour space, registered from code or a file.

A task of one's own is a reward over a family's named features under an id of the user's
namespace: ``register_task("my/HopperBackUpright-v0", family="hopper", reward=...)`` registers
the Gymnasium env ``my/HopperBackUpright-v0`` and its latent twin
``my/LatentHopperBackUpright-v0``. The family is either

- a catalogue family (``"hopper"``): the task runs in the family's task env and batched
  simulator, on the features of ``docs/tasks.md``; its twin's decoder is the family's bundled one
  unless ``decoder=`` names another;
- the Gymnasium id of an env outside the catalogue (``"Pendulum-v1"``): the task rescores that
  env's steps (:class:`~latent_envs.envs.gym_family.GymTaskEnv`; features: the env's ``reward``,
  ``observation``, ``terminated``, ``ended`` and the numbers of its ``info``), in Gymnasium's
  vector envs in the engine; episodes end where the env ends them; the twin takes the decoder
  that :func:`latent_envs.pretrain` made for that env.

Either way the task then runs wherever the family's own tasks run: ``gym.make``, ``gym.make_vec``
of its twin, :func:`latent_envs.evaluate`, :func:`latent_envs.optimize`, a grid on Ray.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym

from .._checks import check_number
from .catalogue import _USER_TASKS, FAMILY_NAMES, NAMESPACE, TaskSpec, load_family, names_task
from .gym_family import PGPE_SETTINGS, SEARCH_SETTINGS, env_feature_names, registered_id, split_env_id
from .rewards import make_reward

#: the entry point of a task's Gymnasium env on an env outside the catalogue
GYM_TASK_ENTRY_POINT = "latent_envs.envs.gym_family:GymTaskEnv"
#: what a task entry of a task file may hold (its reward an entry: a file holds no code)
_TASK_FILE_KEYS = ("family", "reward", "terminates_when", "reward_threshold", "description", "search", "decoder")


@dataclass(frozen=True)
class UserTaskSpec(TaskSpec):
    """A task of the user's own: it pickles by value and registers itself again where it is
    unpickled (a Ray worker, a subprocess)."""

    @property
    def pgpe(self) -> Mapping[str, Any]:
        """The paper's Latent PGPE settings of its latent twin: its family's."""
        return load_family(self.family).pgpe if self.family in FAMILY_NAMES else PGPE_SETTINGS

    def __reduce__(self) -> tuple[Any, tuple[dict[str, Any]]]:
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields["search"] = dict(fields["search"])
        if isinstance(fields["reward"], Mapping):
            fields["reward"] = dict(fields["reward"])
        return _restore_task, (fields,)


def register_task(
    task_id: str,
    family: str,
    reward: Mapping[str, Any] | Callable[..., Any],
    terminates_when: str | None = None,
    reward_threshold: float | None = None,
    description: str = "",
    search: Mapping[str, Any] | None = None,
    decoder: str | None = None,
) -> TaskSpec:
    """Add a task of your own to ``family`` (a catalogue family, or the Gymnasium id of an env
    outside the catalogue) and register it with Gymnasium as ``task_id`` (``"NS/Name-vN"``, a
    namespace of your own) and its latent twin ``"NS/LatentName-vN"`` (on ``decoder``; default:
    a catalogue family's bundled one, none for another env: pass one where the twin is made).

    ``reward`` is a catalogue reward entry (``{"kind": "indicator", "feature": "x_velocity",
    "below": -0.2}``, see :mod:`latent_envs.envs.rewards`) or a function ``reward(features,
    terminated)`` of the family's named features, written with array arithmetic so that it scores
    one step and a batch of thousands alike; ``terminates_when`` names a boolean feature that ends
    the episode (``None``: the time limit only; an env outside the catalogue ends its episodes
    itself); ``search`` overrides entries of the family's default search of the latent twin.
    Registering the same definition again does nothing; a task id never changes meaning.
    """
    from gymnasium.envs.registration import parse_env_id

    try:
        namespace, name, version = parse_env_id(task_id)
    except Exception:  # gymnasium.error.Error: not an id at all
        raise ValueError(f"{task_id!r} is not a Gymnasium id such as 'my/HopperBackUpright-v0'") from None
    if namespace in (None, NAMESPACE) or version is None or name.startswith("Latent"):
        raise ValueError(f"a task of your own needs an id NS/Name-vN in a namespace of your own (not {NAMESPACE}), "
                         f"its name not starting with 'Latent' (the twin's prefix), got {task_id!r}")
    names, defaults, terminates_when = _family_features(family, terminates_when)
    if not callable(reward):
        feature = getattr(make_reward(reward), "feature", None)  # a ValueError for an unknown kind or bounds
        if feature is not None and feature not in names:
            raise ValueError(f"{family} has no feature {feature!r}; its features: {', '.join(names)}")
        reward = MappingProxyType(dict(reward))
    if terminates_when is not None and terminates_when not in names:
        raise ValueError(f"terminates_when must name a boolean feature of {family}, got {terminates_when!r}; its "
                         f"features: {', '.join(names)}")
    if reward_threshold is not None:
        check_number("reward_threshold", reward_threshold, low=-math.inf, high=math.inf)
    for key, value, kind in (("description", description, str), ("search", search, Mapping),
                             ("decoder", decoder, str)):
        if value is not None and not isinstance(value, kind):
            raise ValueError(f"{key} must be a {kind.__name__}, got {value!r}")
    spec = UserTaskSpec(id=task_id, family=family, description=description, reward=reward,
                        terminates_when=terminates_when, reward_threshold=reward_threshold,
                        search=MappingProxyType({**defaults, **(search or {})}), decoder=decoder)
    old = _USER_TASKS.get(task_id)
    if old is not None:
        if old != spec:
            raise ValueError(f"task {task_id} is already registered with another definition")
        return old
    taken = (spec.env_id, spec.latent_env_id)
    if any(i in gym.registry for i in taken):
        raise ValueError(f"{' or '.join(i for i in taken if i in gym.registry)} is already a registered Gymnasium id")
    _USER_TASKS[task_id] = spec
    register_with_gymnasium(spec)
    return spec


def _family_features(family: str, terminates_when: str | None) -> tuple[tuple[str, ...], Mapping[str, Any], str | None]:
    """``(feature names, default search, terminates_when)`` of a task on ``family``; a ValueError
    for a family that is neither in the catalogue nor a registered env outside it."""
    if family in FAMILY_NAMES:
        entry = load_family(family)
        if terminates_when is not None and terminates_when not in entry.boolean_features():
            raise ValueError(f"terminates_when must name a boolean feature of {family}, got {terminates_when!r}; "
                             f"its boolean features: {', '.join(entry.boolean_features())}")
        return entry.feature_names(), entry.search, terminates_when
    module, plain = split_env_id(family) if isinstance(family, str) else (None, None)
    if plain is None or module is not None or names_task(plain) or not re.search(r"-v\d+$", plain):
        hint = f" (import {module} yourself and pass {plain!r})" if module else ""
        raise ValueError(f"unknown environment family {family!r}: a task's family is one of the catalogue's "
                         f"({', '.join(FAMILY_NAMES)}) or the plain id of a Gymnasium env outside it{hint}")
    registered_id(family)  # a ValueError that says which module to import
    if terminates_when not in (None, "ended"):
        raise ValueError(f"{family} ends its episodes itself (terminated or truncated): a task on it takes no "
                         f"terminates_when, got {terminates_when!r}")
    return env_feature_names(family), SEARCH_SETTINGS, "ended"


def register_task_file(path: str | os.PathLike) -> tuple[TaskSpec, ...]:
    """Register the tasks of a JSON file ``{"tasks": {"NS/Name-vN": {"family": ..., "reward":
    {...}, ...}}}`` (the arguments of :func:`register_task`, the reward a catalogue entry); a
    ValueError naming the file and the task if one is malformed."""
    from .._io import read_json

    data = read_json(path, "task file")
    if not isinstance(data, dict) or not isinstance(data.get("tasks"), dict) or set(data) != {"tasks"}:
        raise ValueError(f'{path}: a task file is {{"tasks": {{"NS/Name-vN": {{"family": ..., "reward": ...}}}}}}')
    specs = []
    for task_id, entry in data["tasks"].items():
        if not isinstance(entry, dict) or not {"family", "reward"} <= set(entry) <= set(_TASK_FILE_KEYS) or not (
                isinstance(entry["reward"], dict)):
            raise ValueError(f"{path}: task {task_id!r} must be an object with family and reward (an object) and "
                             f"at most {', '.join(_TASK_FILE_KEYS)}")
        try:
            specs.append(register_task(task_id, **entry))
        except (TypeError, ValueError, KeyError) as error:
            raise ValueError(f"{path}: task {task_id!r}: {error}") from None
    return tuple(specs)


def _restore_task(fields: dict[str, Any]) -> TaskSpec:
    """A user's task unpickled: registered here, unless it already is (a worker that unpickled
    it before holds it, its reward function a copy of the same)."""
    if fields["id"] in _USER_TASKS:
        return _USER_TASKS[fields["id"]]
    return register_task(fields.pop("id"), fields.pop("family"), **fields)


def register_with_gymnasium(task: TaskSpec) -> None:
    """Register ``task`` as its Gymnasium id and its latent twin (idempotent)."""
    if task.family in FAMILY_NAMES:
        family = load_family(task.family)
        entry_point, steps, decoder = f"{family.module}:ENV", family.max_episode_steps, task.decoder or (
            family.latent_decoder)
    else:  # the env itself, rescored, under its own time limit
        entry_point, steps, decoder = GYM_TASK_ENTRY_POINT, gym.spec(task.family).max_episode_steps, task.decoder
    if task.env_id not in gym.registry:
        gym.register(id=task.env_id, entry_point=entry_point, kwargs={"task": task.id},
                     max_episode_steps=steps, reward_threshold=task.reward_threshold)
    if task.latent_env_id not in gym.registry:
        gym.register(id=task.latent_env_id, entry_point="latent_envs.latent.latent_env:LatentActionEnv",
                     vector_entry_point="latent_envs.latent.latent_env:LatentVectorEnv",
                     kwargs={"env": task.env_id, "twin_of": task.env_id, **({"decoder": decoder} if decoder else {})},
                     reward_threshold=task.reward_threshold)  # the reward is a mean return of the task
