"""StableVecNorm: VecNormV2's numbers (in float32), without the NaN scale of a constant feature, and float64
statistics that keep the variance of a feature far from 0."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import GymEnv, TransformedEnv, VecNormV2

from edail_trl.normalization import StableVecNorm, denormalize_observation, normalize_observation


def _env(norm_cls, seed=0, **kwargs):
    env = TransformedEnv(GymEnv("Pendulum-v1"), norm_cls(in_keys=["observation"], reduce_batch_dims=True, **kwargs))
    env.set_seed(seed)
    return env


def _poison(vecnorm) -> None:
    """E[x²] of feature 0 a hair below E[x]²: what float32 rounding of a constant feature's EMA gives."""
    loc = vecnorm._loc["observation"]
    vecnorm._var["observation"][0] = loc[0] ** 2 - 1e-7


def _rollout(env, actions):
    td, rows = env.reset(), []
    for a in actions:
        td = env.step(td.set("action", a))
        rows.append(td["next", "observation"].clone())
        td = td["next"]
    return torch.stack(rows)


def test_float32_stats_give_the_same_numbers_and_state_as_vecnormv2():
    torch.manual_seed(0)
    ref, new = _env(VecNormV2), _env(StableVecNorm, stats_dtype=torch.float32)
    actions = torch.rand(50, 1) * 4 - 2
    assert torch.equal(_rollout(ref, actions), _rollout(new, actions))
    sd_ref, sd_new = ref.transform.state_dict(), new.transform.state_dict()
    assert sd_ref.keys() == sd_new.keys()
    for k in sd_ref["_extra_state"]:
        assert torch.equal(torch.as_tensor(sd_ref["_extra_state"][k]), torch.as_tensor(sd_new["_extra_state"][k]))
    assert torch.equal(ref.transform.scale["observation"], new.transform.scale["observation"])
    assert torch.equal(ref.transform.loc["observation"], new.transform.loc["observation"])


@pytest.mark.parametrize("decay", [0.9999, 1.0])
def test_constant_feature_rounding_gives_finite_scale_and_observations(decay):
    new = TransformedEnv(GymEnv("Pendulum-v1"), StableVecNorm(in_keys=["observation"], decay=decay,
                                                             reduce_batch_dims=True))
    ref = TransformedEnv(GymEnv("Pendulum-v1"), VecNormV2(in_keys=["observation"], decay=decay,
                                                         reduce_batch_dims=True))
    for env in (ref, new):
        env.set_seed(0)
        td = env.reset()
        for _ in range(5):
            td = env.step(td.set("action", torch.zeros(1)))["next"]
        _poison(env.transform)
        env.transform.freeze()  # normalise the next step with the poisoned statistics as they are
    # the bug being guarded against: VecNormV2's scale and its normalised observation turn NaN
    assert torch.isnan(ref.transform.scale["observation"][0])
    td_ref = ref.step(ref.reset().set("action", torch.zeros(1)))
    assert torch.isnan(td_ref["next", "observation"][0])
    # StableVecNorm: scale = eps for that feature, observation finite
    scale = new.transform.scale["observation"]
    assert torch.isfinite(scale).all() and scale[0] == new.transform.eps
    td_new = new.step(new.reset().set("action", torch.zeros(1)))
    assert torch.isfinite(td_new["next", "observation"]).all()
    ref.close()
    new.close()


def test_float64_stats_observations_stay_float32_and_match_vecnormv2():
    torch.manual_seed(0)
    ref, new = _env(VecNormV2), _env(StableVecNorm)
    actions = torch.rand(50, 1) * 4 - 2
    obs_ref, obs_new = _rollout(ref, actions), _rollout(new, actions)
    assert obs_new.dtype == torch.float32
    assert new.transform._loc["observation"].dtype == torch.float64
    assert new.transform._var["observation"].dtype == torch.float64
    torch.testing.assert_close(obs_new, obs_ref, rtol=1e-4, atol=1e-5)
    # a float32 state dict (an older checkpoint, or VecNormV2's) loads and is converted to float64
    new.transform.load_state_dict(ref.transform.state_dict())
    assert new.transform._loc["observation"].dtype == torch.float64
    torch.testing.assert_close(new.transform._loc["observation"], ref.transform._loc["observation"].double())
    _rollout(new, actions[:3])  # and keeps updating
    ref.close()
    new.close()


