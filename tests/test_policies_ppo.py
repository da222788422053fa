"""Tests for policies.py, ppo.py, experts/rl.py and the train_expert recipe (fast, CPU)."""

from __future__ import annotations

import csv
import importlib.util
import math
import pickle
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torch import nn

from edail_trl.errors import InputError
from edail_trl.experts.rl import (  # noqa: I001
    build_policy,
    expert_state,
    load_expert_state,
    load_rl_expert,
    make_task_env,
    rollout_demos,
)
from edail_trl.policies import GaussianPolicyNet, make_actor_critic
from edail_trl.ppo import PPOUpdater
from edail_trl.rewards import DiscountedReturnNormalizer

ROOT = Path(__file__).resolve().parents[1]
warnings.filterwarnings("ignore", category=UserWarning)


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# ----------------------------------------------------------------------------- policies
def test_actor_writes_action_and_log_prob():
    actor, critic = make_actor_critic(11, 3)
    td = TensorDict(observation=torch.randn(7, 11), batch_size=[7])
    actor(td)
    assert td["action"].shape == (7, 3)
    assert td["action_log_prob"].shape == (7,)
    dist = actor.get_dist(td)
    torch.testing.assert_close(td["action_log_prob"], dist.log_prob(td["action"]))
    assert critic(td)["state_value"].shape == (7, 1)


def test_custom_observation_key_and_deterministic_mean():
    actor, critic = make_actor_critic(4, 2, observation_key="obs", hidden=8)
    td = TensorDict(obs=torch.randn(5, 4), batch_size=[5])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        actor(td)
    torch.testing.assert_close(td["action"], td["loc"])
    assert "state_value" in critic(td).keys()


def test_log_std_init_gives_std_one():
    actor, _ = make_actor_critic(3, 2)
    td = actor(TensorDict(observation=torch.randn(4, 3), batch_size=[4]))
    torch.testing.assert_close(td["scale"], torch.ones(4, 2))
    net = GaussianPolicyNet(3, 2, log_std_init=-0.5)
    torch.testing.assert_close(net(torch.zeros(1, 3))[1], torch.full((1, 2), math.exp(-0.5)))


def _orthogonal(w: torch.Tensor, gain: float) -> bool:
    g = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
    return torch.allclose(g, gain**2 * torch.eye(g.shape[0]), atol=1e-4)


def test_orthogonal_init_and_gains():
    actor, critic = make_actor_critic(11, 3, hidden=64)
    net = actor.module[0].module
    vnet = critic.module
    for lin in [m for m in net.body if isinstance(m, nn.Linear)] + [m for m in vnet.body if isinstance(m, nn.Linear)]:
        assert _orthogonal(lin.weight, math.sqrt(2))
        assert torch.all(lin.bias == 0)
    assert _orthogonal(net.mean.weight, 1.0) and torch.all(net.mean.bias == 0)
    assert _orthogonal(vnet.head.weight, math.sqrt(2)) and torch.all(vnet.head.bias == 0)
    assert isinstance(net.body[1], nn.Tanh)
    # separate actor and critic parameters
    assert not {id(p) for p in actor.parameters()} & {id(p) for p in critic.parameters()}


def test_actions_are_not_clipped_to_spec():
    from torchrl.data import Bounded

    spec = Bounded(-1.0, 1.0, shape=(3,))
    actor, _ = make_actor_critic(2, 3, log_std_init=1.0, action_spec=spec)
    td = actor(TensorDict(observation=torch.zeros(500, 2), batch_size=[500]))
    assert td["action"].abs().max() > 1.0  # raw Gaussian sample; the env clips


