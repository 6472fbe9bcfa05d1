import numpy as np
import pytest
import torch

import latent_envs
from latent_envs.rollout.policies import _elu_, _MLPActions


@pytest.mark.parametrize(
    "family,size,count",
    [("mountaincar", "small", 17), ("mountaincar", "medium", 1185), ("mountaincar", "large", 121_801),
     ("reacher", "medium", 4738)],
)
def test_parameter_counts_match_the_paper(family, size, count):
    assert latent_envs.policy_family(family, size).num_params == count


def test_init_is_a_function_of_seed_and_index():
    fam = latent_envs.policy_family("mountaincar", "medium")
    full = fam.init(seed=3, indices=range(10))
    assert full.dtype == np.float32 and full.shape == (10, 1185)
    np.testing.assert_array_equal(fam.init(seed=3, indices=[7, 2]), full[[7, 2]])
    assert not np.array_equal(fam.init(seed=4, indices=[7]), full[[7]])
    assert full.min() >= -1 and full.max() < 1
    # i.i.d. U[-1, 1): mean ~ 0, variance ~ 1/3 over 11,850 draws
    assert abs(full.mean()) < 0.03 and abs(full.var() - 1 / 3) < 0.02


def test_actions_shapes_range_and_shared_states():
    fam = latent_envs.policy_family("hopper", "medium")
    params = torch.from_numpy(fam.init(0, range(5)))
    states = torch.randn(7, 11)
    shared = fam.actions(params, states)
    assert shared.shape == (5, 7, 3)
    assert shared.abs().max() <= 1
    per_policy = fam.actions(params, states.expand(5, 7, 11))
    torch.testing.assert_close(shared, per_policy)
    with pytest.raises(ValueError, match="obs must be"):
        fam.actions(params, torch.randn(7, 10))


def test_forward_matches_a_plain_mlp():
    fam = latent_envs.policy_family("reacher", "medium")
    theta = fam.init(1, [0])[0].astype(np.float64)
    s = np.random.default_rng(0).uniform(-1, 1, (4, 6))
    x = (s - fam.obs_mean.double().numpy()) / fam.obs_std.double().numpy()
    offset = 0
    for k, (i, o) in enumerate(fam.layer_shapes):
        w = theta[offset : offset + i * o].reshape(i, o)
        offset += i * o
        b = theta[offset : offset + o]
        offset += o
        x = x @ w + b
        x = np.tanh(x) if k == len(fam.layer_shapes) - 1 else np.where(x > 0, x, np.expm1(x))
    got = fam.actions(torch.from_numpy(theta.astype(np.float32))[None], torch.from_numpy(s))[0]
    np.testing.assert_allclose(got.numpy(), x, atol=2e-5)


def test_standardisation_is_the_uniform_box_moments():
    fam = latent_envs.policy_family("mountaincar", "small")
    np.testing.assert_allclose(fam.obs_mean.numpy(), [-0.3, 0.0], atol=1e-7)
    np.testing.assert_allclose(fam.obs_std.numpy(), [1.8 / 12**0.5, 0.14 / 12**0.5], rtol=1e-6)


def test_actions_are_differentiable_in_params():
    fam = latent_envs.policy_family("mountaincar", "medium")
    params = torch.from_numpy(fam.init(0, range(3))).requires_grad_()
    fam.actions(params, torch.randn(20, 2)).square().sum().backward()
    assert params.grad is not None and params.grad.abs().sum() > 0


@pytest.mark.parametrize("family", latent_envs.FAMILY_NAMES)
def test_medium_policy_actions_do_not_depend_on_the_batch(family):
    fam = latent_envs.policy_family(family, "medium")
    params = torch.from_numpy(fam.init(0, range(40)))
    obs = torch.randn(40, 1, fam.observation_dim)
    batch = fam.actions(params, obs)
    for k in (1, 3, 16):
        parts = torch.cat([fam.actions(params[i : i + k], obs[i : i + k]) for i in range(0, 40, k)])
        assert torch.equal(parts, batch)
    module = fam.to_module(params[5].numpy())
    assert torch.equal(module(obs[5, 0]), batch[5, 0])


