"""Decoders bundled with latent-envs (``latent_envs.list_pretrained()``), one folder each.

Each folder holds ``decoder.safetensors``, its card ``decoder.json`` and a ``README.md``; all were
made by ``scripts/build_pretrained.py`` with the package's own ``pretrain`` pipeline.
"""
