"""Search settings: the paper's Latent PGPE, and the package's defaults per task.

A :class:`SearchSettings` names the algorithm, its population, initial spread and generations,
PGPE's learning rates, and an optional warm start. ``search_settings(task, "paper")`` is the
paper's Latent PGPE for the task's family (appendix "(Latent) PGPE"; the catalogue's ``pgpe``
entry); ``search_settings(task)`` the package's default, the catalogue's ``search`` entry of the
family with the task's own ``search`` entry over it. The defaults were chosen by measurement
(``benchmarks/defaults.py``, docs/optimization.md): on these low-dimensional latent spaces a
batch of uniform codes, the best of them scored again on several episodes, finds the basin, and
CMA-ES, whose step size adapts, refines it; PGPE from the box's centre stays in the first basin
it meets, and its fixed spread keeps sampling across the edges of narrow ridges.

The warm start: ``warm_start`` codes drawn uniformly from the latent env's action space are
scored on one episode each, in one batched rollout (cut short at ``warm_steps`` steps where it is
set: a first look that ranks the codes at a fraction of their episodes' cost); the ``warm_top``
best are scored again on ``warm_episodes`` whole episodes each, and the best mean is where the
search starts. With ``restarts``
the search runs ``1 + restarts`` times, each from the next of those codes (best first, seeds
``seed + r``), and the solution of each is scored on ``warm_episodes`` episodes: the best is the
result. Every one of those episodes counts in the env steps used.

With ``search_steps`` the generations' episodes are cut short at that many steps: the candidates
are ranked by the first part of their episodes, for a fraction of the cost of whole ones, which
pays where the behaviour shows early. The warm start's second looks, the choice among restarts,
the curve and the final evaluation still run whole episodes.

Past the decoder: with ``refine="weights"`` the search continues from the latent solution in the
decoded policy's weights, for ``refine_generations`` generations of Parameter PGPE with the
family's paper settings (its ``pgpe`` entry: population, learning rates) but the initial spread
``refine_std`` (0.05: the paper's 0.3-0.6 is made for a random start, and around a decoded policy
its samples lose the behaviour) and a centre rate scaled by the same factor (Adam moves every
weight by about its rate each generation, so the paper's rate would step several spreads away
from the decoded policy at once), each candidate scored on the latent env's episodes per code.
Where the decoder holds none of the behaviour (the HalfCheetah flips), the paper's spread makes
the refinement Parameter PGPE itself, from the decoded policy instead of a random one. The
refined weights are then scored against the decoded ones on ``warm_episodes`` episodes (the same
seeds for both), and the better is the solution, so the refinement never returns a policy that
scored below its start.

With ``refine="sac"`` the search continues from the latent solution with Stable-Baselines3's SAC
on the task's plain env, its actor the decoded policy (the same network: the input
standardisation folded into the first layer, :meth:`~latent_envs.MLPPolicyFamily.linear_layers`),
for ``refine_steps`` env steps, with the paper's SAC hyper-parameters (:data:`SAC_REFINE`). Where
a behaviour lies outside the decoder's space and its reward is dense, as Mountain Car height's
hovering or Hopper forward's sustained run, value learning finds what weight perturbations lose.
The refined actor is compared with the decoded policy as above. SB3 starts the actor's Gaussian
(before the tanh) at a spread of about 1, which on a balance task such as Hopper jump makes the
decoded policy's first episodes those of a random one; ``refine_action_std`` starts it at that
spread instead. An actor's score can swing by hundreds within a few thousand steps of SAC:
with ``refine_keep="best"`` the actor of the curve row whose training episodes scored best is
compared with the decoded policy too (on the same episodes), beside the last one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from .._checks import check_integer, check_number

ALGOS = ("pgpe", "cma", "ppo", "sac")
#: algorithms that start from a point, and so can be warm-started
STARTED = ("pgpe", "cma")
#: what a search may continue in once the latent search ends (None: nothing)
REFINE = ("weights", "sac")
#: which of SAC's actors a refinement compares with its start: the last, or the last and the best row's
KEEP = ("last", "best")
SETTINGS = ("default", "paper")
SettingsName = Literal["default", "paper"]
#: the bounds of each integer setting, ``[low, high]``: what a command line or a file may ask for
BOUNDS = {"popsize": (2, 10_000), "generations": (1, 1_000_000), "warm_start": (0, 1_000_000),
          "warm_top": (0, 1_000_000), "warm_episodes": (1, 10_000), "restarts": (0, 1_000),
          "refine_generations": (1, 1_000_000), "refine_steps": (1, 1_000_000_000)}
#: SAC's keywords in ``refine="sac"``: the paper's (appendix "Baseline Hyperparameters", SB3's
#: defaults elsewhere) without gSDE, whose noise layer the decoded network has no place for
SAC_REFINE = {"tau": 0.01, "train_freq": 32, "gradient_steps": 32, "ent_coef": 0.1, "buffer_size": 50_000}
#: the largest step size or learning rate a setting may hold
MAX_RATE = 1e3


@dataclass(frozen=True)
class SearchSettings:
    """How ``optimize`` searches a latent task (see the module docstring).

    ``popsize`` codes per generation (PGPE, CMA-ES; SB3 takes ``generations x popsize`` steps),
    ``std_init`` the initial spread in the normalised action space; ``center_lr``, ``std_lr`` and
    ``center_lr_final`` are PGPE's (:class:`latent_envs.optim.PGPE`).
    """

    algo: str = "pgpe"
    popsize: int = 10
    std_init: float = 0.3
    generations: int = 200
    center_lr: float = 0.1
    std_lr: float = 0.1
    center_lr_final: float = 1.0
    warm_start: int = 0
    warm_top: int = 0
    warm_episodes: int = 1
    warm_steps: int | None = None
    search_steps: int | None = None
    restarts: int = 0
    refine: str | None = None
    refine_generations: int = 100
    refine_std: float = 0.05
    refine_steps: int = 100_000
    refine_action_std: float | None = None
    refine_keep: str = "last"

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r}; known: {', '.join(ALGOS)}")
        for name, (low, high) in BOUNDS.items():
            object.__setattr__(self, name, check_integer(name, getattr(self, name), low, high + 1))
        if self.refine_action_std is not None:
            object.__setattr__(self, "refine_action_std", check_number("refine_action_std", self.refine_action_std,
                                                                       high=MAX_RATE))
        if self.refine_keep not in KEEP:
            raise ValueError(f"refine_keep must be one of {', '.join(KEEP)}, got {self.refine_keep!r}")
        for name in ("warm_steps", "search_steps"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_integer(name, getattr(self, name), 1, 1_000_001))
        for name in ("std_init", "center_lr", "std_lr", "center_lr_final", "refine_std"):
            check_number(name, getattr(self, name), high=MAX_RATE)
        if self.refine is not None and self.refine not in REFINE:
            raise ValueError(f"unknown refinement {self.refine!r}; known: {', '.join(REFINE)} (or None)")
        if self.warm_top > self.warm_start:
            raise ValueError(f"warm_top ({self.warm_top}) cannot exceed warm_start ({self.warm_start})")
        if self.restarts and self.warm_top < self.restarts + 1:
            raise ValueError(f"{self.restarts} restarts need a start each: warm_top >= {self.restarts + 1}, "
                             f"got {self.warm_top}")
        if self.warm_start and self.algo not in STARTED:
            raise ValueError(f"warm_start needs a search with a starting point ({', '.join(STARTED)}), "
                             f"not {self.algo}")

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], where: str) -> SearchSettings:
        """Settings from a catalogue entry; unknown keys are refused, naming ``where``."""
        if not isinstance(raw, Mapping):
            raise ValueError(f"{where}: search settings must be an object, got {type(raw).__name__}")
        unknown = set(raw) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"{where}: unknown search settings {sorted(map(str, unknown))}")
        try:
            return cls(**raw)
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None

    def replace(self, **changes: Any) -> SearchSettings:
        """A copy with ``changes``; a warm start is dropped when the algorithm cannot start from a point."""
        if "algo" in changes and changes["algo"] not in STARTED and "warm_start" not in changes:
            changes.update(warm_start=0, warm_top=0, restarts=0)
        return dataclasses.replace(self, **changes)

    @property
    def pgpe(self) -> dict[str, Any]:
        """Keyword arguments of :class:`latent_envs.optim.PGPE` (``generations`` included)."""
        return {"popsize": self.popsize, "std_init": self.std_init, "center_lr": self.center_lr,
                "std_lr": self.std_lr, "center_lr_final": self.center_lr_final, "generations": self.generations}

    @property
    def warm_start_episodes(self) -> int:
        """Episodes the warm start runs."""
        return self.warm_start + self.warm_top * self.warm_episodes

    @property
    def selection_episodes(self) -> int:
        """Episodes that choose among the restarts' solutions (none without restarts)."""
        return (self.restarts + 1) * self.warm_episodes if self.restarts else 0

    def refiner(self, pgpe: Mapping[str, Any]) -> dict[str, Any]:
        """The refinement's Parameter PGPE keywords from the family's paper PGPE ``pgpe``: its
        population and rates, ``refine_generations``, the spread ``refine_std`` and the centre
        rate scaled by the same factor (the paper's step-to-spread ratio)."""
        return {**pgpe, "generations": self.refine_generations, "std_init": self.refine_std,
                "center_lr": pgpe["center_lr"] * self.refine_std / pgpe["std_init"]}

    def refine_episodes(self, popsize: int, episodes: int) -> int:
        """Episode seeds the refinement takes at ``popsize`` (the family's PGPE population) and
        ``episodes`` per candidate, its final comparison included (none without a refinement; SAC
        seeds its env once)."""
        if not self.refine:
            return 0
        return (1 if self.refine == "sac" else self.refine_generations * popsize * episodes) + 2 * self.warm_episodes


