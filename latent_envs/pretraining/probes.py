"""Probe states: a fixed set of states per family on which policies' behaviour is compared.

Each catalogue family's entry says how they cover its observation box (:func:`probe_states`):
Mountain Car a grid (55 x 55 = 3,025 states), the MuJoCo families 3,000 uniform draws of a fixed
seed. An env outside the catalogue is measured instead (:func:`profile_env`): its probes are
:data:`PROBES` states drawn from those its first :data:`PROBE_POLICIES` random policies visit,
and its standardisation box where the observation box is unbounded comes from
:data:`PROFILE_EPISODES` episodes of random actions. The behavioural distance between two
policies is computed from their actions on these states.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from .._checks import MAX_SEED, check_integer
from ..device import Device, resolve_device
from ..envs.catalogue import NAMESPACE
from ..envs.family import Family, resolve_family
from ..envs.gym_family import GymFamily, adapt, import_env_module, registered_id, split_env_id
from ..rollout.engine import evaluate
from ..rollout.policies import MLPPolicyFamily, play_episode, policy_family

PROFILE_EPISODES = 20  #: episodes of uniformly random actions that measure unbounded observation dimensions
PROBE_POLICIES = 200  #: random MLP policies (one episode each) whose visited states the probes are drawn from
PROBES = 3000  #: probe states, at most (all visited states if fewer)
_MIN_STD = 1e-3


def probe_states(family: str | Family) -> np.ndarray:
    """``(M, S)`` float32 probe states of a catalogue ``family``, laid out as its catalogue's
    ``probes`` say (read-only; cached); a ValueError for an env outside the catalogue, whose
    probe states :func:`profile_env` measures (a run folder's ``probes.npy``)."""
    return resolve_family(family).probe_states()


def action_signatures(
    family: MLPPolicyFamily, params: np.ndarray, states: np.ndarray, batch: int = 16, device: Device = "cpu"
) -> np.ndarray:
    """``(N, M * A)`` float32: each policy's actions on ``states``, flattened.

    Policies go through in small batches, so that activations stay in cache; ``device`` is
    where their forward runs (see :mod:`latent_envs.device`).
    """
    device = resolve_device(device)
    probe = torch.from_numpy(np.array(states, dtype=np.float32)).to(device)
    out = np.empty((len(params), len(states) * family.action_dim), dtype=np.float32)
    with torch.inference_mode():
        for start in range(0, len(params), batch):
            chunk = torch.from_numpy(np.ascontiguousarray(params[start : start + batch], dtype=np.float32)).to(device)
            out[start : start + len(chunk)] = family.actions(chunk, probe).reshape(len(chunk), -1).cpu().numpy()
    return out


def profile_env(env_id: str, size: str = "medium", seed: int = 0, progress: bool | None = None,
                ) -> tuple[GymFamily, np.ndarray]:
    """``(family, probe states (M, S) float32)`` of Gymnasium id ``env_id``, measured with ``seed``
    (see the module docstring); the probes come from policies ``0..PROBE_POLICIES-1`` of ``seed``
    of ``size``, i.e. a dataset's first policies."""
    check_integer("seed", seed, 0, MAX_SEED)
    module, _ = split_env_id(env_id)
    plain = import_env_module(env_id)
    if plain.startswith(f"{NAMESPACE}/"):
        raise ValueError(f"{plain} is a latent-envs task: pretrain its family (--family) rather than the env")
    try:
        env = gym.make(registered_id(plain, module))
    except gym.error.Error as error:
        raise ValueError(f"{env_id!r} is neither a latent-envs family nor a Gymnasium id that gym.make knows "
                         f"({error})") from None
    try:
        limit = env.spec.max_episode_steps if env.spec is not None else None
        if not limit:
            raise ValueError(f"{env_id}: the env has no time limit; register it with max_episode_steps")
        action = env.action_space
        env = adapt(env)
        box = env.observation_space
        visited = _random_action_states(env, seed)
    finally:
        env.close()
    bounded = np.isfinite(box.low) & np.isfinite(box.high)
    mean, std = visited.mean(axis=0), np.maximum(visited.std(axis=0), _MIN_STD)
    low = np.where(bounded, box.low, mean - np.sqrt(3.0) * std)
    high = np.where(bounded, box.high, mean + np.sqrt(3.0) * std)
    family = GymFamily(plain, low, high, action.low, action.high, int(limit), module=module)
    policies = policy_family(family, size)
    visits: list[np.ndarray] = []
    evaluate(family.env_id, policies.init(seed, range(PROBE_POLICIES)), policy=policies, seed=seed,
             on_observe=visits.append, progress=progress)
    states = np.concatenate(visits)
    if len(states) > PROBES:
        states = states[np.sort(np.random.default_rng(seed).choice(len(states), PROBES, replace=False))]
    states = states.astype(np.float32)
    states.setflags(write=False)
    return family, states


def _random_action_states(env: gym.Env, seed: int) -> np.ndarray:
    """The observations of :data:`PROFILE_EPISODES` episodes of uniformly random actions."""
    env.action_space.seed(seed)
    states: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        states.append(obs)
        return env.action_space.sample()

    for episode in range(PROFILE_EPISODES):
        play_episode(env, act, env.reset(seed=seed + episode)[0])
    return np.asarray(states, dtype=np.float64)
