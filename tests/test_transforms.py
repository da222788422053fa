from __future__ import annotations

import io
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import Compose, EnvBase, RewardSum, TransformedEnv
from torchrl.envs.utils import check_env_specs

from edail_trl.discriminators import MLPLogitDiscriminator
from edail_trl.exploration import ExploratorySplit
from edail_trl.transforms import AsymmetricReward

torch.set_num_threads(1)
OBS, ACT = 3, 2


class ToyEnv(EnvBase):
    """obs [3] drifting by +0.1, action [2] in [-1, 1], reward = sum(action), episodes of 3 steps."""

    def __init__(self, batch_size=(2,), max_steps=3):
        super().__init__(batch_size=batch_size)
        self.max_steps = max_steps
        bs = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded((*bs, OBS)), step=Unbounded((*bs, 1), dtype=torch.int64), shape=bs
        )
        self.action_spec = Bounded(-1, 1, (*bs, ACT))
        self.reward_spec = Unbounded((*bs, 1))

    def _reset(self, tensordict):
        bs = self.batch_size
        return TensorDict(observation=torch.randn(*bs, OBS), step=torch.zeros(*bs, 1, dtype=torch.int64),
                          batch_size=bs)

    def _step(self, tensordict):
        step = tensordict["step"] + 1
        done = step >= self.max_steps
        return TensorDict(observation=tensordict["observation"] + 0.1, step=step,
                          reward=tensordict["action"].sum(-1, keepdim=True), done=done, terminated=done,
                          batch_size=self.batch_size)

    def _set_seed(self, seed):
        torch.manual_seed(seed)


def make_disc(seed=0):
    torch.manual_seed(seed)
    return MLPLogitDiscriminator(OBS, ACT, hidden=8, depth=1)


def logit_of(disc, td):
    with torch.no_grad():
        return disc(td.select("observation", "action"))["disc_logit"]


def batch_with_logits(logits, reward=None):
    logits = torch.as_tensor(logits, dtype=torch.float32).unsqueeze(-1)
    shape = logits.shape[:-1]
    reward = torch.zeros_like(logits) if reward is None else reward
    return TensorDict(disc_logit=logits, observation=torch.arange(shape.numel(), dtype=torch.float32).reshape(
        *shape, 1).expand(*shape, OBS).clone(), action=torch.zeros(*shape, ACT),
        next=TensorDict(reward=reward, done=torch.zeros(*shape, 1, dtype=torch.bool), batch_size=shape),
        batch_size=shape)


# ---- AsymmetricReward -------------------------------------------------------------------------------------------

def test_reward_is_logit_plus_bias_and_env_reward_is_kept():
    env_r = torch.tensor([[1.0], [2.0], [3.0]])
    batch = batch_with_logits([-1e4, 0.3, 1e4], reward=env_r.clone())
    out = AsymmetricReward(0.4)(batch)
    assert torch.equal(out["next", "reward"], batch["disc_logit"] + 0.4)
    assert torch.isfinite(out["next", "reward"]).all()
    assert torch.equal(out["next", "env_reward"], env_r)
    out = AsymmetricReward(0.4)(out)  # applied again: the env reward is not overwritten
    assert torch.equal(out["next", "env_reward"], env_r)
    custom = AsymmetricReward(3.0, reward_key=("next", "il_reward"), env_reward_key=None)(batch_with_logits([0.0]))
    assert custom["next", "il_reward"].item() == 3.0 and ("next", "env_reward") not in custom.keys(True)


def test_reward_runs_the_discriminator_once_when_no_logit():
    disc = make_disc()
    calls = []
    disc.register_forward_hook(lambda *args: calls.append(1))
    batch = batch_with_logits([0.0, 1.0]).exclude("disc_logit")
    batch["observation"] = torch.randn(2, OBS)
    out = Compose(AsymmetricReward(0.4, discriminator=disc), ExploratorySplit(discriminator=disc))(batch)
    assert len(calls) == 1  # the split reuses the written logit
    assert torch.allclose(out["disc_logit"], logit_of(disc, batch))
    assert not out["disc_logit"].requires_grad
    assert torch.equal(out["next", "reward"], out["disc_logit"] + 0.4)


