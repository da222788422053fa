from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from edail_trl.discriminators import DiffAILDiscriminator, DiffusionDiscriminator, MLPLogitDiscriminator
from edail_trl.exploration import exploratory_mask, exploratory_threshold
from edail_trl.objectives import (
    DiscriminatorLoss, bce_with_logits_negative, bce_with_logits_positive, gradient_penalty,
)

torch.set_num_threads(1)
LN3 = math.log(3.0)


def identity_disc() -> MLPLogitDiscriminator:
    """logit = observation (a 1-d observation, the 1-d action is ignored)."""
    disc = MLPLogitDiscriminator(1, 1, depth=0)
    with torch.no_grad():
        disc.net[0].weight.copy_(torch.tensor([[1.0, 0.0]]))
        disc.net[0].bias.zero_()
    return disc


def logits_td(values) -> TensorDict:
    obs = torch.tensor(values, dtype=torch.float32).reshape(-1, 1)
    return TensorDict(observation=obs, action=torch.zeros_like(obs), batch_size=[obs.shape[0]])


def pairs(n: int) -> TensorDict:
    return TensorDict(observation=torch.randn(n, 3), action=torch.randn(n, 2), batch_size=[n])


def test_bce_functions_by_hand():
    logits = torch.tensor([0.0, LN3, -1e4, 1e4])
    assert torch.allclose(bce_with_logits_positive(logits)[:2], torch.tensor([math.log(2), -math.log(0.75)]))
    assert torch.allclose(bce_with_logits_negative(logits)[:2], torch.tensor([math.log(2), -math.log(0.25)]))
    assert torch.isfinite(bce_with_logits_positive(logits)).all()
    assert torch.isfinite(bce_with_logits_negative(logits)).all()


def test_threshold_clipping_and_mask():
    assert exploratory_threshold(0.5) == 0.9
    assert exploratory_threshold(0.95) == 0.95
    assert exploratory_threshold(1.2) == 1.0
    assert exploratory_threshold(torch.tensor(0.3), tau_min=0.2) == pytest.approx(0.3)
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="tau_min must be in \\[0, 1\\]"):
            exploratory_threshold(0.5, tau_min=bad)
    assert torch.equal(exploratory_mask(torch.tensor([-1e-6, 0.0, 1.0]), 0.5), torch.tensor([False, True, True]))


def test_hand_worked_loss_all_negatives():
    loss = DiscriminatorLoss(identity_disc(), negatives="all")
    out = loss(TensorDict(expert=logits_td([0.0, LN3]), agent=logits_td([math.log(1 / 3)])))
    pos = (math.log(2) - math.log(0.75)) / 2  # D = 0.5, 0.75 -> mean(-log D)
    neg = -math.log(0.75)  # D = 0.25 -> -log(1 - D)
    assert out["loss_discriminator"].item() == pytest.approx(pos + neg, rel=1e-6)
    assert out["d_expert"].item() == pytest.approx(0.625) and out["d_agent"].item() == pytest.approx(0.25)
    assert out["accuracy_expert"].item() == pytest.approx(0.5)  # D > 0.5 strictly: 0.5 is not counted
    assert out["accuracy_agent"].item() == 1.0
    assert out["num_negatives"].item() == 1 and out["num_exploratory"].item() == 0
    assert math.isnan(out["d_exploratory"].item()) and math.isnan(out["tau"].item())
    assert "loss_gradient_penalty" not in out.keys()


def test_hand_worked_loss_with_exploratory_and_weighting():
    td = TensorDict(expert=logits_td([0.0, LN3]), exploratory=logits_td([LN3]), agent=logits_td([-LN3]),
                    tau=torch.tensor(0.9))
    pooled = DiscriminatorLoss(identity_disc())(td)
    per_source = DiscriminatorLoss(identity_disc(), weighting="per_source")(td)
    a, b, neg = math.log(2), -math.log(0.75), -math.log(0.75)
    assert pooled["loss_discriminator"].item() == pytest.approx((a + b + b) / 3 + neg, rel=1e-6)
    assert per_source["loss_discriminator"].item() == pytest.approx((a + b) / 2 + b + neg, rel=1e-6)
    assert pooled["num_exploratory"].item() == 1 and pooled["d_exploratory"].item() == pytest.approx(0.75)
    assert pooled["tau"].item() == pytest.approx(0.9)
    # an empty exploratory sub-tensordict is the same as none
    td["exploratory"] = logits_td([])
    out = DiscriminatorLoss(identity_disc())(td)
    assert out["num_exploratory"].item() == 0
    assert out["loss_discriminator"].item() == pytest.approx((a + b) / 2 + neg, rel=1e-6)


def test_negatives_below_tau_are_masked():
    agent = logits_td([-LN3, math.log(9.0), LN3])  # D = 0.25, 0.9, 0.75
    td = TensorDict(expert=logits_td([0.0]), agent=agent, tau=torch.tensor(0.7))
    out = DiscriminatorLoss(identity_disc(), negatives="below_tau")(td)
    assert out["num_negatives"].item() == 1 and out["d_negative"].item() == pytest.approx(0.25)
    assert out["loss_discriminator"].item() == pytest.approx(math.log(2) - math.log(0.75), rel=1e-6)
    assert out["accuracy_agent"].item() == pytest.approx(1 / 3) and out["d_agent"].item() == pytest.approx(
        (0.25 + 0.9 + 0.75) / 3)
    # every agent pair above tau: the negative term is 0, reported as 0 negatives
    td["tau"] = torch.tensor(0.1)
    out = DiscriminatorLoss(identity_disc(), negatives="below_tau")(td)
    assert out["num_negatives"].item() == 0 and math.isnan(out["d_negative"].item())
    assert out["loss_discriminator"].item() == pytest.approx(math.log(2), rel=1e-6)
    assert out["bce_negative"].item() == 0.0


