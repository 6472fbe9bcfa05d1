"""Deterministic MLP policy families, as in the paper's appendix.

A policy is a flat float32 parameter vector. The network standardises its observation with
fixed statistics of the catalogue's state box (the mean and standard deviation of the uniform
distribution on ``[low, high]``: ``(s - (low + high) / 2) / ((high - low) / sqrt(12))``), then
applies ELU hidden layers and a tanh output::

    x = (s - mu) / sigma;   h_1 = elu(W_1 x + b_1);  ...;   a = tanh(W_L h_{L-1} + b_L)

The flat vector holds, layer after layer, ``W_l`` (``out x in``, row-major, PyTorch's
``nn.Linear`` layout) then ``b_l``; :meth:`MLPPolicyFamily.to_module` loads one into an
``nn.Sequential``. Sizes come from the catalogue: Mountain Car gives 17 (Small, ``[4]``),
1,185 (Medium, ``[32, 32]``) and 121,801 (Large, ``[400, 300]``) parameters; Reacher Medium
(``[64, 64]``) 4,738.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np
import torch
from torch.nn import functional as F

from .catalogue import load_family

Layers = list[tuple[torch.Tensor, torch.Tensor]]


class MLPPolicyFamily:
    """All MLP policies of one shape for one environment family.

    Args:
        env_family: ``"mountaincar"``, ``"reacher"``, ``"hopper"`` or ``"halfcheetah"``.
        size: a size name of the catalogue (``"small"``, ``"medium"``, ``"large"``).

    Example::

        >>> family = policy_family("mountaincar", "medium")
        >>> params = family.init(seed=0, indices=range(8))   # (8, 1185) float32
        >>> family.actions(torch.from_numpy(params), torch.zeros(5, 2)).shape
        torch.Size([8, 5, 1])
    """

    def __init__(self, env_family: str, size: str):
        spec = load_family(env_family)
        if size not in spec.policy_sizes:
            raise ValueError(f"unknown policy size {size!r} for {env_family}; known: {', '.join(spec.policy_sizes)}")
        self.env_family = env_family
        self.size = size
        self.hidden = spec.policy_sizes[size]
        self.observation_dim = spec.observation_dim
        self.action_dim = _action_dim(env_family)
        widths = (self.observation_dim, *self.hidden, self.action_dim)
        self.layer_shapes: tuple[tuple[int, int], ...] = tuple(zip(widths[1:], widths[:-1]))  # (out, in)
        self.num_params = sum(o * i + o for o, i in self.layer_shapes)
        low = torch.tensor(spec.observation_low, dtype=torch.float32)
        high = torch.tensor(spec.observation_high, dtype=torch.float32)
        self.obs_mean = (low + high) / 2
        self.obs_std = (high - low) / math.sqrt(12.0)

    def __repr__(self) -> str:
        return f"MLPPolicyFamily({self.env_family!r}, {self.size!r}: {list(self.hidden)}, P={self.num_params})"

    # -- parameters ---------------------------------------------------------------------------
    def init(self, seed: int, indices: int | Sequence[int] | np.ndarray) -> np.ndarray:
        """Random policies ``(len(indices), P)`` float32, every parameter i.i.d. U[-1, 1).

        Policy ``index`` of ``seed`` is always the same vector (its generator is seeded with
        ``(seed, index)``), so a dataset can be stored as seed and indices.
        """
        idx = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        if idx.ndim != 1 or (idx.size and idx.min() < 0) or seed < 0:
            raise ValueError("seed and indices must be non-negative integers")
        out = np.empty((idx.size, self.num_params), dtype=np.float32)
        for row, index in enumerate(idx):
            rng = np.random.default_rng((int(seed), int(index)))
            rng.random(self.num_params, dtype=np.float32, out=out[row])
        out *= 2
        out -= 1
        return out

    def check(self, params: np.ndarray | torch.Tensor, name: str = "policies") -> None:
        """Raise ``ValueError`` unless ``params`` is a finite ``(N, P)`` array of this family."""
        shape = tuple(params.shape)
        if len(shape) != 2 or shape[1] != self.num_params:
            raise ValueError(
                f"{name} must have shape (N, {self.num_params}) for {self!r}, got {shape}"
            )
        array = params.detach().cpu().numpy() if isinstance(params, torch.Tensor) else params
        for start in range(0, shape[0], 4096):
            block = np.asarray(array[start : start + 4096])
            if not np.isfinite(block).all():
                bad = start + int(np.flatnonzero(~np.isfinite(block).all(axis=1))[0])
                raise ValueError(f"{name} contain NaN or inf (first in row {bad})")

    # -- forward ------------------------------------------------------------------------------
    def layers(self, params: torch.Tensor) -> Layers:
        """Split ``(N, P)`` parameters into per-layer ``(W (N, out, in), b (N, out))`` views."""
        n, offset, out = params.shape[0], 0, []
        for o, i in self.layer_shapes:
            w = params[:, offset : offset + o * i].reshape(n, o, i)
            offset += o * i
            b = params[:, offset : offset + o]
            offset += o
            out.append((w, b))
        return out

    def forward(self, layers: Layers, obs: torch.Tensor) -> torch.Tensor:
        """Actions of the policies given as :meth:`layers`; see :meth:`actions` for shapes."""
        x = (obs.to(torch.float32) - self.obs_mean) / self.obs_std
        if x.ndim == 2:
            x = x.expand(layers[0][0].shape[0], *x.shape)
        last = len(layers) - 1
        for k, (w, b) in enumerate(layers):
            # x W^T + b per policy; bmm against the transposed view is batch-size invariant,
            # so a policy gives bit-identical actions alone and inside any batch.
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            x = torch.tanh(x) if k == last else F.elu(x)
        return x

    def actions(self, params: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Batched forward, differentiable in ``params``.

        Args:
            params: ``(N, P)`` policies.
            obs: ``(M, S)`` states shared by all policies, or ``(N, M, S)`` states per policy.

        Returns:
            ``(N, M, A)`` actions in ``[-1, 1]``.
        """
        if obs.shape[-1] != self.observation_dim or obs.ndim not in (2, 3):
            raise ValueError(f"obs must be (M, {self.observation_dim}) or (N, M, {self.observation_dim}), got {tuple(obs.shape)}")
        return self.forward(self.layers(params), obs)

    def to_module(self, params: np.ndarray | torch.Tensor) -> torch.nn.Module:
        """One policy ``(P,)`` as a ``torch.nn.Sequential`` (standardisation included)."""
        flat = torch.as_tensor(np.asarray(params, dtype=np.float32)).reshape(-1)
        if flat.numel() != self.num_params:
            raise ValueError(f"expected {self.num_params} parameters, got {flat.numel()}")
        mods: list[torch.nn.Module] = [_Standardize(self.obs_mean, self.obs_std)]
        for k, (o, i) in enumerate(self.layer_shapes):
            mods += [torch.nn.Linear(i, o), torch.nn.Tanh() if k == len(self.layer_shapes) - 1 else torch.nn.ELU()]
        net = torch.nn.Sequential(*mods)
        linear = [m for m in net if isinstance(m, torch.nn.Linear)]
        torch.nn.utils.vector_to_parameters(flat, [p for m in linear for p in (m.weight, m.bias)])
        return net


class _Standardize(torch.nn.Module):
    def __init__(self, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.register_buffer("mean", mean.clone())
        self.register_buffer("std", std.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def _action_dim(env_family: str) -> int:
    return {"mountaincar": 1, "reacher": 2, "hopper": 3, "halfcheetah": 6}[env_family]


@functools.cache
def policy_family(env_family: str, size: str = "medium") -> MLPPolicyFamily:
    """The (cached) :class:`MLPPolicyFamily` of ``env_family`` and ``size``."""
    return MLPPolicyFamily(env_family, size)
