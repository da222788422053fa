from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

import edail_trl.discriminators as discriminators
from edail_trl.discriminators import (
    DiffAILDiscriminator, DiffusionDiscriminator, DrawAveragedLogit, MLPLogitDiscriminator, diffail_logit,
    drail_logit,
)
from edail_trl.objectives import DiscriminatorLoss

torch.set_num_threads(1)


def pairs(n, obs_dim=3, act_dim=2):
    return TensorDict(observation=torch.randn(n, obs_dim), action=torch.randn(n, act_dim), batch_size=[n])


def test_eq6_softmax_form_equals_sigmoid_of_logit(monkeypatch):
    loss_pos = torch.tensor([[0.2], [1.5], [0.7], [3.0]])  # L+ (label 1)
    loss_neg = torch.tensor([[0.9], [0.1], [0.7], [0.05]])  # L- (label 0)
    calls = []

    def fixed_loss(denoiser, x, label, alpha_bar, **kwargs):
        calls.append((label, kwargs))
        return loss_pos if label == 1.0 else loss_neg

    monkeypatch.setattr(discriminators, "denoising_loss", fixed_loss)
    disc = DiffusionDiscriminator(3, 2, hidden=8, depth=1, num_samples=4, antithetic=True)
    logit = disc(pairs(4))["disc_logit"]
    softmax_d = torch.softmax(torch.stack([-loss_pos, -loss_neg]), dim=0)[0]  # the reference's form
    eq6 = torch.exp(-loss_pos) / (torch.exp(-loss_pos) + torch.exp(-loss_neg))
    assert torch.allclose(torch.sigmoid(logit), softmax_d) and torch.allclose(softmax_d, eq6)
    assert torch.allclose(logit, loss_neg - loss_pos)
    assert torch.equal(drail_logit(loss_pos, loss_neg), loss_neg - loss_pos)
    # two separate branch calls (each its own (t, eps) draw), options forwarded
    assert [c[0] for c in calls] == [1.0, 0.0]
    assert all(c[1]["num_samples"] == 4 and c[1]["antithetic"] for c in calls)


def test_branches_use_independent_draws():
    disc = DiffusionDiscriminator(3, 2, hidden=8, depth=1)
    disc.generator = torch.Generator().manual_seed(0)
    x = torch.randn(6, 5)
    lp, ln = disc.diffusion_losses(x)
    disc.generator = torch.Generator().manual_seed(0)
    lp2, _ = disc.diffusion_losses(x)
    assert torch.equal(lp, lp2)  # reproducible with a generator
    # same label twice with the same draw would give equal losses; a fresh draw does not
    disc.generator = torch.Generator().manual_seed(0)
    first = discriminators.denoising_loss(disc.denoiser, x, 1.0, disc.alpha_bar, generator=disc.generator)
    second = discriminators.denoising_loss(disc.denoiser, x, 1.0, disc.alpha_bar, generator=disc.generator)
    assert not torch.equal(first, second)


def test_keys_batch_dims_and_keyword_call():
    disc = DiffusionDiscriminator(
        3, 2, hidden=8, depth=1, observation_key=("agent", "obs"), action_key="act", out_key=("out", "logit")
    )
    assert disc.in_keys == [("agent", "obs"), "act"] and disc.out_keys == [("out", "logit")]
    td = TensorDict({("agent", "obs"): torch.randn(2, 4, 3), "act": torch.randn(2, 4, 2)}, batch_size=[2, 4])
    assert disc(td)["out", "logit"].shape == (2, 4, 1)
    plain = DiffusionDiscriminator(3, 2, hidden=8, depth=1)
    assert plain(observation=torch.randn(5, 3), action=torch.randn(5, 2)).shape == (5, 1)


def test_error_messages():
    disc = DiffusionDiscriminator(3, 2, hidden=8, depth=1)
    with pytest.raises(KeyError, match="key 'action' not found"):
        disc(TensorDict(observation=torch.randn(2, 3), batch_size=[2]))
    with pytest.raises(ValueError, match="expected obs_dim \\+ act_dim = 3 \\+ 2 features, got 6"):
        disc(TensorDict(observation=torch.randn(2, 4), action=torch.randn(2, 2), batch_size=[2]))


