"""``python -m latent_envs``: the ``latent-envs`` command line."""

import sys

from .cli import main

sys.exit(main())