@pytest.mark.parametrize("family", ["mountaincar", "pusher"])
def test_linear_layers_fold_the_standardisation_and_read_back(family):
    fam = latent_envs.policy_family(family, "medium")
    params = fam.init(3, [0])[0]
    layers = fam.linear_layers(params)
    assert [tuple(w.shape) for w, _ in layers] == [(o, i) for i, o in fam.layer_shapes]
    obs = torch.from_numpy(np.random.default_rng(0).uniform(fam.spec.observation_low, fam.spec.observation_high,
                                                            (64, fam.observation_dim)).astype(np.float32))
    h = obs
    for k, (w, b) in enumerate(layers):  # torch.nn.Linear on the raw observation, ELU, tanh
        h = h @ w.T + b
        h = torch.tanh(h) if k == len(layers) - 1 else torch.nn.functional.elu(h)
    torch.testing.assert_close(h, fam.actions(torch.from_numpy(params)[None], obs)[0], rtol=0, atol=1e-5)
    np.testing.assert_allclose(fam.from_linear_layers(layers), params, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="are not a policy of"):
        fam.from_linear_layers(layers[:-1])


def test_elu_is_within_6e8_of_torch_and_its_slope_is_the_derivative():
    x = torch.linspace(-20, 20, 100_001)
    y, slope = _elu_(x.clone(), slope=True)
    assert (y - torch.nn.functional.elu(x)).abs().max() <= 6e-8
    assert torch.equal(_elu_(x.clone())[0], y)
    ref = x.double().requires_grad_()
    torch.nn.functional.elu(ref).sum().backward()
    torch.testing.assert_close(slope.double(), ref.grad, rtol=1e-6, atol=0)


@pytest.mark.parametrize("family,size,shared", [("mountaincar", "small", False), ("mountaincar", "small", True),
                                                ("hopper", "medium", True)])
def test_hand_written_backward_passes_gradcheck(family, size, shared):
    fam = latent_envs.policy_family(family, size)
    params = torch.from_numpy(fam.init(0, range(2))).double().requires_grad_()
    x = torch.randn(3, fam.observation_dim) if shared else torch.randn(2, 1, fam.observation_dim)
    x = x.double().requires_grad_()
    assert torch.autograd.gradcheck(lambda p, s: _MLPActions.apply(fam, p, s), (params, x))


def test_forward_refuses_parameters_that_need_gradients():
    fam = latent_envs.policy_family("mountaincar", "medium")
    params = torch.from_numpy(fam.init(0, range(2))).requires_grad_()
    with pytest.raises(ValueError, match="use actions"):
        fam.forward(fam.layers(params), torch.zeros(2, 1, 2))
    with torch.no_grad():
        assert torch.equal(
            fam.forward(fam.layers(params), torch.zeros(2, 1, 2)), fam.actions(params, torch.zeros(2, 1, 2))
        )


def test_actions_with_gradients_are_the_actions_without():
    fam = latent_envs.policy_family("reacher", "medium")
    params = torch.from_numpy(fam.init(0, range(4)))
    for obs in (torch.randn(50, 6), torch.randn(4, 1, 6)):
        assert torch.equal(fam.actions(params.clone().requires_grad_(), obs).detach(), fam.actions(params, obs))


def test_check_rejects_bad_parameters():
    fam = latent_envs.policy_family("mountaincar", "small")
    good = fam.init(0, range(3))
    fam.check(good)
    with pytest.raises(ValueError, match=r"shape \(N, 17\)"):
        fam.check(good[:, :-1])
    bad = good.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match="NaN or inf .*row 2"):
        fam.check(bad)
    with pytest.raises(ValueError, match="unknown policy size 'huge'"):
        latent_envs.policy_family("mountaincar", "huge")
