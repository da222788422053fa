from __future__ import annotations

import doctest
import importlib
import math
import pkgutil

import pytest
import torch
from torch import nn

import edail_trl

from edail_trl.diffusion import (
    cosine_alpha_bar, denoising_loss, linear_alpha_bar, q_sample, sample_timesteps,
)
from edail_trl.nets import MLP, ConditionalDenoiser, UnconditionalDenoiser, sinusoidal_embedding

torch.set_num_threads(1)

# every module of the library, so that a new module's examples are run too; the core ones must have examples
ALL_MODULES = sorted(m.name for m in pkgutil.walk_packages(edail_trl.__path__, "edail_trl."))
CORE_MODULES = ["nets", "diffusion", "discriminators", "rewards", "transforms", "objectives", "normalization",
                "bc", "ppo", "policies", "data"]


@pytest.mark.parametrize("name", ALL_MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
    assert result.attempted > 0 or name.removeprefix("edail_trl.") not in CORE_MODULES


# ---- nets -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("depth", [1, 3])
def test_conditional_denoiser_builds_only_computed_layers(depth):
    net = ConditionalDenoiser(5, hidden=16, depth=depth, label_dim=10, num_timesteps=1000)
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    embeddings = [m for m in net.modules() if isinstance(m, nn.Embedding)]
    assert len(linears) == depth + 1  # Table I counts depth + 2 ("5" -> depth 3, "3" -> depth 1)
    assert len(embeddings) == depth and all(e.num_embeddings == 1000 for e in embeddings)
    assert linears[0].in_features == 5 + 10
    out = net(torch.randn(7, 5), torch.randint(0, 1000, (7,)), 1.0)
    assert out.shape == (7, 5)
    # every built parameter is used by the forward pass
    out.sum().backward()
    assert all(p.grad is not None for p in net.parameters())


def test_conditional_denoiser_forward_by_hand():
    net = ConditionalDenoiser(1, hidden=1, depth=1, label_dim=2, num_timesteps=3)
    with torch.no_grad():
        net.hidden_layers[0].weight.copy_(torch.tensor([[1.0, 2.0, 2.0]]))  # x + 2 * (c1 + c2)
        net.hidden_layers[0].bias.fill_(-1.0)
        net.time_embeddings[0].weight.copy_(torch.tensor([[0.0], [10.0], [-100.0]]))
        net.output_layer.weight.fill_(1.0)
        net.output_layer.bias.fill_(0.5)
    x, t = torch.tensor([[1.0], [1.0], [1.0]]), torch.tensor([0, 1, 2])
    # label 1: relu(1 + 4 - 1 + emb) + 0.5; the embedding is added before the ReLU
    assert torch.allclose(net(x, t, 1.0), torch.tensor([[4.5], [14.5], [0.5]]))
    assert torch.allclose(net(x, t, torch.tensor([0.0, 0.0, 1.0])), torch.tensor([[0.5], [10.5], [0.5]]))
    assert torch.allclose(net(x, t, torch.tensor([[0.0], [0.0], [1.0]])), net(x, t, torch.tensor([0.0, 0.0, 1.0])))


def test_conditional_denoiser_batch_dims_and_bad_depth():
    net = ConditionalDenoiser(4, hidden=8, depth=2)
    assert net(torch.randn(2, 3, 4), torch.zeros(2, 3, dtype=torch.long), 0.0).shape == (2, 3, 4)
    with pytest.raises(ValueError, match="depth must be >= 1"):
        ConditionalDenoiser(4, depth=0)


def test_unconditional_denoiser_layout():
    net = UnconditionalDenoiser(5, hidden=32, depth=3)
    time_linears = [m for m in net.time_mlp if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in time_linears] == [(16, 32), (32, 16)]
    assert isinstance(net.time_mlp[1], nn.Mish)
    body = [m for m in net.body if isinstance(m, nn.Linear)]
    assert len(body) == 3 and body[0].in_features == 5 + 16
    assert net(torch.randn(4, 5), torch.randint(0, 10, (4,))).shape == (4, 5)


def test_sinusoidal_embedding_values():
    emb = sinusoidal_embedding(torch.tensor([2]), 4)  # frequencies 1 and 1e-4
    assert torch.allclose(emb, torch.tensor([[math.sin(2), math.sin(2e-4), math.cos(2), math.cos(2e-4)]]))


def test_mlp():
    assert len(MLP(3, depth=0)) == 1
    net = MLP(3, 2, hidden=4, depth=2, activation=nn.ReLU)
    assert [type(m) for m in net] == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear]
    assert net(torch.randn(5, 3)).shape == (5, 2)


