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

from ._version import __version__
from .envs import register_tasks
from .envs.catalogue import FAMILY_NAMES, all_tasks, find_task, load_family
from .envs.registration import register_task
from .latent.decoder import Decoder, list_pretrained, load_decoder
from .latent.latent_env import LatentActionEnv, LatentVectorEnv
from .optim.optimize import OptimizeResult, optimize
from .pretraining.dataset import PolicyDataset, generate_dataset
from .pretraining.latent_space import evaluate_latent
from .pretraining.pretrain import pretrain
from .rollout.engine import Evaluation, evaluate
from .rollout.policies import MLPPolicyFamily, policy_family


def list_tasks(family: str | None = None, latent: bool = False) -> list[str]:
    """Registered task ids (``"latent_envs/<Task>-v0"``, then the user's own of
    :func:`register_task`), of one family or of all; with ``latent``, their latent twins
    (``"latent_envs/Latent<Task>-v0"``)."""
    if family is not None:
        load_family(family)  # a ValueError for an unknown family
    return [t.latent_env_id if latent else t.env_id for t in all_tasks().values() if family in (None, t.family)]


register_tasks()

__all__ = [
    "FAMILY_NAMES", "Decoder", "Evaluation", "LatentActionEnv", "LatentVectorEnv", "MLPPolicyFamily",
    "OptimizeResult", "PolicyDataset", "__version__", "evaluate", "evaluate_latent", "find_task", "generate_dataset",
    "list_pretrained", "list_tasks", "load_decoder", "load_family", "optimize", "policy_family", "pretrain",
    "register_task", "register_tasks",
]