# ----------------------------------------------------------------------------- PPO
@pytest.fixture(scope="module")
def pendulum_batch():
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv

    torch.manual_seed(0)
    env = GymEnv("Pendulum-v1")
    env.set_seed(0)
    actor, critic = make_actor_critic(3, 1, hidden=16, action_spec=env.action_spec)
    collector = Collector(env, actor, frames_per_batch=256, total_frames=256, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    return batch, actor, critic


def _nets(actor, critic):
    import copy

    return copy.deepcopy(actor), copy.deepcopy(critic)


def test_ppo_update_metrics_and_params_change(pendulum_batch):
    batch, actor0, critic0 = pendulum_batch
    actor, critic = _nets(actor0, critic0)
    ppo = PPOUpdater(actor, critic, epochs=2, num_minibatches=4, lr=1e-3, total_updates=5, entropy_coeff=1e-3)
    before = [p.detach().clone() for p in list(actor.parameters()) + list(critic.parameters())]
    m = ppo.update(batch.clone())
    for k in ["loss_objective", "loss_critic", "loss_entropy", "kl_approx", "clip_fraction", "entropy",
              "explained_variance", "explained_variance_pre", "value_clip_fraction", "grad_norm", "lr"]:
        assert k in m and isinstance(m[k], float) and math.isfinite(m[k]), k
    after = list(actor.parameters()) + list(critic.parameters())
    assert all(not torch.equal(b, a) for b, a in zip(before, after))
    assert m["lr"] == pytest.approx(1e-3)
    assert math.isnan(m["advantage_at_termination"])  # Pendulum never terminates, it is only truncated
    assert "advantage" not in batch.keys()  # the caller's batch is not modified


def test_ppo_normalises_advantage_per_rollout(pendulum_batch):
    batch, actor0, critic0 = pendulum_batch
    actor, critic = _nets(actor0, critic0)
    ppo = PPOUpdater(actor, critic, num_minibatches=4)
    b = ppo.compute_advantage(batch.clone())
    adv = b["advantage"]
    assert adv.mean().abs() < 1e-5 and (adv.std() - 1).abs() < 1e-3
    assert "value_target" in b.keys() and "state_value" in b.keys()


def test_lr_decays_linearly(pendulum_batch):
    batch, actor0, critic0 = pendulum_batch
    actor, critic = _nets(actor0, critic0)
    ppo = PPOUpdater(actor, critic, epochs=1, num_minibatches=8, lr=1e-3, total_updates=4)
    lrs = [ppo.update(batch.clone())["lr"] for _ in range(4)]
    assert lrs == pytest.approx([1e-3, 0.75e-3, 0.5e-3, 0.25e-3])
    assert ppo.lr == pytest.approx(0.0)
    const = PPOUpdater(*_nets(actor0, critic0), epochs=1, num_minibatches=8, lr=1e-3, total_updates=None)
    assert [const.update(batch.clone())["lr"] for _ in range(2)] == pytest.approx([1e-3, 1e-3])


def test_state_dict_roundtrip_resumes_exactly(pendulum_batch):
    batch, actor0, critic0 = pendulum_batch
    kw = dict(epochs=2, num_minibatches=4, lr=1e-3, total_updates=10)
    actor_a, critic_a = _nets(actor0, critic0)
    a = PPOUpdater(actor_a, critic_a, **kw)
    torch.manual_seed(1)
    a.update(batch.clone())
    # "checkpoint" a, restore into a fresh updater b
    actor_b, critic_b = _nets(actor0, critic0)
    b = PPOUpdater(actor_b, critic_b, **kw)
    actor_b.load_state_dict(actor_a.state_dict())
    critic_b.load_state_dict(critic_a.state_dict())
    b.load_state_dict(pickle.loads(pickle.dumps(a.state_dict())))
    assert b.num_updates == 1 and b.lr == pytest.approx(a.lr)
    torch.manual_seed(2)
    ma = a.update(batch.clone())
    torch.manual_seed(2)
    mb = b.update(batch.clone())
    assert ma == pytest.approx(mb, nan_ok=True)  # advantage_at_termination: NaN, Pendulum never terminates
    for pa, pb in zip(actor_a.parameters(), actor_b.parameters()):
        torch.testing.assert_close(pa, pb)


def _constant_critic_ppo(**kwargs) -> PPOUpdater:
    """A PPOUpdater whose critic says V = 1 everywhere; gamma 0.5, lambda 1, no advantage normalisation; the
    time limit bootstrapped from the next state's value (``bootstrap_truncation=True``) unless told."""
    kwargs.setdefault("bootstrap_truncation", True)
    from torchrl.modules import ValueOperator
    head = nn.Linear(1, 1)
    nn.init.zeros_(head.weight)
    nn.init.ones_(head.bias)
    actor, _ = make_actor_critic(1, 1)
    return PPOUpdater(actor, ValueOperator(head, in_keys=["observation"]), gamma=0.5, lmbda=1.0,
                      normalize_advantage=False, **kwargs)


@pytest.mark.parametrize("bootstrap", [True, False])
def test_time_limit_bootstrap_or_terminal(bootstrap):
    """One 2-step episode cut by the time limit, critic V = 1 everywhere, gamma 0.5, lambda 1, reward 1:
    bootstrapping gives value targets (1 + 0.5 * (1 + 0.5 * 1), 1 + 0.5 * 1); treating the time limit as a
    terminal gives (1 + 0.5 * 1, 1)."""
    ppo = _constant_critic_ppo(bootstrap_truncation=bootstrap)
    flags = lambda *v: torch.tensor(v).view(1, 2, 1)  # noqa: E731
    batch = TensorDict({"observation": torch.zeros(1, 2, 1),
                        "next": {"observation": torch.zeros(1, 2, 1), "reward": torch.ones(1, 2, 1),
                                 "done": flags(False, True), "truncated": flags(False, True),
                                 "terminated": flags(False, False)}}, batch_size=[1, 2])
    targets = ppo.compute_advantage(batch)["value_target"].flatten().tolist()
    assert targets == ([1.75, 1.5] if bootstrap else [1.5, 1.0])


@pytest.mark.parametrize("mode, targets", [("own_value", [2.0, 2.0]), (True, [3.0, 4.0]), (False, [2.5, 3.0])])
def test_time_limit_own_value_hand_computed(mode, targets):
    """One 2-step episode cut by the time limit, critic V = 2 everywhere, gamma 0.5, lambda 1, rewards (1, 3).
    own_value (the reference's bad_masks): the limit step's target is its own value 2 (its reward unused), step 0
    bootstraps from it: 1 + 0.5 * 2 = 2. Bootstrapping: step 1 is 3 + 0.5 * 2 = 4, step 0 is 1 + 0.5 * 4 = 3 (lambda
    1). A terminal: step 1 is 3, step 0 is 1 + 0.5 * 3 = 2.5."""
    from torchrl.modules import ValueOperator

    head = nn.Linear(1, 1)
    nn.init.zeros_(head.weight)
    nn.init.constant_(head.bias, 2.0)
    actor, _ = make_actor_critic(1, 1)
    ppo = PPOUpdater(actor, ValueOperator(head, in_keys=["observation"]), gamma=0.5, lmbda=1.0,
                     normalize_advantage=False, bootstrap_truncation=mode)
    flags = lambda *v: torch.tensor(v).view(1, 2, 1)  # noqa: E731
    batch = TensorDict({"observation": torch.zeros(1, 2, 1),
                        "next": {"observation": torch.zeros(1, 2, 1), "reward": torch.tensor([1.0, 3.0]).view(1, 2, 1),
                                 "done": flags(False, True), "truncated": flags(False, True),
                                 "terminated": flags(False, False)}}, batch_size=[1, 2])
    out = ppo.compute_advantage(batch)
    assert out["value_target"].flatten().tolist() == pytest.approx(targets)
    assert out["next", "reward"].flatten().tolist() == [1.0, 3.0]  # the logged reward is left as it was


def test_time_limit_mode_is_checked():
    with pytest.raises(ValueError, match="bootstrap_truncation must be True, False or 'own_value', got 'own'"):
        PPOUpdater(*make_actor_critic(1, 1), bootstrap_truncation="own")


def test_advantage_at_termination_hand_computed():
    """Two envs, 3 steps, critic V = 1, gamma 0.5, lambda 1, no normalisation. Env 0 terminates at t = 2 with
    reward 3: its advantage there is 3 - 1 = 2. Env 1 terminates at t = 0 with reward 0: -1. Mean 0.5."""
    ppo = _constant_critic_ppo()
    term = torch.tensor([[False, False, True], [True, False, False]]).unsqueeze(-1)
    batch = TensorDict({"observation": torch.zeros(2, 3, 1),
                        "next": {"observation": torch.zeros(2, 3, 1),
                                 "reward": torch.tensor([[1.0, 1.0, 3.0], [0.0, 1.0, 1.0]]).unsqueeze(-1),
                                 "done": term, "truncated": torch.zeros_like(term), "terminated": term}},
                       batch_size=[2, 3])
    assert PPOUpdater.advantage_at_termination(ppo.compute_advantage(batch)) == pytest.approx(0.5)
    batch["next", "terminated"] = torch.zeros_like(term)
    assert math.isnan(PPOUpdater.advantage_at_termination(batch))


def _success_fall_limit_batch() -> TensorDict:
    """Three 1-step episodes with reward 1: env 0 ends at a success, env 1 at a fall, env 2 at the time limit."""
    flags = lambda *v: torch.tensor(v).view(3, 1, 1)  # noqa: E731
    return TensorDict({"observation": torch.zeros(3, 1, 1),
                       "next": {"observation": torch.zeros(3, 1, 1), "reward": torch.ones(3, 1, 1),
                                "done": flags(True, True, True), "truncated": flags(False, False, True),
                                "terminated": flags(True, True, False), "success": flags(True, False, False)}},
                      batch_size=[3, 1])


@pytest.mark.parametrize("bootstrap_success", [False, True])
def test_success_terminal_bootstrap(bootstrap_success):
    """:func:`_success_fall_limit_batch`, V = 1, gamma 0.5. A success is worth 0 after it (target 1) unless
    ``bootstrap_success`` (1 + 0.5 * 1 = 1.5); the fall stays a terminal (1) and the time limit is bootstrapped
    (1.5) either way."""
    ppo = _constant_critic_ppo(bootstrap_success=bootstrap_success)
    batch = _success_fall_limit_batch()
    targets = ppo.compute_advantage(batch)["value_target"].flatten().tolist()
    assert targets == ([1.5, 1.0, 1.5] if bootstrap_success else [1.0, 1.0, 1.5])
    # advantage_at_termination still averages over both terminals: (0.5 + 0) / 2, or (0 + 0) / 2
    assert PPOUpdater.advantage_at_termination(batch) == pytest.approx(0.25 if bootstrap_success else 0.0)


@pytest.mark.parametrize("bootstrap_truncation", [True, False])
def test_success_bootstrap_switches_between_updates(bootstrap_truncation):
    """Setting ``bootstrap_success`` on a built updater gives the targets of one built with that value
    (:func:`_success_fall_limit_batch`; without truncation bootstrapping the time limit is 1 too)."""
    batch = _success_fall_limit_batch
    limit = 1.5 if bootstrap_truncation else 1.0
    ppo = _constant_critic_ppo(bootstrap_success=True, bootstrap_truncation=bootstrap_truncation)
    assert ppo.compute_advantage(batch())["value_target"].flatten().tolist() == [1.5, 1.0, limit]
    ppo.bootstrap_success = False
    assert ppo.bootstrap_success is False
    assert ppo.compute_advantage(batch())["value_target"].flatten().tolist() == [1.0, 1.0, limit]
    ppo.bootstrap_success = True
    assert ppo.compute_advantage(batch())["value_target"].flatten().tolist() == [1.5, 1.0, limit]


def test_positive_success_bootstrap_takes_max_of_value_and_zero():
    """``bootstrap_success="positive"``: a success bootstraps from max(V(s'), 0). Two 1-step episodes that end
    at a success, reward 1, gamma 0.5, V = observation: from V(s') = 2 the target is 1 + 0.5 * 2 = 2 (as with
    ``True``); from V(s') = -2 it is 1, the true terminal (``True`` would give 1 + 0.5 * -2 = 0)."""
    from torchrl.modules import ValueOperator
    actor, _ = make_actor_critic(1, 1)
    identity = nn.Linear(1, 1)
    nn.init.ones_(identity.weight)
    nn.init.zeros_(identity.bias)
    critic = ValueOperator(identity, in_keys=["observation"])
    flags = lambda *v: torch.tensor(v).view(2, 1, 1)  # noqa: E731

    def batch() -> TensorDict:
        return TensorDict({"observation": torch.zeros(2, 1, 1),
                           "next": {"observation": torch.tensor([2.0, -2.0]).view(2, 1, 1),
                                    "reward": torch.ones(2, 1, 1), "done": flags(True, True),
                                    "truncated": flags(False, False), "terminated": flags(True, True),
                                    "success": flags(True, True)}}, batch_size=[2, 1])

    targets = {}
    for mode in (False, True, "positive"):
        ppo = PPOUpdater(actor, critic, gamma=0.5, lmbda=1.0, normalize_advantage=False, bootstrap_success=mode)
        b = ppo.compute_advantage(batch())
        targets[mode] = b["value_target"].flatten().tolist()
        assert ppo.success_bootstrap_fraction(b) == {False: 0.0, True: 1.0, "positive": 0.5}[mode]
    assert targets == {False: [1.0, 1.0], True: [2.0, 0.0], "positive": [2.0, 1.0]}


def test_success_bootstrap_fraction_is_nan_without_successes():
    ppo = _constant_critic_ppo(bootstrap_success="positive")
    batch = _success_fall_limit_batch()
    batch["next", "success"] = torch.zeros_like(batch["next", "success"])
    assert math.isnan(ppo.success_bootstrap_fraction(ppo.compute_advantage(batch)))


def test_bootstrap_success_rejects_unknown_modes():
    ppo = _constant_critic_ppo()
    with pytest.raises(ValueError, match="bootstrap_success must be False, True or 'positive', got 'always'"):
        ppo.bootstrap_success = "always"


def test_success_bootstrap_needs_success_key():
    ppo = _constant_critic_ppo(bootstrap_success=True)
    batch = TensorDict({"observation": torch.zeros(1, 1, 1),
                        "next": {"observation": torch.zeros(1, 1, 1), "reward": torch.ones(1, 1, 1),
                                 "done": torch.ones(1, 1, 1, dtype=torch.bool),
                                 "terminated": torch.ones(1, 1, 1, dtype=torch.bool)}}, batch_size=[1, 1])
    with pytest.raises(KeyError, match=r"bootstrap_success=True\) needs \('next', 'success'\)"):
        ppo.compute_advantage(batch)


def test_discounted_return_normalizer_hand_computed():
    # one env, gamma 0.5: R = 1, 2.5 (episode ends), 3, 5.5; after each step the running mean/var (count
    # starting at 1e-4, mean 0, var 1) takes that step's R, and the step's reward is divided by sqrt(var + eps)
    r = torch.tensor([[1.0, 2.0, 3.0, 4.0]]).unsqueeze(-1)
    d = torch.tensor([[False, True, False, False]]).unsqueeze(-1)
    norm = DiscountedReturnNormalizer(gamma=0.5, clip=None)
    out = norm(r, d, time_dim=1)
    mean, var, count, expected = 0.0, 1.0, 1e-4, []
    for reward, ret in zip([1.0, 2.0, 3.0, 4.0], [1.0, 2.5, 3.0, 5.5]):
        delta, tot = ret - mean, count + 1
        mean, var, count = mean + delta / tot, (var * count + delta**2 * count / tot) / tot, tot
        expected.append(reward / (var + 1e-8) ** 0.5)
    torch.testing.assert_close(out.flatten(), torch.tensor(expected))
    assert norm.running_return.flatten().tolist() == [5.5]
    clipped = DiscountedReturnNormalizer(gamma=0.5, clip=0.5)(r, d, time_dim=1)
    assert clipped.max().item() == 0.5


# ----------------------------------------------------------------------------- RL expert files
def _expert_file(tmp_path, obs_dim=11, act_dim=3):
    torch.manual_seed(0)
    net = GaussianPolicyNet(obs_dim, act_dim)
    loc, scale = torch.randn(obs_dim), torch.rand(obs_dim) + 0.5
    st = expert_state(net, obs_loc=loc, obs_scale=scale, action_low=-torch.ones(act_dim),
                      action_high=torch.ones(act_dim), metadata={"task": "hopper", "eval_return": 1.0})
    path = tmp_path / "expert.pt"
    torch.save(st, path)
    return path, net, loc, scale


def test_loaded_expert_actions(tmp_path):
    path, net, loc, scale = _expert_file(tmp_path)
    expert = load_rl_expert(path)
    obs = torch.randn(6, 11) * 3
    td = expert(TensorDict(observation=obs, batch_size=[6]))
    assert td["action"].shape == (6, 3)
    ref = net.mean(net.body(((obs - loc) / scale).clamp(-10, 10))).clamp(-1, 1)
    torch.testing.assert_close(td["action"], ref)
    assert expert.metadata["task"] == "hopper"
    assert not any(p.requires_grad for p in expert.parameters())


def test_load_refuses_pickled_code(tmp_path):
    path, *_ = _expert_file(tmp_path)
    st = torch.load(path, weights_only=True)
    st["metadata"]["evil"] = nn.Linear(2, 2)  # an arbitrary object -> needs unpickling code
    bad = tmp_path / "bad.pt"
    torch.save(st, bad)
    with pytest.raises(InputError, match=r"cannot load expert file .*bad\.pt: the file holds objects other than "
                                         r"tensors and plain data, which could run code; refused"):
        load_rl_expert(bad)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError):
        load_expert_state(tmp_path / "other.pt")


