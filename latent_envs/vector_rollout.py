"""Episodes of any Gymnasium env through Gymnasium's vector envs, one policy forward per step.

:func:`rollout` runs many policies of a :class:`~latent_envs.gym_family.GymFamily` for full
episodes: ``num_envs`` sub-envs of ``gym.make_vec`` (``"sync"``, or ``"async"`` worker processes
for the env steps) with autoreset disabled, so that each sub-env starts the next queued episode
from its own seed as soon as its episode ends, and one batched forward of every sub-env's policy
(:meth:`MLPPolicyFamily.forward`) per step. Episode ``e`` equals::

    env = family.make_env()
    obs, _ = env.reset(seed=seeds[e])
    net = policy.to_module(params[rows[e]])
    while True:
        obs, r, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).detach().numpy())
        if terminated or truncated:
            break

step for step (tested). :func:`latent_envs.evaluate` takes this path for an env outside the catalogue.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from tqdm.auto import tqdm

from ._io import read_rows
from .gym_family import GymFamily, adapt
from .policies import MLPPolicyFamily

#: sub-envs of a rollout by default ("sync"); "async" starts one worker process per sub-env
NUM_ENVS = {"sync": 64, "async": 2}
VECTORIZATIONS = tuple(NUM_ENVS)


def rollout(
    family: GymFamily,
    policy: MLPPolicyFamily,
    params: np.ndarray,
    seeds: np.ndarray,
    rows: np.ndarray | None = None,
    *,
    num_envs: int | None = None,
    vectorization: str = "sync",
    device: torch.device | str = "cpu",
    on_observe: Callable[[np.ndarray], object] | None = None,
    progress: bool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(returns, lengths)``, each ``(E,)``: episode ``e`` of policy ``params[rows[e]]`` (default
    ``rows[e] = e``) reset with ``seeds[e]``; see the module docstring.

    Args:
        num_envs: sub-envs stepped together (default :data:`NUM_ENVS` of the vectorization).
        vectorization: ``"sync"`` (one process) or ``"async"`` (one worker process per sub-env).
        device: where the policy forward runs.
        on_observe: called with the ``(n, S)`` observations of the running episodes before each step.
    """
    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {', '.join(VECTORIZATIONS)}, got {vectorization!r}")
    seeds = np.asarray(seeds, dtype=np.int64)
    rows = np.arange(len(seeds)) if rows is None else np.asarray(rows, dtype=np.int64)
    total = len(seeds)
    width = max(1, min(num_envs or NUM_ENVS[vectorization], total))
    returns, lengths = np.zeros(total), np.zeros(total, dtype=np.int64)
    envs = gym.make_vec(family.gym_id(), num_envs=width, vectorization_mode=vectorization, wrappers=[adapt],
                        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED, "copy": False})
    episode = np.arange(width)  # the episode each sub-env runs; -1 once the queue is empty
    queued = width
    weights = torch.from_numpy(read_rows(params, rows[:width])).to(device)
    layers = policy.layers(weights)
    ret, steps = np.zeros(width), np.zeros(width, dtype=np.int64)
    bar = tqdm(total=total, unit="episode", desc=f"evaluate {family.env_id}", leave=False,
               disable=(not progress) if progress is not None else None)
    try:
        obs, _ = envs.reset(seed=[int(s) for s in seeds[:width]])
        with torch.inference_mode():
            while (episode >= 0).any():
                live = episode >= 0
                if on_observe is not None:
                    on_observe(np.array(obs[live]))
                x = torch.from_numpy(np.asarray(obs, dtype=np.float32)).to(device).unsqueeze(1)
                actions = policy.forward(layers, x)[:, 0].cpu().numpy()
                bad = live & ~(np.isfinite(actions).all(axis=1) & np.isfinite(obs).all(axis=1))
                if bad.any():
                    raise ValueError(f"policy rows {np.unique(rows[episode[bad]]).tolist()} produce non-finite "
                                     f"observations or actions at step {int(steps[bad].max()) + 1}")
                obs, reward, terminated, truncated, _ = envs.step(actions)
                ret[live] += reward[live]
                steps[live] += 1
                ended = terminated | truncated
                if not ended.any():
                    continue
                finished = np.flatnonzero(ended & live)
                returns[episode[finished]], lengths[episode[finished]] = ret[finished], steps[finished]
                bar.update(len(finished))
                fresh = np.flatnonzero(ended)
                nxt = np.full(len(fresh), -1)
                take = min(len(fresh), total - queued)
                nxt[:take] = np.arange(queued, queued + take)
                queued += take
                episode[fresh] = nxt  # the next queued episode, or -1: an idle restart whose steps are ignored
                started = fresh[nxt >= 0]
                if started.size:
                    weights[torch.from_numpy(started).to(device)] = torch.from_numpy(
                        read_rows(params, rows[episode[started]])).to(device)
                ret[fresh], steps[fresh] = 0.0, 0
                reset_seeds: list[int | None] = [None] * width
                for slot in started:
                    reset_seeds[slot] = int(seeds[episode[slot]])
                mask = np.zeros(width, dtype=bool)
                mask[fresh] = True
                obs, _ = envs.reset(seed=reset_seeds, options={"reset_mask": mask})
    finally:
        bar.close()
        envs.close()
    return returns, lengths