# ---- diffusion ----------------------------------------------------------------------------------------------

def test_cosine_schedule_matches_reference():
    ab = cosine_alpha_bar(1000)
    t = [0, 250, 500, 750, 900, 999]
    assert torch.allclose(ab[t].sqrt(), torch.tensor([1.0, 0.92, 0.70, 0.38, 0.15, 0.0]), atol=6e-3)
    assert torch.allclose((1 - ab[t]).sqrt(), torch.tensor([0.01, 0.39, 0.71, 0.93, 0.99, 1.0]), atol=6e-3)
    betas = 1 - ab[1:].double() / ab[:-1].double()
    assert abs(1 - ab[0].item() - 1e-4) < 1e-7  # first beta clipped up to 1e-4
    assert betas.min() >= 1e-4 - 1e-6 and betas.max() <= 0.9999 + 1e-6
    assert (ab[1:] <= ab[:-1]).all()


def test_linear_schedule():
    ab = linear_alpha_bar(10, 1e-4, 0.02)
    expected = torch.cumprod(1 - torch.linspace(1e-4, 0.02, 10, dtype=torch.float64), 0).float()
    assert torch.allclose(ab, expected)


def test_q_sample_by_hand():
    ab = torch.tensor([0.64, 0.36])
    x0, noise = torch.tensor([[1.0, 2.0], [1.0, 2.0]]), torch.tensor([[1.0, -1.0], [1.0, -1.0]])
    out = q_sample(x0, torch.tensor([0, 1]), noise, ab)
    assert torch.allclose(out, torch.tensor([[0.8 + 0.6, 1.6 - 0.6], [0.6 + 0.8, 1.2 - 0.8]]))


def test_sample_timesteps():
    g = torch.Generator().manual_seed(0)
    t = sample_timesteps(1000, 10, generator=g)
    assert t.dtype == torch.long and t.min() >= 0 and t.max() <= 9 and len(t.unique()) == 10
    t = sample_timesteps(7, 1000, antithetic=True, generator=g)
    assert t.shape == (7,) and torch.equal(t[:3] + t[4:], torch.full((3,), 999))
    a = sample_timesteps(5, 100, generator=torch.Generator().manual_seed(1))
    b = sample_timesteps(5, 100, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b)


def test_denoising_loss_is_zero_for_an_oracle():
    ab = cosine_alpha_bar(1000)

    def oracle(x_t, t, label):  # x0 = 0, so x_t = sqrt(1 - ab_t) eps exactly
        return x_t / (1 - ab[t]).sqrt().unsqueeze(-1)

    loss = denoising_loss(oracle, torch.zeros(16, 3), 1.0, ab, num_samples=3)
    assert loss.shape == (16, 1) and loss.abs().max() < 1e-8


def test_denoising_loss_shapes_labels_and_averaging():
    seen = {}

    def zero_net(x_t, t, label):
        seen["label"], seen["t"] = label, t
        return torch.zeros_like(x_t)

    ab = cosine_alpha_bar(1000)
    loss = denoising_loss(zero_net, torch.randn(2, 5, 4), 0.0, ab, num_samples=3)
    assert loss.shape == (2, 5, 1)
    assert seen["label"].shape == (30,) and (seen["label"] == 0).all() and seen["t"].shape == (30,)
    # per-sample labels follow their sample through the K copies
    labels = torch.tensor([1.0, 0.0, 1.0])
    denoising_loss(zero_net, torch.randn(3, 2), labels, ab, num_samples=2)
    assert torch.equal(seen["label"], labels.repeat(2))
    # with eps_hat = 0 the loss is mean(eps^2): its spread shrinks with K
    g = torch.Generator().manual_seed(0)
    one = denoising_loss(zero_net, torch.zeros(4000, 2), 1.0, ab, generator=g)
    many = denoising_loss(zero_net, torch.zeros(4000, 2), 1.0, ab, num_samples=16, generator=g)
    assert abs(one.mean().item() - 1) < 0.1 and abs(many.mean().item() - 1) < 0.05
    assert many.var() < one.var() / 8


def test_denoising_loss_unconditional_and_errors():
    net = UnconditionalDenoiser(3, hidden=8)
    assert denoising_loss(net, torch.randn(4, 3), None, linear_alpha_bar()).shape == (4, 1)
    with pytest.raises(ValueError, match="num_samples must be >= 1"):
        denoising_loss(net, torch.randn(4, 3), None, linear_alpha_bar(), num_samples=0)