def test_rollout_demos_exact_pairs(tmp_path):
    path, *_ = _expert_file(tmp_path)
    expert = load_rl_expert(path)
    env = make_task_env("hopper")
    td, returns = rollout_demos(expert, env, num_pairs=150, seed=0, max_episode_steps=60)
    assert td.shape == (150,)
    assert td["observation"].shape == (150, 11) and td["action"].shape == (150, 3)
    assert td["next", "observation"].shape == (150, 11)
    ep = td["episode"]
    assert ep[0] == 0 and torch.all(ep[1:] >= ep[:-1]) and ep[-1] >= 2
    assert len(returns) >= 2
    # within an episode, next observation == following observation
    same = ep[1:] == ep[:-1]
    torch.testing.assert_close(td["next", "observation"][:-1][same], td["observation"][1:][same])
    # executed (clipped) actions
    assert td["action"].abs().max() <= 1.0


# ----------------------------------------------------------------------------- recipe smoke
def _load_recipe():
    spec = importlib.util.spec_from_file_location("train_expert", ROOT / "recipes" / "train_expert.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_train_expert_smoke_and_resume(tmp_path):
    mod = _load_recipe()
    out, ckpt = tmp_path / "hopper.pt", tmp_path / "hopper_last.pt"
    common = ["--task", "hopper", "--num-envs", "4", "--frames-per-batch", "1024", "--epochs", "2",
              "--num-minibatches", "4", "--eval-every", "2048", "--eval-episodes", "2", "--confirm-episodes", "2",
              "--out", str(out), "--ckpt", str(ckpt)]
    res = mod.main(common + ["--total-frames", "2048"])
    assert res["frames"] == 2048 and out.exists() and ckpt.exists()
    expert = load_rl_expert(out)
    assert expert.metadata["frames"] == 2048 and expert.metadata["task"] == "hopper"
    a = expert(TensorDict(observation=torch.zeros(2, 11), batch_size=[2]))["action"]
    assert a.shape == (2, 3)
    st = load_expert_state(out)
    assert st["obs_loc"].shape == (11,) and torch.all(st["obs_scale"] > 0)
    res2 = mod.main(common + ["--total-frames", "4096", "--resume"])
    assert res2["frames"] == 4096
    rows = list(csv.DictReader(open(out.with_suffix(".log.csv"))))
    assert [int(r["frames"]) for r in rows] == [2048, 4096]
    assert build_policy(load_expert_state(out)) is not None
    # a resumable checkpoint can be exported as an expert file
    exp = tmp_path / "exported.pt"
    res3 = mod.main(["--task", "hopper", "--export-from", str(ckpt), "--out", str(exp), "--eval-episodes", "2"])
    assert res3["falls"] <= 2 and load_rl_expert(exp).metadata["frames"] == 4096


def test_make_rl_demos_writes_contract_npz(tmp_path):
    from edail_trl.data import load_demos
    from edail_trl.experts.rl import make_rl_demos

    path, *_ = _expert_file(tmp_path)
    out, stats = make_rl_demos("hopper", expert=path, num_pairs=120, seed=0, out=tmp_path / "demos.npz")
    demos = load_demos(out)
    assert demos.batch_size == (120,) and demos["observation"].shape == (120, 11)
    assert stats["pairs"] == 120 and stats["episodes"] >= 1
    done = demos["next", "done"].squeeze(-1)
    ep = demos["episode"]
    assert bool(done[:-1][ep[1:] != ep[:-1]].all())  # every episode switch follows a done
