import pytest

import latent_envs



@pytest.fixture(scope="session")
def medium_policies():
    """A few random Medium policies per family, by family name."""
    return {f: latent_envs.policy_family(f, "medium").init(seed=7, indices=range(6)) for f in latent_envs.FAMILY_NAMES}