def reference_normalisation(r, done, gamma=0.99, start="first_reward"):
    """The reference's loop: running discounted return per env, started at the first reward (so its first value
    is (1 + gamma) r_0; ``start="zero"``: at 0, the recipes' default), RunningMeanStd (count 1e-4), r / std."""
    mean, var, count = 0.0, 1.0, 1e-4
    ret = r[:, 0].double().clone() if start == "first_reward" else torch.zeros(r.shape[0], dtype=torch.float64)
    out = torch.empty_like(r, dtype=torch.float64)
    for t in range(r.shape[1]):
        ret = ret * gamma + r[:, t].double()
        b_mean, b_var, b_count = ret.mean().item(), ret.var(unbiased=False).item(), r.shape[0]
        delta, tot = b_mean - mean, count + b_count
        mean, var = mean + delta * b_count / tot, (var * count + b_var * b_count + delta ** 2 * count * b_count / tot) / tot
        count = tot
        out[:, t] = r[:, t] / math.sqrt(var + 1e-8)
        ret = ret * (~done[:, t]).double()
    return out


def test_return_normalisation_matches_the_reference_loop():
    logits = torch.tensor([[0.5, -1.0, 2.0, 0.1, 0.3, -0.2], [1.5, 0.2, -0.3, 0.0, 0.7, 1.1]])
    done = torch.tensor([[False, True, False, False, False, True], [False, False, False, True, False, False]])
    batch = batch_with_logits(logits)
    batch["next", "done"] = done.unsqueeze(-1)
    expected = reference_normalisation(logits + 0.4, done)
    t = AsymmetricReward(0.4, normalize_returns=True)
    out = t(batch.clone())
    assert torch.allclose(out["next", "reward"].squeeze(-1).double(), expected, atol=1e-6)
    # the running return carries over between batches: two halves == one batch
    halves = AsymmetricReward(0.4, normalize_returns=True)
    first, second = halves(batch[:, :3].clone()), halves(batch[:, 3:].clone())
    assert torch.allclose(torch.cat([first, second], 1)["next", "reward"], out["next", "reward"])
    # a 1-D batch is one env's trajectory
    single = AsymmetricReward(0.4, normalize_returns=True)(batch[0].clone())
    ref_single = reference_normalisation(logits[:1] + 0.4, done[:1])
    assert torch.allclose(single["next", "reward"].squeeze(-1).double(), ref_single[0], atol=1e-6)
    # the recipes' start, at 0
    zero = AsymmetricReward(0.4, normalize_returns=True, return_start="zero")(batch.clone())
    expected_zero = reference_normalisation(logits + 0.4, done, start="zero")
    assert torch.allclose(zero["next", "reward"].squeeze(-1).double(), expected_zero, atol=1e-6)
    assert not torch.allclose(expected_zero, expected, atol=1e-6)  # the two starts differ


def test_return_normalisation_state_dict_and_freeze():
    batch = batch_with_logits(torch.randn(2, 5))
    a = AsymmetricReward(0.4, normalize_returns=True)
    a(batch.clone())
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = AsymmetricReward(0.4, normalize_returns=True)
    na, nb = a.return_normalizer, b.return_normalizer
    assert nb.running_return.shape == (0,)
    b.load_state_dict(torch.load(buf))
    assert nb.running_return.shape == (2, 1) and torch.equal(nb.running_return, na.running_return)
    assert torch.equal(nb.return_rms.var, na.return_rms.var) and torch.equal(nb.return_rms.count, na.return_rms.count)
    nxt = batch_with_logits(torch.randn(2, 4))
    assert torch.equal(a(nxt.clone())["next", "reward"], b(nxt.clone())["next", "reward"])
    b.freeze()
    state = {k: v.clone() for k, v in b.state_dict().items()}
    frozen_out = b(nxt.clone())["next", "reward"]
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in state.items())
    assert torch.allclose(frozen_out, (nxt["disc_logit"] + 0.4) / torch.sqrt(nb.return_rms.var + 1e-8))
    b.unfreeze()(nxt.clone())
    assert not torch.equal(nb.return_rms.count, state["return_normalizer.return_rms.count"])


