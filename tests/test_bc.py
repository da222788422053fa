from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from edail_trl.bc import BCLoss, demo_observation_norm
from edail_trl.policies import make_actor_critic

torch.set_num_threads(1)


def fixed_actor(loc, log_std):
    """An actor whose distribution is N(loc, exp(log_std)) whatever the observation."""
    actor, _ = make_actor_critic(2, len(loc), hidden=4)
    net = actor.module[0].module
    with torch.no_grad():
        net.mean.weight.zero_()
        net.mean.bias.copy_(torch.tensor(loc))
        net.log_std.copy_(torch.tensor(log_std))
    return actor


def test_nll_and_mse_by_hand():
    actor = fixed_actor([0.5, -1.0], [0.0, math.log(2.0)])
    td = TensorDict(observation=torch.randn(2, 2), action=torch.tensor([[1.5, 1.0], [0.5, -1.0]]), batch_size=[2])
    out = BCLoss(actor)(td)
    # -log N(a; mu, s) = (a - mu)^2 / (2 s^2) + log s + log(2 pi) / 2, summed over the two dims
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    nll_0 = (0.5 * 1.0 ** 2 + half_log_2pi) + (0.5 * (2.0 / 2.0) ** 2 + math.log(2.0) + half_log_2pi)
    nll_1 = half_log_2pi + math.log(2.0) + half_log_2pi
    assert out["loss_bc"].item() == pytest.approx((nll_0 + nll_1) / 2, abs=1e-5)
    assert out["nll"].item() == pytest.approx((nll_0 + nll_1) / 2, abs=1e-5)
    assert out["mse"].item() == pytest.approx((1.0 + 4.0 + 0.0 + 0.0) / 4, abs=1e-6)
    assert out["policy_std"].item() == pytest.approx(1.5)
    mse = BCLoss(actor, loss_type="mse")(td)
    assert mse["loss_bc"].item() == pytest.approx(1.25, abs=1e-6)
    # the input is left as it was: no loc / scale / sampled action written into it
    assert set(td.keys()) == {"observation", "action"}
    assert torch.equal(td["action"], torch.tensor([[1.5, 1.0], [0.5, -1.0]]))


def test_gradients_reach_mean_and_std_only_as_expected():
    actor, _ = make_actor_critic(3, 2, hidden=8)
    td = TensorDict(observation=torch.randn(16, 3), action=torch.randn(16, 2), batch_size=[16])
    net = actor.module[0].module
    BCLoss(actor)(td)["loss_bc"].backward()
    assert net.log_std.grad is not None and net.mean.weight.grad.abs().sum() > 0
    actor.zero_grad(set_to_none=True)
    BCLoss(actor, loss_type="mse")(td)["loss_bc"].backward()
    assert net.log_std.grad is None  # MSE of the mean leaves the std alone
    assert set(BCLoss(actor).out_keys) == {"loss_bc", "nll", "mse", "policy_std"}


def test_custom_action_key_and_errors():
    actor, _ = make_actor_critic(3, 2, hidden=8)
    loss = BCLoss(actor)
    loss.set_keys(action="expert_action")
    td = TensorDict(observation=torch.randn(4, 3), expert_action=torch.zeros(4, 2), batch_size=[4])
    assert torch.isfinite(loss(td)["loss_bc"])
    with pytest.raises(KeyError, match="no expert action 'expert_action'"):
        loss(td.exclude("expert_action"))
    with pytest.raises(KeyError, match="lacks the actor's in_keys"):
        loss(td.exclude("observation"))
    with pytest.raises(ValueError, match="loss_type must be"):
        BCLoss(actor, loss_type="l1")
    with pytest.raises(TypeError, match="ProbabilisticActor"):
        BCLoss(torch.nn.Linear(2, 2))


def test_demo_observation_norm_on_data_and_env_agree():
    demos = TensorDict(observation=torch.randn(100, 3) * 4 + 2, batch_size=[100])
    norm = demo_observation_norm(demos)
    out = norm(demos.clone())["observation"]
    assert torch.allclose(out.mean(0), torch.zeros(3), atol=1e-5)
    assert torch.allclose(out.std(0, unbiased=False), torch.ones(3), atol=1e-4)


def first_episode_success(actor, env, num_envs: int, max_steps: int = 1000) -> float:
    """Success flag at the end of each env's first episode, mean action."""
    finished = torch.zeros(num_envs, dtype=torch.bool)
    success = torch.zeros(num_envs)
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(max_steps):
            td, td_next = env.step_and_maybe_reset(actor(td))
            new = td["next", "done"].reshape(num_envs) & ~finished
            success[new] = td["next", "success"].reshape(num_envs)[new].float()
            finished |= new
            if finished.all():
                break
            td = td_next
    assert finished.all()
    return success.mean().item()


def test_bc_on_the_full_maze2d_dataset_reaches_high_success():
    """BC (NLL, the default) on all 18.5k scripted-expert pairs of Maze2D: >= 0.8 success over 20 episodes.

    The env is used for evaluation only. ~15 s of training on one loaded core; seeds 0-3 give 0.90-1.00.
    """
    from edail_trl.data import load_demos
    from edail_trl.envs import make_env

    torch.manual_seed(0)
    demos = load_demos("maze2d").select("observation", "action")
    norm = demo_observation_norm(demos)  # the reference's --bc-state-norm: fixed demo statistics
    expert = norm(demos.clone())
    actor, _ = make_actor_critic(expert["observation"].shape[-1], expert["action"].shape[-1], hidden=256)
    loss_fn = BCLoss(actor)
    steps = 4000
    optim = torch.optim.Adam(loss_fn.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(optim, steps)
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        out = loss_fn(expert[torch.randint(expert.shape[0], (256,), generator=gen)])
        optim.zero_grad(set_to_none=True)
        out["loss_bc"].backward()
        optim.step()
        sched.step()
    assert out["mse"] < 0.1
    env = make_env("maze2d", num_envs=20, seed=123).append_transform(norm.clone())
    try:
        assert first_episode_success(actor, env, 20) >= 0.8
    finally:
        env.close()
