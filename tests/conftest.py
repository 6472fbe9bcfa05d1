import tempfile

import pytest
import torch

import latent_envs


@pytest.fixture
def no_temp_leftovers(tmp_path, monkeypatch):
    """The temporary directory, redirected to an empty folder that the test must leave empty (SB3's
    default logger makes an ``SB3-<date>`` folder there on every ``learn``; Gymnasium-Robotics 1.4
    writes each maze's MJCF file there and never removes it); torch's compile cache, which is meant
    to stay, is let be."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    yield
    left = sorted(p.name for p in folder.iterdir() if not p.name.startswith("torchinductor_"))
    assert not left, f"left in the temporary directory: {left}"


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


@pytest.fixture(scope="session")
def replay():
    """Gymnasium's own loop: ``replay(env, policy, params, seed)`` plays one episode of policy
    ``params`` (its module called per step) on ``env`` from ``reset(seed=seed)``: (return, length)."""

    def play(env, policy, params, seed):
        obs, _ = env.reset(seed=seed)
        net, total, steps, done = policy.to_module(params), 0.0, 0, False
        while not done:
            with torch.no_grad():
                obs, reward, terminated, truncated, _ = env.step(net(torch.as_tensor(obs)).numpy())
            total, steps, done = total + reward, steps + 1, terminated or truncated
        return total, steps

    return play
