"""Where the tensor work runs: ``"cpu"`` (the default), ``"cuda"``, ``"cuda:N"`` or ``"auto"``.

The ``device`` argument of :func:`latent_envs.evaluate`, :func:`~latent_envs.pretrain` (the
dataset's action signatures and the autoencoder's training), :meth:`~latent_envs.Decoder.decode`,
:func:`~latent_envs.evaluate_latent`, :class:`~latent_envs.LatentVectorEnv` and
:func:`~latent_envs.optim.optimize.optimize`. The physics always runs on the CPU (numpy,
``mujoco.batch.Batch``); on a GPU the engine keeps a chunk's policy weights on the device and
hands observations over once per step, from pinned memory, and actions back. Random draws,
the novelty filter and checkpoints (CPU tensors) stay on the CPU too. On the CPU nothing
changes: results are the same bits as without a device argument. On a GPU, float32 sums round
differently; torch's float32 matmul precision is left as it is (its default keeps TF32 off).
"""

from __future__ import annotations

import torch

Device = str | torch.device


def resolve_device(device: Device = "cpu") -> torch.device:
    """The ``torch.device`` that ``device`` names; ``"auto"`` is CUDA when torch sees a GPU,
    else the CPU. A CUDA device that torch cannot use is a ``ValueError`` saying why."""
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {device!r}") from None
    if resolved.type == "cuda":
        if not torch.cuda.is_available():
            build = f"built with CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
            raise ValueError(f"device {device!r}: torch sees no CUDA GPU (torch {torch.__version__}, {build}); "
                             "use device='cpu' or 'auto'")
        if resolved.index is not None and resolved.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: torch sees {torch.cuda.device_count()} CUDA device(s)")
    elif resolved.type != "cpu":
        raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {device!r}")
    return resolved