def test_return_normaliser_loads_a_state_dict_of_the_flat_layout():
    a = AsymmetricReward(0.4, normalize_returns=True)
    a(batch_with_logits(torch.randn(2, 5)))
    flat = {k.removeprefix("return_normalizer."): v for k, v in a.state_dict().items()}  # the earlier layout
    assert "running_return" in flat and "return_rms.count" in flat
    b = AsymmetricReward(0.4, normalize_returns=True)
    b.load_state_dict(flat)
    assert torch.equal(b.return_normalizer.running_return, a.return_normalizer.running_return)
    assert torch.equal(b.return_normalizer.return_rms.var, a.return_normalizer.return_rms.var)


def test_reward_errors():
    with pytest.raises(KeyError, match="no 'disc_logit' entry in the tensordict and no discriminator"):
        AsymmetricReward(0.4)(batch_with_logits([0.0]).exclude("disc_logit"))
    with pytest.raises(ValueError, match="reward_key must be a key under 'next'"):
        AsymmetricReward(0.4, reward_key="reward")
    batch = batch_with_logits([0.0])
    del batch["next", "done"]
    with pytest.raises(KeyError, match="needs \\('next', 'done'\\)"):
        AsymmetricReward(normalize_returns=True)(batch)


# ---- ExploratorySplit -------------------------------------------------------------------------------------------

def test_split_mask_on_crafted_logits():
    split = ExploratorySplit(tau_min=0.5, capacity=16)
    batch = batch_with_logits([-3.0, -1e-6, 0.0, 1e-6, 4.0])  # D = 0.5 exactly is included (>=)
    out = split(batch)
    assert out.batch_size == (5,) and out["exploratory"].dtype == torch.bool
    assert out["exploratory"].squeeze(-1).tolist() == [False, False, True, True, True]
    assert split.contents()["observation"][:, 0].tolist() == [2.0, 3.0, 4.0]
    assert set(split.contents().keys()) == {"observation", "action"}
    split.update_tau(0.95)
    assert split(batch_with_logits([2.0, 3.0]))["exploratory"].squeeze(-1).tolist() == [False, True]


def test_fifo_eviction_and_time_major_order():
    split = ExploratorySplit(tau_min=0.0, capacity=4)
    split(batch_with_logits([0.0] * 6))  # observations 0..5, all exploratory
    assert len(split) == split.buffer_size == 4
    assert split.contents()["observation"][:, 0].tolist() == [2.0, 3.0, 4.0, 5.0]
    split = ExploratorySplit(tau_min=0.0, capacity=4)
    for i in range(6):
        split(batch_with_logits([0.0]).apply(lambda x: x + i if x.dtype == torch.float32 else x))
    assert split.contents()["observation"][:, 0].tolist() == [2.0, 3.0, 4.0, 5.0]
    # a [n_envs=2, T=3] batch: observation ids e*3 + t, pushed step by step then env by env
    split = ExploratorySplit(tau_min=0.5, capacity=10)
    split(batch_with_logits([[1.0, -1.0, 1.0], [1.0, 1.0, -1.0]]))
    assert split.contents()["observation"][:, 0].tolist() == [0.0, 3.0, 4.0, 2.0]


def test_tau_and_sampling():
    split = ExploratorySplit()
    assert split.tau == 0.9 and split.sample(8) is None and bool(split)
    assert split.update_tau(0.5) == 0.9 and split.update_tau(0.95) == 0.95 and split.update_tau(1.2) == 1.0
    split.update_tau(torch.tensor(0.0))
    split(batch_with_logits([5.0, 6.0]))
    sample = split.sample(7)
    assert sample.batch_size == (7,) and set(sample.keys()) == {"observation", "action"}


def test_split_state_dict_round_trip():
    a = ExploratorySplit(tau_min=0.2, capacity=4)
    a(batch_with_logits([1.0] * 6))  # wrapped ring buffer
    a.update_tau(0.7)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = ExploratorySplit(tau_min=0.2, capacity=4)
    b.load_state_dict(torch.load(buf))
    assert b.tau == pytest.approx(0.7) and len(b) == 4
    assert torch.equal(a.contents()["observation"], b.contents()["observation"])
    nxt = batch_with_logits([2.0]).apply(lambda x: x + 100 if x.dtype == torch.float32 else x)
    a(nxt.clone()), b(nxt.clone())  # the same oldest pair is evicted
    assert torch.equal(a.contents()["observation"], b.contents()["observation"])
    c = ExploratorySplit(tau_min=0.2, capacity=4)
    c.load_state_dict(ExploratorySplit(tau_min=0.2, capacity=4).state_dict())  # empty buffer round-trips
    assert len(c) == 0