def test_float64_stats_keep_an_update_that_float32_rounds_away():
    """One count-based update at 4M frames of a feature near 1.36 (FetchPush's goal x), by hand: the step of
    E[x] is 8 / (4e6 + 8) * (1.40 - 1.3632) = 7.36e-8, under one float32 ulp of 1.3632 (1.19e-7)."""
    loc0, true_var, count0, x = 1.3632, 8.33e-4, 4_000_000, 1.40
    steps = {}
    for dtype in (torch.float32, torch.float64):
        vn = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True, stats_dtype=dtype)
        vn._maybe_stateful_init(TensorDict(observation=torch.zeros(8, 1), batch_size=[8]))
        vn._loc["observation"].fill_(loc0)
        vn._var["observation"].fill_(loc0 ** 2 + true_var)
        vn._count["observation"].fill_(count0)
        before = vn._loc["observation"].double().clone()
        vn._stateful_update(TensorDict(observation=torch.full((8, 1), x), batch_size=[8]))
        steps[dtype] = (vn._loc["observation"].double() - before).item()
    by_hand = 8 / (count0 + 8) * (torch.tensor(x, dtype=torch.float32).double().item() - loc0)
    assert steps[torch.float64] == pytest.approx(by_hand, rel=1e-6)
    assert abs(steps[torch.float32] / by_hand - 1) > 0.3  # float32 rounds the step to 0 or 1 ulp


def test_shared_statistics_of_another_dtype_are_refused():
    stats = TensorDict(loc=TensorDict(observation=torch.zeros(3)), var=TensorDict(observation=torch.zeros(3)),
                       count=TensorDict(observation=torch.zeros((), dtype=torch.int64)))
    with pytest.raises(ValueError, match="shared statistics are .*float32.*expected torch.float64"):
        StableVecNorm(in_keys=["observation"], reduce_batch_dims=True, shared_data=stats)
    with pytest.raises(ValueError, match="stats_dtype must be a floating dtype"):
        StableVecNorm(in_keys=["observation"], stats_dtype=torch.int64)


def _obs(n, dim=3):
    return TensorDict(observation=torch.randn(n, dim), batch_size=[n])


def _vecnorm(samples):
    vn = VecNormV2(in_keys=["observation"], decay=0.9, reduce_batch_dims=True)
    for s in samples:
        vn._step(TensorDict(), TensorDict(observation=s, batch_size=[s.shape[0]]))
    return vn


def test_normalize_observation_matches_the_env_normaliser():
    torch.manual_seed(0)
    vn = _vecnorm([torch.randn(4, 3) * 2 + 1 for _ in range(5)])
    raw = torch.randn(6, 3)
    expert = TensorDict(observation=raw, action=torch.randn(6, 2), next=TensorDict(observation=raw + 1,
                                                                                 batch_size=[6]), batch_size=[6])
    out = normalize_observation(expert, vn)
    vn.freeze()  # the env's own normalisation of the same data, without a stats update
    env_normed = vn._step(TensorDict(), TensorDict(observation=raw.clone(), batch_size=[6]))["observation"]
    assert torch.allclose(out["observation"], env_normed, atol=1e-6)
    assert torch.allclose(out["next", "observation"], (raw + 1 - vn.loc["observation"]) / vn.scale["observation"])
    assert torch.equal(expert["observation"], raw) and torch.equal(out["action"], expert["action"])
    clipped = normalize_observation(TensorDict(observation=raw * 100, batch_size=[6]), vn, clip=2.0)
    assert clipped["observation"].abs().max() <= 2.0


def test_normalize_observation_is_bit_identical_to_a_float64_count_based_env_normaliser():
    """The recipes' normaliser (StableVecNorm, float64 statistics, decay 1): expert data and the env's observations
    of the same state are normalised in the same precision, so they agree exactly, not to float32 rounding."""
    torch.manual_seed(0)
    vn = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True)
    for _ in range(5):
        vn._step(TensorDict(), TensorDict(observation=torch.randn(4, 3) * 0.03 + 1.36, batch_size=[4]))
    raw = torch.randn(6, 3) * 0.03 + 1.36
    out = normalize_observation(TensorDict(observation=raw, batch_size=[6]), vn)
    vn.freeze()
    env_normed = vn._step(TensorDict(), TensorDict(observation=raw.clone(), batch_size=[6]))["observation"]
    assert out["observation"].dtype == torch.float32
    assert torch.equal(out["observation"], env_normed)