def test_state_dict_round_trip():
    a = DiffusionDiscriminator(3, 2, hidden=16, depth=2)
    b = DiffusionDiscriminator(3, 2, hidden=16, depth=2)
    assert "alpha_bar" not in a.state_dict()  # derived from the config, not saved
    b.load_state_dict(a.state_dict())
    td = pairs(8)
    outs = []
    for disc in (a, b):
        disc.generator = torch.Generator().manual_seed(3)
        outs.append(disc(td.clone())["disc_logit"])
    assert torch.equal(*outs)


def test_gradients_reach_the_denoiser():
    disc = DiffusionDiscriminator(3, 2, hidden=16, depth=2)
    disc(pairs(32))["disc_logit"].sum().backward()
    grads = [p.grad for p in disc.denoiser.parameters()]
    assert all(g is not None for g in grads) and all(g.abs().sum() > 0 for g in grads)


def test_diffusion_discriminator_separates_two_blobs():
    torch.manual_seed(0)

    def blob(n, centre):
        x = torch.randn(n, 3) * 0.5 + centre
        return TensorDict(observation=x[:, :2], action=x[:, 2:], batch_size=[n])

    disc = DiffusionDiscriminator(2, 1, hidden=64, depth=2)
    loss = DiscriminatorLoss(disc, negatives="all")
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    for _ in range(300):
        out = loss(TensorDict(expert=blob(128, 1.0), agent=blob(128, -1.0)))
        opt.zero_grad()
        out["loss_discriminator"].backward()
        opt.step()
    with torch.no_grad():
        d_e = torch.sigmoid(disc(blob(1000, 1.0))["disc_logit"])
        d_a = torch.sigmoid(disc(blob(1000, -1.0))["disc_logit"])
    accuracy = 0.5 * ((d_e > 0.5).float().mean() + (d_a < 0.5).float().mean())
    assert accuracy > 0.9


def test_diffail_logit_is_stable():
    loss = torch.tensor([0.0, 1e-30, 1e-6, 1e-3, 0.5, 1.0, 1.0001, 5.0, 50.0, 1e4])
    logit = diffail_logit(loss)
    assert torch.isfinite(logit).all()
    ref = -torch.log(torch.expm1(loss[2:-1].double()))  # float64 reference (overflows at 1e4 itself)
    assert torch.allclose(logit[2:-1].double(), ref, rtol=1e-5, atol=1e-5)
    d = torch.exp(-loss[2:8].double())
    assert torch.allclose(torch.sigmoid(logit[2:8].double()), d, rtol=1e-5)
    assert logit[0] > 80 and logit[-1] == -1e4
    x = loss.clone().requires_grad_(True)
    diffail_logit(x).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_diffail_discriminator():
    disc = DiffAILDiscriminator(3, 2, hidden=16)
    assert disc.alpha_bar.shape == (10,)
    out = disc(pairs(6))["disc_logit"]
    assert out.shape == (6, 1) and torch.isfinite(out).all()
    out.sum().backward()
    assert all(p.grad is not None for p in disc.denoiser.parameters())


def test_mlp_logit_discriminator_is_the_mlp_on_the_concatenation():
    disc = MLPLogitDiscriminator(3, 2, hidden=8)
    td = pairs(4)
    expected = disc.net(torch.cat([td["observation"], td["action"]], -1))
    assert torch.equal(disc(td)["disc_logit"], expected)


def test_common_noise_cancels_the_shared_draw_noise() -> None:
    """With common (t, eps) draws a denoiser that ignores the label gives L+ == L- exactly: logit 0, D = 0.5;
    with the reference's independent draws the same denoiser gives a noisy non-zero logit."""
    import torch
    from tensordict import TensorDict
    from edail_trl.discriminators import DiffusionDiscriminator

    torch.manual_seed(0)
    td = TensorDict(observation=torch.randn(64, 3), action=torch.randn(64, 2), batch_size=[64])
    shared = DiffusionDiscriminator(3, 2, hidden=16, depth=1, common_noise=True)
    with torch.no_grad():
        for p in shared.denoiser.parameters():  # label-blind: zero every weight so eps_hat = output bias
            p.zero_()
    assert torch.equal(shared(td.clone())["disc_logit"], torch.zeros(64, 1))
    independent = DiffusionDiscriminator(3, 2, hidden=16, depth=1, common_noise=False)
    independent.load_state_dict(shared.state_dict())
    assert independent(td.clone())["disc_logit"].abs().mean() > 0.01