def changed_settings(ran: Mapping[str, Any], now: Mapping[str, Any]) -> list[str]:
    """``"name old -> new"`` for each setting that differs between the recorded ``ran`` and ``now``
    (both as :func:`dataclasses.asdict` gives them, or any other mapping of settings); a setting
    ``ran`` lacks, recorded before the setting existed, counts as its default, and one ``now``
    lacks, since dropped, as a change."""
    defaults = {f.name: f.default for f in dataclasses.fields(SearchSettings)}
    changed = [f"{k} {ran.get(k, defaults.get(k))!r} -> {v!r}" for k, v in now.items()
               if ran.get(k, defaults.get(k)) != v]
    return changed + [f"{k} {v!r} -> (none)" for k, v in ran.items() if k not in now]


class SearchSource(Protocol):
    """What holds a task's search settings: a catalogue ``TaskSpec``, or a ``GymFamily`` (its own task)."""

    @property
    def id(self) -> str: ...
    @property
    def pgpe(self) -> Mapping[str, Any]: ...
    @property
    def search(self) -> Mapping[str, Any]: ...


def search_settings(task: SearchSource, name: SettingsName = "default") -> SearchSettings:
    """The ``"default"`` or ``"paper"`` settings of a catalogue task's latent twin, or of a
    :class:`~latent_envs.envs.gym_family.GymFamily`'s env: its ``pgpe`` entry (``"paper"``) or its
    ``search`` entry (``"default"``)."""
    if name not in SETTINGS:
        raise ValueError(f"unknown settings {name!r}; known: {', '.join(SETTINGS)}")
    if name == "paper":
        return SearchSettings.from_mapping({"algo": "pgpe", **task.pgpe}, f"the paper's search of {task.id}")
    return SearchSettings.from_mapping(task.search, f"the default search of {task.id}")