def test_normalize_observation_errors():
    with pytest.raises(RuntimeError, match="no statistics yet"):
        normalize_observation(_obs(2), VecNormV2(in_keys=["observation"]))
    vn = _vecnorm([torch.randn(4, 3)])
    with pytest.raises(KeyError, match="none of the VecNormV2 keys"):
        normalize_observation(TensorDict(obs=torch.randn(2, 3), batch_size=[2]), vn)
    per_env = VecNormV2(in_keys=["observation"], reduce_batch_dims=False)
    per_env._step(TensorDict(), TensorDict(observation=torch.randn(4, 3), batch_size=[4]))
    with pytest.raises(ValueError, match="reduce_batch_dims=True"):
        normalize_observation(_obs(2), per_env)


def test_denormalize_observation_inverts_normalize_observation():
    """Raw -> normalised -> raw gives the raw values back (root and "next"), in the input's dtype; a clipped entry
    comes back at the clip's edge ``loc +- clip * scale``."""
    torch.manual_seed(0)
    vn = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True)
    for _ in range(5):
        vn._step(TensorDict(), TensorDict(observation=torch.randn(4, 3) * 0.03 + 1.36, batch_size=[4]))
    raw = torch.randn(6, 3) * 0.03 + 1.36
    raw[0, 0] = 100.0  # far outside: clipped at +10
    td = TensorDict(observation=raw, next=TensorDict(observation=raw + 0.01, batch_size=[6]), batch_size=[6])
    back = denormalize_observation(normalize_observation(td, vn, clip=10.0), vn)
    loc, scale = vn.loc["observation"], vn.scale["observation"]
    assert back["observation"].dtype == torch.float32
    assert torch.allclose(back["observation"][1:], raw[1:], atol=1e-6)
    assert torch.allclose(back["next", "observation"][1:], raw[1:] + 0.01, atol=1e-6)
    assert back["observation"][0, 0].item() == pytest.approx((loc[0] + 10.0 * scale[0]).item(), abs=1e-6)
    z = torch.tensor([[0.0, 1.0, -1.0]])  # hand-computed: loc, loc + scale, loc - scale
    out = denormalize_observation(TensorDict(observation=z, batch_size=[1]), vn)["observation"][0]
    assert torch.allclose(out.double(), torch.stack([loc[0], loc[1] + scale[1], loc[2] - scale[2]]), atol=1e-6)


def test_denormalize_observation_reads_out_keys_and_writes_in_keys():
    vn = VecNormV2(in_keys=["observation"], out_keys=["observation_norm"], decay=0.9, reduce_batch_dims=True)
    vn._step(TensorDict(), TensorDict(observation=torch.tensor([[1.0], [3.0]]), batch_size=[2]))
    out = denormalize_observation(TensorDict(observation_norm=torch.tensor([[0.0]]), batch_size=[1]), vn)
    assert torch.allclose(out["observation"], vn.loc["observation"]) and "observation_norm" in out.keys()
    with pytest.raises(KeyError, match=r"denormalize_observation: none of the VecNormV2 keys \['observation_norm'\]"):
        denormalize_observation(_obs(1, 1), vn)
    with pytest.raises(RuntimeError, match="denormalize_observation: the VecNormV2 has no statistics yet"):
        denormalize_observation(_obs(1, 1), VecNormV2(in_keys=["observation"]))


# ---- what the normaliser counts, and its scale rule ------------------------------------------------------------