class _CountingDisc(torch.nn.Module):
    """A 'stochastic' discriminator whose k-th call writes the logit k (1, 2, 3, ...) for every pair."""

    in_keys, out_keys = ["observation", "action"], ["score"]

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def forward(self, td):
        self.calls += 1
        return td.set("score", torch.full((*td.batch_size, 1), float(self.calls)))


def test_draw_averaged_logit_is_the_mean_of_the_calls() -> None:
    counting = _CountingDisc()
    td = pairs(5).set("reward", torch.zeros(5, 1))
    out = DrawAveragedLogit(counting, 4)(td)
    assert out is td and counting.calls == 4
    assert torch.equal(td["score"], torch.full((5, 1), 2.5))  # (1 + 2 + 3 + 4) / 4, written to the module's key
    assert torch.equal(td["reward"], torch.zeros(5, 1))  # other entries untouched
    assert DrawAveragedLogit(counting, 4).in_keys == ["observation", "action"]


def test_draw_averaged_logit_shrinks_the_draw_noise() -> None:
    torch.manual_seed(0)
    disc = DiffusionDiscriminator(3, 2, hidden=16, depth=1, common_noise=False)
    td = pairs(1).expand(4000).clone()  # one pair, scored 4000 times
    one = disc(td.clone())["disc_logit"]
    eight = DrawAveragedLogit(disc, 8)(td.clone())["disc_logit"]
    ratio = (one.var() / eight.var()).item()
    assert 6.0 < ratio < 10.5  # variance / 8, within sampling error of 4000 scores
    assert abs(one.mean() - eight.mean()) < 4 * one.std() / 4000 ** 0.5


def test_draw_averaged_logit_error() -> None:
    with pytest.raises(ValueError, match="num_draws must be >= 1, got 0"):
        DrawAveragedLogit(DiffusionDiscriminator(3, 2, hidden=8, depth=1), 0)


class LabelShiftDenoiser(torch.nn.Module):
    """eps_hat = label * c: a denoiser whose output depends on the class label only (a parameter so that the
    discriminator finds its dtype)."""

    def __init__(self, c: float) -> None:
        super().__init__()
        self.c = torch.nn.Parameter(torch.tensor(c))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, label) -> torch.Tensor:
        label = torch.as_tensor(label, dtype=x_t.dtype)
        if label.dim():  # one label per row (both branches in one call)
            label = label.reshape(-1, 1)
        return (label * self.c).expand_as(x_t)


@pytest.mark.parametrize("common_noise", [False, True])
def test_logit_is_l_minus_minus_l_plus_with_a_label_dependent_denoiser(common_noise: bool) -> None:
    # eps_hat = c for the expert label, 0 for the agent's: L+ = mean((eps - c)^2), L- = mean(eps^2), so
    # E[logit] = E[L- - L+] = 1 - (1 + c^2) = -c^2 = -4 for c = 2, whatever the draws; swapped branches give +4,
    # branches mixed up on one draw give 0
    torch.manual_seed(0)
    disc = DiffusionDiscriminator(16, 3, hidden=8, depth=1, common_noise=common_noise)
    disc.denoiser = LabelShiftDenoiser(2.0)
    pairs = TensorDict(observation=torch.randn(20_000, 16), action=torch.randn(20_000, 3), batch_size=[20_000])
    with torch.no_grad():
        logit = disc(pairs)["disc_logit"]
    assert logit.mean().item() == pytest.approx(-4.0, abs=0.05)
    if common_noise:  # the same eps in both branches: logit = 2 c mean(eps) - c^2, so its spread is 2c / sqrt(d)
        assert logit.std().item() == pytest.approx(4.0 / 19 ** 0.5, rel=0.05)
    else:  # independent eps: Var = Var(mean eps^2) + Var(mean (eps - c)^2) = (2 + 2 + 4 c^2) / d
        assert logit.std().item() == pytest.approx((20.0 / 19) ** 0.5, rel=0.05)
