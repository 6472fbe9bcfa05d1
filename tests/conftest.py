import pytest

import latent_envs


@pytest.fixture(scope="session")
def medium_policies():
    """A few random Medium policies per family, by family name."""
    return {f: latent_envs.policy_family(f, "medium").init(seed=7, indices=range(6)) for f in latent_envs.FAMILY_NAMES}


@pytest.fixture(scope="session")
def random_decoder():
    """``random_decoder(family, size, k)``: an untrained decoder (a random network), for API tests."""
    import torch

    from latent_envs.latent.decoder import Decoder, decoder_network

    def make(family: str, size: str = "medium", k: int = 2) -> Decoder:
        torch.manual_seed(0)
        fam = latent_envs.policy_family(family, size)
        quantiles = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0], dtype=torch.float64)[:, None].repeat(1, k)
        p = fam.num_params
        return Decoder(decoder_network(k, p), torch.zeros(p), torch.ones(p) * 0.5, quantiles,
                       {"family": family, "size": size})

    return make