def test_split_support_gate_by_hand():
    """With ``support_margin``, only pairs inside the expert's per-entry box (widened by the margin) can be
    exploratory, whatever D says; the box round-trips through ``state_dict``."""
    split = ExploratorySplit(tau_min=0.5, support_margin=0.5)
    expert = torch.zeros(3, OBS)
    expert[:, 0] = torch.tensor([0.0, 1.0, 2.0])  # entry 0 spans [0, 2]; the others are 0
    split.update_support(expert)
    batch = batch_with_logits([4.0, 4.0, 4.0, -4.0])  # observation i in every entry
    batch["observation"][:, 1:] = 0.0
    batch["observation"][1, 1] = 0.6  # outside the other entries' [-0.5, 0.5]
    mask = split(batch)["exploratory"].squeeze(-1).tolist()
    # pair 0: inside; 1: entry 1 outside; 2: entry 0 = 2 inside [−0.5, 2.5]; 3: inside but D < tau
    assert mask == [True, False, True, False]
    assert split.contents()["observation"][:, 0].tolist() == [0.0, 2.0]
    restored = ExploratorySplit(tau_min=0.5, support_margin=0.5)
    restored.load_state_dict(split.state_dict())
    assert restored(batch_with_logits([4.0] * 4))["exploratory"].squeeze(-1).tolist() == [True, False, False, False]
    plain = ExploratorySplit(tau_min=0.5)  # no margin: the paper's split, no box needed
    assert plain(batch)["exploratory"].squeeze(-1).tolist() == [True, True, True, False]


def test_split_support_errors():
    with pytest.raises(ValueError, match="support_margin must be >= 0 or None, got -1.0"):
        ExploratorySplit(support_margin=-1.0)
    with pytest.raises(RuntimeError, match="call update_support\\(expert_observations\\) before splitting"):
        ExploratorySplit(support_margin=1.0)(batch_with_logits([0.0]))
    with pytest.raises(RuntimeError, match="this split has no support_margin"):
        ExploratorySplit().update_support(torch.zeros(2, OBS))


def test_split_admit_key_by_hand():
    """With ``admit_key``, a pair is exploratory only where that bool entry is True ([*B] or [*B, 1]); without
    the entry the split raises, naming the key."""
    split = ExploratorySplit(tau_min=0.5, admit_key="admissible")
    batch = batch_with_logits([4.0, 4.0, -4.0, 4.0])
    batch["admissible"] = torch.tensor([True, False, True, True])
    assert split(batch)["exploratory"].squeeze(-1).tolist() == [True, False, False, True]
    assert split.contents()["observation"][:, 0].tolist() == [0.0, 3.0]
    batch["admissible"] = torch.tensor([[False], [True], [True], [True]])
    assert split(batch)["exploratory"].squeeze(-1).tolist() == [False, True, False, True]
    with pytest.raises(KeyError, match="admit_key 'admissible' is not in the tensordict"):
        split(batch_with_logits([4.0]))


def test_split_errors():
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="capacity must be a positive int"):
            ExploratorySplit(capacity=bad)
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="tau_min must be in \\[0, 1\\]"):
            ExploratorySplit(tau_min=bad)
    with pytest.raises(KeyError, match="no 'disc_logit' entry"):
        ExploratorySplit()(batch_with_logits([0.0]).exclude("disc_logit"))
    with pytest.raises(KeyError, match="keys \\['action'\\] to store are not in the tensordict"):
        ExploratorySplit()(batch_with_logits([0.0]).exclude("action"))


# ---- the three modes ---------------------------------------------------------------------------------------------

def check_transition_outputs(data, disc, split, bias=0.4, tau=0.5):
    logits = logit_of(disc, data)  # D of (s_t, a_t), from the root
    assert torch.allclose(data["next", "reward"], logits + bias, atol=1e-6)
    assert torch.allclose(data["next", "env_reward"], data["action"].sum(-1, keepdim=True))
    mask = torch.sigmoid(logits) >= tau
    assert torch.equal(data["next", "exploratory"], mask)
    return mask


