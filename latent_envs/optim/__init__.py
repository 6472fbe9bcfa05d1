"""Optimizers for latent (and parameter) behaviour optimization."""

from .pgpe import PAPER_SETTINGS, PGPE

__all__ = ["PAPER_SETTINGS", "PGPE"]
