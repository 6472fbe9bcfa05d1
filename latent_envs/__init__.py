"""latent-envs: Gymnasium tasks, a batched engine and pre-training for latent behaviour optimization.

Importing the package registers every behavioural task with Gymnasium::

    import gymnasium as gym
    import latent_envs

    env = gym.make("latent_envs/HopperJump-v0")
    latent_envs.list_tasks()          # all registered ids

and its latent twin, whose action is a latent code of a bundled decoder::

    env = gym.make("latent_envs/LatentHopperJump-v0")           # one code per step
    envs = gym.make_vec("latent_envs/LatentHopperJump-v0", 64)  # 64 codes per batched rollout
    env = gym.make("latent_envs/LatentHopperJump-v0", render_mode="rgb_array_list")  # each step's frames
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("latent-envs")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

from .catalogue import FAMILY_NAMES, find_task, load_family  # noqa: E402
from .dataset import PolicyDataset, generate_dataset  # noqa: E402
from .decoder import Decoder, list_pretrained, load_decoder  # noqa: E402
from .engine import Evaluation, evaluate  # noqa: E402
from .envs import register_tasks  # noqa: E402
from .latent_env import LatentActionEnv, LatentVectorEnv  # noqa: E402
from .latent_space import evaluate_latent  # noqa: E402
from .policies import MLPPolicyFamily, policy_family  # noqa: E402
from .pretrain import pretrain  # noqa: E402


def list_tasks(family: str | None = None, latent: bool = False) -> list[str]:
    """Registered task ids (``"latent_envs/<Task>-v0"``), of one family or of all; with
    ``latent``, their latent twins (``"latent_envs/Latent<Task>-v0"``)."""
    families = FAMILY_NAMES if family is None else (family,)
    return [t.latent_env_id if latent else t.env_id for f in families for t in load_family(f).tasks.values()]


register_tasks()

__all__ = [
    "FAMILY_NAMES", "Decoder", "Evaluation", "LatentActionEnv", "LatentVectorEnv", "MLPPolicyFamily",
    "PolicyDataset", "evaluate", "evaluate_latent", "find_task", "generate_dataset",
    "list_pretrained", "list_tasks", "load_decoder", "load_family", "policy_family", "pretrain",
    "register_tasks", "__version__",
]