def test_the_mask_uses_the_same_forward_pass():
    calls = []
    disc = identity_disc()
    disc.register_forward_hook(lambda *args: calls.append(1))
    DiscriminatorLoss(disc)(TensorDict(expert=logits_td([0.0]), exploratory=logits_td([1.0]),
                                       agent=logits_td([0.0, 1.0]), tau=torch.tensor(0.5)))
    assert len(calls) == 1


def test_gradients_reach_the_denoiser():
    disc = DiffusionDiscriminator(3, 2, hidden=16, depth=2)
    out = DiscriminatorLoss(disc, negatives="all")(TensorDict(expert=pairs(8), exploratory=pairs(4),
                                                              agent=pairs(8)))
    out["loss_discriminator"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in disc.denoiser.parameters())
    assert not out["d_expert"].requires_grad and not out["bce_positive"].requires_grad


def test_works_with_diffail():
    disc = DiffAILDiscriminator(3, 2, hidden=16)
    out = DiscriminatorLoss(disc)(TensorDict(expert=pairs(8), agent=pairs(8), tau=torch.tensor(0.9)))
    out["loss_discriminator"].backward()
    assert torch.isfinite(out["loss_discriminator"])


def test_gradient_penalty_by_hand():
    disc = MLPLogitDiscriminator(1, 1, depth=0)
    with torch.no_grad():
        disc.net[0].weight.copy_(torch.tensor([[3.0, 4.0]]))  # constant gradient, norm 5
    expert, agent = logits_td([1.0, 2.0, 3.0]), logits_td([-1.0, 0.0])
    gp = gradient_penalty(disc, expert, agent)
    assert gp.item() == pytest.approx(16.0)
    assert gradient_penalty(disc, expert, agent, target=5.0).item() == pytest.approx(0.0, abs=1e-10)
    gp.backward()
    # d/dw (||w|| - 1)^2 = 2 (||w|| - 1) w / ||w||
    assert torch.allclose(disc.net[0].weight.grad, 2 * 4 * torch.tensor([[3.0, 4.0]]) / 5)
    out = DiscriminatorLoss(disc, negatives="all", gradient_penalty_coeff=0.5)(
        TensorDict(expert=expert, agent=agent))
    assert out["loss_gradient_penalty"].item() == pytest.approx(8.0)


def test_gradient_penalty_on_the_diffusion_discriminator():
    disc = DiffusionDiscriminator(3, 2, hidden=16, depth=1)
    gp = gradient_penalty(disc, pairs(6), pairs(4))
    gp.backward()
    assert torch.isfinite(gp) and disc.denoiser.output_layer.weight.grad is not None


def test_set_keys_and_nested_keys():
    disc = MLPLogitDiscriminator(1, 1, depth=0, observation_key=("obs", "x"))
    loss = DiscriminatorLoss(disc, negatives="all")
    loss.set_keys(expert="demo", agent=("data", "policy"))
    sub = lambda n: TensorDict({("obs", "x"): torch.randn(n, 1), "action": torch.randn(n, 1)}, batch_size=[n])
    out = loss(TensorDict({"demo": sub(3), ("data", "policy"): sub(5)}))
    assert out["num_negatives"].item() == 5
    assert ("demo", "obs", "x") in loss.in_keys
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(positives="x")


def test_state_dict_round_trip():
    a, b = (DiscriminatorLoss(MLPLogitDiscriminator(1, 1, hidden=8, depth=2)) for _ in range(2))
    b.load_state_dict(a.state_dict())
    td = TensorDict(expert=logits_td([0.0, 1.0]), agent=logits_td([-1.0, 2.0]), tau=torch.tensor(0.9))
    assert torch.equal(a(td)["loss_discriminator"], b(td)["loss_discriminator"])
    assert set(a.state_dict()) == {"discriminator.net.0.weight", "discriminator.net.0.bias",
                                   "discriminator.net.2.weight", "discriminator.net.2.bias",
                                   "discriminator.net.4.weight", "discriminator.net.4.bias"}


def test_error_paths():
    loss = DiscriminatorLoss(identity_disc(), negatives="below_tau")
    with pytest.raises(KeyError, match="negatives='below_tau' needs a scalar 'tau' entry"):
        loss(TensorDict(expert=logits_td([0.0]), agent=logits_td([0.0])))
    with pytest.raises(KeyError, match="no 'expert' sub-tensordict"):
        loss(TensorDict(agent=logits_td([0.0]), tau=torch.tensor(0.9)))
    with pytest.raises(KeyError, match="lacks the discriminator keys \\['action'\\]"):
        loss(TensorDict(expert=logits_td([0.0]).exclude("action"), agent=logits_td([0.0]), tau=torch.tensor(0.9)))
    with pytest.raises(ValueError, match="expert batch is empty"):
        loss(TensorDict(expert=logits_td([]), agent=logits_td([0.0]), tau=torch.tensor(0.9)))
    with pytest.raises(ValueError, match="negatives must be"):
        DiscriminatorLoss(identity_disc(), negatives="some")
    with pytest.raises(ValueError, match="weighting must be"):
        DiscriminatorLoss(identity_disc(), weighting="equal")
    with pytest.raises(ValueError, match="gradient_penalty_coeff must be >= 0"):
        DiscriminatorLoss(identity_disc(), gradient_penalty_coeff=-1.0)
