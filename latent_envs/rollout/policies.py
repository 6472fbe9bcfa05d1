"""Deterministic MLP policy families, as in the paper's appendix.

A policy is a flat float32 parameter vector. The network standardises its observation with
fixed statistics of the catalogue's state box (the mean and standard deviation of the uniform
distribution on ``[low, high]``: ``(s - (low + high) / 2) / ((high - low) / sqrt(12))``), then
applies ELU hidden layers and a tanh output::

    x = (s - mu) / sigma;   h_1 = elu(W_1 x + b_1);  ...;   a = tanh(W_L h_{L-1} + b_L)

The flat vector holds, layer after layer, ``W_l`` (``in x out``, row-major: ``h_l = h_{l-1} W_l
+ b_l``, the layout of a JAX/Flax ``Dense`` kernel, the transpose of ``nn.Linear.weight``) then
``b_l``; :meth:`MLPPolicyFamily.to_module` wraps one in a ``torch.nn.Module``. Sizes come from the
catalogue: Mountain Car gives 17 (Small, ``[4]``), 1,185 (Medium, ``[32, 32]``) and 121,801 (Large,
``[400, 300]``) parameters; Reacher Medium (``[64, 64]``) 4,738.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from .._checks import MAX_SEED, check_integer, check_memory
from .._io import read_rows
from ..envs.family import Family, resolve_family

Layers = list[tuple[torch.Tensor, torch.Tensor]]


class MLPPolicyFamily:
    """All MLP policies of one shape for one environment family.

    Args:
        family: a catalogue family, e.g. ``"mountaincar"`` (see :data:`latent_envs.FAMILY_NAMES`),
            or a :class:`~latent_envs.envs.family.Family` (e.g. any Gymnasium env's ``GymFamily``).
        size: a size name of the family (``"small"``, ``"medium"``, ``"large"``).

    Example::

        >>> family = policy_family("mountaincar", "medium")
        >>> params = family.init(seed=0, indices=range(8))   # (8, 1185) float32
        >>> family.actions(torch.from_numpy(params), torch.zeros(5, 2)).shape
        torch.Size([8, 5, 1])
    """

    def __init__(self, family: str | Family, size: str):
        spec = resolve_family(family)
        if size not in spec.policy_sizes:
            raise ValueError(f"unknown policy size {size!r} for {spec.name}; known: {', '.join(spec.policy_sizes)}")
        self.spec: Family = spec  #: the family's definition
        self.family: str = spec.name  #: its name: a catalogue family, or a Gymnasium id
        self.size = size
        self.hidden = spec.policy_sizes[size]
        self.observation_dim = spec.observation_dim
        self.action_dim = spec.action_dim
        widths = (self.observation_dim, *self.hidden, self.action_dim)
        self.layer_shapes: tuple[tuple[int, int], ...] = tuple(zip(widths[:-1], widths[1:], strict=False))  # (in, out)
        self.num_params = sum(i * o + o for i, o in self.layer_shapes)
        low = torch.tensor(spec.observation_low, dtype=torch.float32)
        high = torch.tensor(spec.observation_high, dtype=torch.float32)
        self.obs_mean = (low + high) / 2
        self.obs_std = (high - low) / math.sqrt(12.0)

    def __repr__(self) -> str:
        return f"MLPPolicyFamily({self.family!r}, {self.size!r}: {list(self.hidden)}, P={self.num_params})"

    # -- parameters ---------------------------------------------------------------------------
    def init(self, seed: int, indices: int | Sequence[int] | np.ndarray) -> np.ndarray:
        """Random policies ``(len(indices), P)`` float32, every parameter i.i.d. U[-1, 1).

        Policy ``index`` of ``seed`` is always the same vector (its generator is seeded with
        ``(seed, index)``), so a dataset can be stored as seed and indices.
        """
        seed = check_integer("seed", seed, 0, MAX_SEED)
        try:
            count = len(indices) if hasattr(indices, "__len__") else 1
        except OverflowError:  # a range of 2**63 or more
            raise ValueError("indices name more policies than any machine holds") from None
        check_memory(f"{count:,} policies of {self.num_params:,} parameters", count * self.num_params * 4)
        idx = np.atleast_1d(np.asarray(indices))
        if idx.size and not (idx.dtype.kind in "iu" or (idx.dtype == object and all(
                isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in idx.ravel()))):
            raise ValueError(f"indices must be integers, got {idx.dtype} values")
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= MAX_SEED)):
            raise ValueError(f"indices must be a 1-D sequence of integers in [0, 2**63), got {np.shape(indices)} "
                             f"from {idx.min()} to {idx.max()}")
        idx = idx.astype(np.int64)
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
            raise ValueError(f"{name} must have shape (N, {self.num_params}) for {self!r}, got {shape}")
        array = params.detach().cpu().numpy() if isinstance(params, torch.Tensor) else params
        rows = max(1, _CHECK_BYTES // (4 * self.num_params))  # a block of a few MiB at a time
        for start in range(0, shape[0], rows):
            block = read_rows(array, slice(start, start + rows))
            if not np.isfinite(block).all():
                bad = start + int(np.flatnonzero(~np.isfinite(block).all(axis=1))[0])
                raise ValueError(f"{name} contain NaN or inf (first in row {bad})")

    # -- forward ------------------------------------------------------------------------------
    def layers(self, params: torch.Tensor) -> Layers:
        """Split ``(N, P)`` parameters into per-layer ``(W (N, in, out), b (N, 1, out))`` views."""
        n, offset, out = params.shape[0], 0, []
        for i, o in self.layer_shapes:
            w = params[:, offset : offset + i * o].reshape(n, i, o)
            offset += i * o
            out.append((w, params[:, offset : offset + o].unsqueeze(1)))
            offset += o
        return out

    def standardize(self, obs: torch.Tensor) -> torch.Tensor:
        """The network's input: ``(s - mu) / sigma`` in float32."""
        return (obs.to(torch.float32) - self.obs_mean.to(obs.device)) / self.obs_std.to(obs.device)

    def forward(self, layers: Layers, obs: torch.Tensor) -> torch.Tensor:
        """Actions of the policies given as :meth:`layers`, without autograd (the engine's
        forward); see :meth:`actions` for shapes and gradients.

        Every operation acts on each policy alone, so a policy's actions are bit-identical
        whatever batch it is evaluated in (tested for Small and Medium policies).
        """
        if torch.is_grad_enabled() and layers[0][0].requires_grad:
            raise ValueError(
                "forward() computes in place, without gradients: use actions(params, obs) to differentiate"
            )
        return _propagate(layers, self.standardize(obs))

    def actions(self, params: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Batched forward, differentiable in ``params``.

        Args:
            params: ``(N, P)`` policies.
            obs: ``(M, S)`` states shared by all policies, or ``(N, M, S)`` states per policy.

        Returns:
            ``(N, M, A)`` actions in ``[-1, 1]``.
        """
        if obs.shape[-1] != self.observation_dim or obs.ndim not in (2, 3):
            raise ValueError(
                f"obs must be (M, {self.observation_dim}) or (N, M, {self.observation_dim}), got {tuple(obs.shape)}"
            )
        x = self.standardize(obs)
        if torch.is_grad_enabled() and (params.requires_grad or x.requires_grad):
            return _MLPActions.apply(self, params, x)
        return _propagate(self.layers(params), x)

    def linear_layers(self, params: np.ndarray) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """One policy ``(P,)`` as the ``(weight (out, in), bias (out,))`` of ``torch.nn.Linear``
        layers on the raw observation: the standardisation folded into the first layer
        (``W_1 / sigma``, ``b_1 - (mu / sigma) W_1``), as another library's MLP of the same widths,
        ELU and a tanh output (SB3's SAC actor) holds it. :meth:`from_linear_layers` reverses it."""
        layers = self.layers(torch.as_tensor(np.asarray(params, dtype=np.float32)).reshape(1, -1))
        out = [(w[0].T.contiguous(), b[0, 0].clone()) for w, b in layers]
        w, b = layers[0][0][0], layers[0][1][0, 0]
        out[0] = ((w / self.obs_std[:, None]).T.contiguous(), b - (self.obs_mean / self.obs_std) @ w)
        return out

    def from_linear_layers(self, layers: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> np.ndarray:
        """The ``(P,)`` float32 policy of :meth:`linear_layers`' form (``torch.nn.Linear`` weights
        and biases, the first on the raw observation)."""
        shapes = [(tuple(w.shape), tuple(b.shape)) for w, b in layers]
        if shapes != [((o, i), (o,)) for i, o in self.layer_shapes]:
            raise ValueError(f"layers of shapes {shapes} are not a policy of {self!r}")
        flat = [(w.detach().cpu().double().T, b.detach().cpu().double()) for w, b in layers]
        w, b = flat[0]
        flat[0] = (w * self.obs_std.double()[:, None], b + self.obs_mean.double() @ w)
        return torch.cat([t.reshape(-1) for pair in flat for t in pair]).float().numpy()

    def to_module(self, params: np.ndarray | torch.Tensor) -> PolicyModule:
        """One policy ``(P,)`` as a ``torch.nn.Module`` that runs this family's forward."""
        return PolicyModule(self, params)


class PolicyModule(torch.nn.Module):
    """A single policy as a module: ``(S,)`` or ``(M, S)`` observations to ``(A,)`` or ``(M, A)``.

    It calls :meth:`MLPPolicyFamily.actions`, so its action at one observation equals the
    engine's bit for bit (the engine acts at one state per policy; ``(M, S)`` observations of a
    low-dimensional family go through another product, which rounds differently).
    """

    def __init__(self, family: MLPPolicyFamily, params: np.ndarray | torch.Tensor):
        super().__init__()
        flat = torch.as_tensor(np.asarray(params, dtype=np.float32)).reshape(1, -1)
        family.check(flat, "params")
        self.family = family
        self.params = torch.nn.Parameter(flat.clone())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        obs = torch.as_tensor(obs)
        single = obs.ndim == 1
        states = obs.reshape(1, -1, obs.shape[-1])
        out = self.family.actions(self.params, states)[0]
        return out[0] if single else out

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action at observation ``obs`` (numpy in, numpy out, no gradient)."""
        with torch.no_grad():
            return self(torch.as_tensor(obs)).numpy()


def play_episode(env: gym.Env, act: Callable[[np.ndarray], np.ndarray], obs: np.ndarray,
                 on_step: Callable[[np.ndarray, float, dict[str, Any]], object] | None = None,
                 max_steps: int | None = None) -> tuple[float, int]:
    """Step ``env``, just reset to observation ``obs``, with ``act(obs)`` until its episode ends
    (terminated or truncated), or for ``max_steps`` steps: ``(return, length)``.
    ``on_step(obs, reward, info)`` sees each step.

    The one single-env loop of the package: latent envs that score by playing, videos, plots and
    profiling go through it; the batched engine equals it episode for episode.
    """
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        total += float(reward)
        steps += 1
        if on_step is not None:
            on_step(obs, reward, info)
        done = terminated or truncated or steps == max_steps
    return total, steps


def _propagate(layers: Layers, x: torch.Tensor, saved: list[torch.Tensor] | None = None) -> torch.Tensor:
    """``tanh`` of the last layer of the MLP ``layers`` at standardised states ``x``; with
    ``saved``, append each hidden layer's ELU derivative and output (for the backward)."""
    (w, b), *rest = layers
    if x.ndim == 3 and x.shape[1] == 1 and x.shape[2] <= 4:
        # One low-dimensional state per policy (a Mountain Car rollout): S broadcast
        # multiply-adds beat a bmm of tiny matrices.
        z, ones = b, [1] * x.shape[2]  # split_with_sizes: all S views in one call
        for x_s, w_s in zip(x.split_with_sizes(ones, 2), w.split_with_sizes(ones, 1), strict=True):
            z = torch.addcmul(z, x_s, w_s)
    else:
        z = torch.baddbmm(b, x.expand(w.shape[0], *x.shape[-2:]), w)
    for w, b in rest:
        h, slope = _elu_(z, slope=saved is not None)
        if saved is not None:
            saved += (slope, h)
        z = torch.baddbmm(b, h, w)
    return z.tanh_()


def _elu_(z: torch.Tensor, slope: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
    """ELU in place, ``z <- max(z, exp(min(z, 0)) - 1)``; with ``slope``, also return its
    derivative ``exp(min(z, 0))``. Four vectorized passes (``F.elu``'s ``expm1`` is not
    vectorized on CPU), within 6e-8 of ``F.elu``."""
    e = z.clamp(max=0).exp_()
    torch.maximum(z, e - 1 if slope else e.sub_(1), out=z)
    return z, (e if slope else None)


class _MLPActions(torch.autograd.Function):
    """:meth:`MLPPolicyFamily.actions` with a hand-written backward: a Mountain Car Medium
    autoencoder step is about 1.2x faster than through autograd's graph of the same
    operations. For ``z_l = h_{l-1} W_l + b_l``, ``h_l = elu(z_l)``, ``a = tanh(z_L)``, ``h_0 = x``
    and ``d`` the gradient of the loss::

        dz_L = da (1 - a^2);   dW_l = h_{l-1}^T dz_l;   db_l = sum over states of dz_l;
        dz_{l-1} = (dz_l W_l^T) elu'(z_{l-1});   dx = dz_1 W_1^T
    """

    @staticmethod
    def forward(ctx, family: MLPPolicyFamily, params: torch.Tensor, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        saved: list[torch.Tensor] = []
        actions = _propagate(family.layers(params), x, saved)
        ctx.family = family
        ctx.save_for_backward(params, x, actions, *saved)
        return actions

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_actions: torch.Tensor):  # type: ignore[override]
        params, x, actions, *saved = ctx.saved_tensors
        layers, grad = ctx.family.layers(params), torch.empty_like(params)
        inputs, slopes = [x, *saved[1::2]], saved[0::2]
        dz = torch.addcmul(grad_actions, grad_actions, actions.square(), value=-1)
        for i, ((w, _), (dw, db)) in reversed(list(enumerate(zip(layers, ctx.family.layers(grad), strict=True)))):
            dw.copy_(torch.matmul(inputs[i].mT, dz))
            db.copy_(dz.sum(-2, keepdim=True))
            if i:
                dz = torch.matmul(dz, w.mT).mul_(slopes[i - 1])
        dx = torch.matmul(dz, layers[0][0].mT).sum_to_size(x.shape) if ctx.needs_input_grad[2] else None
        return None, grad, dx


def policy_family(family: str | Family, size: str = "medium") -> MLPPolicyFamily:
    """The (cached) :class:`MLPPolicyFamily` of ``family`` (a catalogue name or a
    :class:`~latent_envs.envs.family.Family`) and ``size``."""
    return _policy_family(resolve_family(family), size)


_CHECK_BYTES = 16 * 2**20


@functools.cache
def _policy_family(family: Family, size: str) -> MLPPolicyFamily:
    return MLPPolicyFamily(family, size)
