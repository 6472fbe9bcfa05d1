"""latent-envs: Gymnasium tasks and a batched engine for latent behaviour optimization.

Importing the package registers every behavioural task with Gymnasium::

    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/HopperJump-v0")
    latent_envs.list_tasks()          # all registered ids
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .catalogue import FAMILY_NAMES, find_task, load_family
from .engine import Evaluation, evaluate
from .envs import register_tasks
from .policies import MLPPolicyFamily, policy_family

try:
    __version__ = version("latent-envs")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"


def list_tasks(family: str | None = None) -> list[str]:
    """Registered task ids (``"latent_envs/<Task>-v0"``), of one family or of all."""
    families = FAMILY_NAMES if family is None else (family,)
    return [t.env_id for f in families for t in load_family(f).tasks.values()]


register_tasks()

__all__ = [
    "FAMILY_NAMES", "Evaluation", "MLPPolicyFamily", "evaluate", "find_task", "list_tasks",
    "load_family", "policy_family", "__version__",
]