@pytest.mark.parametrize("batch_size", [(), (2,)])
def test_mode_a_each_transform_alone_passes_check_env_specs(batch_size):
    disc = make_disc()
    for transform in (AsymmetricReward(0.4, discriminator=disc, normalize_returns=True),
                      ExploratorySplit(discriminator=disc, tau_min=0.5)):
        env = TransformedEnv(ToyEnv(batch_size=batch_size), transform)
        check_env_specs(env)
        data = env.rollout(4, break_when_any_done=False)
        key = "reward" if isinstance(transform, AsymmetricReward) else "exploratory"
        assert data["next", key].shape == (*batch_size, 4, 1)


def test_mode_a_transformed_env_and_collector():
    disc = make_disc()
    calls = []
    disc.register_forward_hook(lambda *args: calls.append(1))
    split = ExploratorySplit(discriminator=disc, tau_min=0.5, capacity=1000)
    env = TransformedEnv(ToyEnv(), Compose(RewardSum(), AsymmetricReward(0.4, discriminator=disc), split))
    check_env_specs(env)
    assert set(env.reward_keys) == {"reward", "env_reward", "exploratory"}
    split.buffer.empty()
    calls.clear()
    data = env.rollout(7, break_when_any_done=False)
    assert len(calls) == 7  # D once per step, shared by the two transforms
    mask = check_transition_outputs(data, disc, split)
    # the episode return (RewardSum placed first) sums the env reward
    assert torch.allclose(data["next", "episode_reward"][:, 0], data["next", "env_reward"][:, 0])
    expected = data.select("observation", "action").transpose(0, 1)[mask.transpose(0, 1).squeeze(-1)]
    assert torch.equal(split.contents()["observation"], expected["observation"])
    assert "exploratory" not in data.keys() and "disc_logit" not in data.keys()  # never at the root
    collector = Collector(env, None, frames_per_batch=8, total_frames=8, auto_register_policy_transforms=False)
    for batch in collector:
        assert batch.batch_size == (2, 4)
        check_transition_outputs(batch, disc, split)
    collector.shutdown()


def test_mode_a_normalised_rewards_equal_batch_mode():
    disc = make_disc()
    env = TransformedEnv(ToyEnv(), AsymmetricReward(0.4, discriminator=disc, normalize_returns=True))
    check_env_specs(env)
    env.transform.load_state_dict(AsymmetricReward(0.4, discriminator=disc, normalize_returns=True).state_dict())
    data = env.rollout(8, break_when_any_done=False)
    assert env.transform.return_normalizer.return_rms.count > 8  # statistics update inside the env (eval mode there)
    replay = data.clone()
    replay["next", "reward"] = replay["next", "env_reward"]
    del replay["next", "env_reward"]
    out = AsymmetricReward(0.4, discriminator=disc, normalize_returns=True)(replay)
    assert torch.allclose(out["next", "reward"], data["next", "reward"], atol=1e-6)


def test_mode_b_collector_postproc():
    disc = make_disc()
    split = ExploratorySplit(discriminator=disc, tau_min=0.5)
    post = Compose(AsymmetricReward(0.4, discriminator=disc), split)
    collector = Collector(TransformedEnv(ToyEnv(), RewardSum()), None, frames_per_batch=8, total_frames=8,
                          postproc=post, auto_register_policy_transforms=False)
    for batch in collector:
        logits = logit_of(disc, batch)
        assert torch.allclose(batch["disc_logit"], logits)
        assert torch.allclose(batch["next", "reward"], logits + 0.4)
        assert torch.allclose(batch["next", "env_reward"], batch["action"].sum(-1, keepdim=True))
        assert torch.equal(batch["exploratory"], torch.sigmoid(logits) >= 0.5)
        assert len(split) == int(batch["exploratory"].sum())
    collector.shutdown()


def test_mode_c_replay_buffer():
    disc = make_disc()
    data = TransformedEnv(ToyEnv(), RewardSum()).rollout(6, break_when_any_done=False).reshape(-1)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(64), transform=AsymmetricReward(0.4, discriminator=disc))
    rb.extend(data)
    sample = rb.sample(16)
    assert torch.allclose(sample["next", "reward"], logit_of(disc, sample) + 0.4)
    assert torch.allclose(sample["next", "env_reward"], sample["action"].sum(-1, keepdim=True))
    assert ("next", "env_reward") not in rb.storage[:].keys(True)  # computed at sample time only
    split = ExploratorySplit(discriminator=disc, tau_min=0.5)
    rb.append_transform(split)
    sample = rb.sample(16)
    assert torch.equal(sample["exploratory"], torch.sigmoid(sample["disc_logit"]) >= 0.5)
    assert len(split) == int(sample["exploratory"].sum())


