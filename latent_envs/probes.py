"""Probe states: a fixed set of states per family on which policies' behaviour is compared.

Each family's catalogue entry says how they cover its observation box: Mountain Car a grid
(55 x 55 = 3,025 states), the MuJoCo families 3,000 uniform draws of a fixed seed. The behavioural
distance between two policies is computed from their actions on these states.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from .catalogue import load_family
from .device import Device, resolve_device
from .policies import MLPPolicyFamily


@functools.cache
def probe_states(family: str) -> np.ndarray:
    """``(M, S)`` float32 probe states of ``family``, laid out as its catalogue's ``probes`` say
    (read-only; cached)."""
    spec = load_family(family)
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

