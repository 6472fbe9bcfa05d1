"""The installed package's version."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("latent-envs")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"