class _Scripted(gym.Env):
    """1-d observations: env ``i`` (its seed mod 2) starts its k-th episode at ``100 i + 10 k`` and adds 1 per step;
    env 0's episodes last 1 step, env 1's 3."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.index, self.episodes, self.t, self.x = 0, 0, 0, 0.0

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.index, self.episodes = seed % 2, 0
        self.t, self.x = 0, 100.0 * self.index + 10.0 * self.episodes
        return np.array([self.x], np.float32), {"success": np.array([False])}

    def step(self, action):
        self.t += 1
        self.x += 1.0
        done = self.t >= (1 if self.index == 0 else 3)
        self.episodes += done
        return np.array([self.x], np.float32), 0.0, done, False, {"success": np.array([False])}


# Rows each normaliser has counted after the first reset and after each of 3 steps of the 2 scripted envs (env 0
# ends at every step; env 1 at step 3, so step 3 resets both).
_EVERY_CALL_ROWS = [[0, 100],
                    [1, 101, 10, 101],    # step: env 0's terminal 1 and env 1's 101; reset of env 0: 10, 101 again
                    [11, 102, 20, 102],
                    [21, 103, 30, 110]]   # both terminal (21, 103), then both reset (30, 110)
_PER_ENV_STEP_ROWS = [[0, 100],
                      [10, 101],          # env 0's reset observation in place of its terminal 1
                      [20, 102],
                      [30, 110]]


def _scripted_env(counting: str):
    from edail_trl.envs._torchrl import wrap_gym

    env = wrap_gym(_Scripted, num_envs=2, seed=0)  # as make_env builds a task's vector env
    return env.append_transform(StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True,
                                              counting=counting))


def _stats(vn) -> tuple[int, float, float]:
    return int(vn._count["observation"]), vn.loc["observation"].item(), vn.scale["observation"].item() ** 2


def _expected(rows_per_step: list[list[int]]) -> list[tuple[int, float, float]]:
    out, seen = [], []
    for rows in rows_per_step:
        seen += rows
        out.append((len(seen), float(np.mean(seen)), float(np.var(seen))))
    return out


def _check(stats, expected) -> None:
    assert [s[0] for s in stats] == [e[0] for e in expected]
    # float32 count-based weights (n / count in VecNormV2): a few 1e-8 of relative error
    assert [s[1:] for s in stats] == [pytest.approx(e[1:], rel=1e-6) for e in expected]


@pytest.mark.parametrize("counting, rows", [("every_call", _EVERY_CALL_ROWS), ("per_env_step", _PER_ENV_STEP_ROWS)])
def test_counting_of_a_two_env_stream_with_partial_resets_in_env_mode(counting, rows):
    env = _scripted_env(counting)
    vn = env.transform[-1]
    td = env.reset()
    stats = [_stats(vn)]
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td.set("action", torch.zeros(2, 1)))
        stats.append(_stats(vn))
    env.close()
    expected = _expected(rows)
    _check(stats, expected)
    # hand-computed: every_call 2, 6, 10, 14 rows with means 50, 313/6, 548/10, 812/14; per_env_step 2, 4, 6, 8
    # rows with means 50, 211/4, 333/6, 473/8 and, after the first step, E[x²] - E[x]² = 20301/4 - 52.75²
    means = {"every_call": [50, 313 / 6, 548 / 10, 812 / 14], "per_env_step": [50, 211 / 4, 333 / 6, 473 / 8]}
    assert [e[1] for e in expected] == pytest.approx(means[counting], rel=1e-12)
    if counting == "per_env_step":
        assert expected[1][2] == pytest.approx(20301 / 4 - 52.75 ** 2, rel=1e-12)


@pytest.mark.parametrize("counting, rows", [("every_call", _EVERY_CALL_ROWS), ("per_env_step", _PER_ENV_STEP_ROWS)])
def test_counting_in_the_collector_as_the_recipes_build_it(counting, rows):
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector

    env = _scripted_env(counting)
    policy = TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 1), ["observation"], ["action"])
    collector = Collector(env, policy, frames_per_batch=6, total_frames=-1, auto_register_policy_transforms=False)
    try:
        batch = next(iter(collector))  # 3 steps of the 2 envs
        stats = _stats(env.transform[-1])
    finally:
        collector.shutdown()
    _check([stats], _expected(rows)[-1:])
    if counting == "per_env_step":  # the reset observation of env 0 at step 1, normalised with all 4 rows
        z = (10.0 - 52.75) / math.sqrt(20301 / 4 - 52.75 ** 2)
        assert batch["observation"][0, 1, 0].item() == pytest.approx(z, rel=1e-5)


def test_per_env_step_counts_no_row_of_a_step_where_every_env_is_done():
    vn = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True, counting="per_env_step")
    vn._step(TensorDict(), TensorDict(observation=torch.tensor([[1.0], [3.0]]), batch_size=[2]))
    done = TensorDict(observation=torch.tensor([[7.0], [9.0]]), done=torch.ones(2, 1, dtype=torch.bool),
                      batch_size=[2])
    out = vn._step(TensorDict(), done)
    assert _stats(vn)[:2] == (2, 2.0)
    assert out["observation"].flatten().tolist() == pytest.approx([5.0, 7.0])  # still normalised: (x - 2) / 1


def test_counting_options_are_checked():
    with pytest.raises(ValueError, match="counting='per_env_step' selects rows of the batch, which needs one set "
                                         r"of statistics for all envs \(reduce_batch_dims=True\)"):
        StableVecNorm(in_keys=["observation"], counting="per_env_step")
    with pytest.raises(ValueError, match="counting must be one of every_call, per_env_step; got 'once'"):
        StableVecNorm(in_keys=["observation"], reduce_batch_dims=True, counting="once")
    with pytest.raises(ValueError, match="scale_rule must be one of clamp, add_eps; got 'hypot'"):
        StableVecNorm(in_keys=["observation"], reduce_batch_dims=True, scale_rule="hypot")


def _with_stats(scale_rule: str, loc, mean_sq) -> StableVecNorm:
    vn = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True, scale_rule=scale_rule)
    vn._maybe_stateful_init(TensorDict(observation=torch.zeros(len(loc)), batch_size=[]))
    vn._loc["observation"].copy_(torch.tensor(loc, dtype=torch.float64))
    vn._var["observation"].copy_(torch.tensor(mean_sq, dtype=torch.float64))
    vn._count["observation"].fill_(1000)
    return vn.freeze()


def test_scale_rules_by_hand_on_a_feature_with_std_1e_5_and_one_with_std_1():
    """Feature 0: mean 0.5, std 1e-5 (E[x²] = 0.25 + 1e-10); feature 1: mean 2, std 1 (E[x²] = 5). 'clamp' scales
    by max(std, 1e-4) = (1e-4, 1); 'add_eps' by sqrt(std² + 1e-8) = (1.00499e-4, 1.000000005)."""
    loc, mean_sq = [0.5, 2.0], [0.25 + 1e-10, 5.0]
    x = torch.tensor([0.5 + 3e-5, 3.0])  # float32, as the env's observations
    expected = {"clamp": [1e-4, 1.0], "add_eps": [math.sqrt(1e-10 + 1e-8), math.sqrt(1.0 + 1e-8)]}
    for rule, scale in expected.items():
        vn = _with_stats(rule, loc, mean_sq)
        assert vn.scale["observation"].tolist() == pytest.approx(scale, rel=1e-5)
        z = (x.double() - torch.tensor(loc, dtype=torch.float64)) / torch.tensor(scale, dtype=torch.float64)
        env_side = vn._step(TensorDict(), TensorDict(observation=x, batch_size=[]))["observation"]
        assert env_side.dtype == torch.float32 and env_side.tolist() == pytest.approx(z.tolist(), rel=1e-5)
        # the expert batches are normalised with the same rule, bit for bit as the env's observations
        expert = normalize_observation(TensorDict(observation=x, batch_size=[]), vn)["observation"]
        assert torch.equal(expert, env_side)
    assert expected["add_eps"][0] == pytest.approx(1.00499e-4, rel=1e-5)  # 0.5 % above the clamp's 1e-4


def test_add_eps_renames_to_out_keys_like_vecnormv2():
    vn = StableVecNorm(in_keys=["observation"], out_keys=["observation_norm"], decay=1.0, reduce_batch_dims=True,
                       scale_rule="add_eps")
    out = vn._step(TensorDict(), TensorDict(observation=torch.tensor([[1.0], [3.0]]), batch_size=[2]))
    by_hand = 1 / math.sqrt(1 + 1e-8)  # mean 2, var 1
    assert out["observation_norm"].flatten().tolist() == pytest.approx([-by_hand, by_hand], rel=1e-7)
    assert out["observation"].flatten().tolist() == [1.0, 3.0]