# ---- reward maps (GAIL / DiffAIL use -log(1 - D); EDAIL / DRAIL the asymmetric logit + b) ------------------------

@pytest.mark.parametrize("name, expected", [
    ("gail", lambda l: -torch.log1p(-torch.sigmoid(l))),          # -log(1 - D)
    ("log_d", lambda l: torch.log(torch.sigmoid(l))),              # log D
    ("airl", lambda l: l),                                         # log D - log(1 - D)
])
def test_reward_map_names_match_their_formulas(name, expected):
    logits = torch.tensor([-3.0, -0.5, 0.0, 0.7, 4.0])
    out = AsymmetricReward(reward_map=name)(batch_with_logits(logits))
    assert torch.allclose(out["next", "reward"].squeeze(-1), expected(logits), atol=1e-6)
    assert torch.equal(out["next", "env_reward"], torch.zeros(5, 1))


def test_reward_map_default_is_asymmetric_and_gail_stays_finite():
    logits = torch.tensor([-1e4, 0.3, 1e4])
    default = AsymmetricReward(0.4)(batch_with_logits(logits))["next", "reward"]
    named = AsymmetricReward(0.4, reward_map="asymmetric")(batch_with_logits(logits))["next", "reward"]
    assert torch.equal(default, named) and torch.equal(default.squeeze(-1), logits + 0.4)
    gail = AsymmetricReward(reward_map="gail")(batch_with_logits(logits))["next", "reward"].squeeze(-1)
    assert torch.isfinite(gail).all() and (gail >= 0).all()
    assert gail[0] == 0.0 and gail[2] == 1e4  # softplus saturates exactly, no 1e-20 cap
    custom = AsymmetricReward(reward_map=lambda l: 2 * l)(batch_with_logits(logits))["next", "reward"]
    assert torch.equal(custom.squeeze(-1), 2 * logits)
    assert "reward_map='gail'" in repr(AsymmetricReward(reward_map="gail"))


def test_reward_map_with_return_normalisation_and_in_an_env():
    logits = torch.tensor([[0.5, -1.0, 2.0, 0.1], [1.5, 0.2, -0.3, 0.0]])
    done = torch.tensor([[False, True, False, False], [False, False, True, False]])
    batch = batch_with_logits(logits)
    batch["next", "done"] = done.unsqueeze(-1)
    out = AsymmetricReward(reward_map="gail", normalize_returns=True)(batch)
    expected = reference_normalisation(torch.nn.functional.softplus(logits), done)
    assert torch.allclose(out["next", "reward"].squeeze(-1).double(), expected, atol=1e-6)
    disc = make_disc()
    env = TransformedEnv(ToyEnv(), Compose(RewardSum(), AsymmetricReward(reward_map="gail", discriminator=disc)))
    td = env.rollout(3)
    logit = logit_of(disc, td)
    assert torch.allclose(td["next", "reward"], torch.nn.functional.softplus(logit), atol=1e-6)


def test_reward_map_errors():
    with pytest.raises(ValueError, match="unknown reward_map 'wgan'"):
        AsymmetricReward(reward_map="wgan")
    with pytest.raises(ValueError, match="only used by reward_map='asymmetric'"):
        AsymmetricReward(0.4, reward_map="gail")
    with pytest.raises(TypeError, match="name or a callable"):
        AsymmetricReward(reward_map=3)


def test_exploratory_split_restored_with_contents_can_sample() -> None:
    import torch
    from tensordict import TensorDict
    from edail_trl.exploration import ExploratorySplit

    split = ExploratorySplit(tau_min=0.5, capacity=8)
    td = TensorDict(observation=torch.randn(6, 3), action=torch.randn(6, 2), disc_logit=torch.full((6, 1), 5.0),
                    batch_size=[6])
    split(td)
    restored = ExploratorySplit(tau_min=0.5, capacity=8)
    restored.load_state_dict(split.state_dict())
    assert len(restored) == 6
    sample = restored.sample(4)
    assert sample["observation"].shape == (4, 3)
    assert torch.equal(restored.contents()["observation"], split.contents()["observation"])
