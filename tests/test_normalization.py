"""StableVecNorm: VecNormV2's numbers (in float32), without the NaN scale of a constant feature, and float64
statistics that keep the variance of a feature far from 0."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import GymEnv, TransformedEnv, VecNormV2

import edail_trl.discriminators as discriminators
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


def test_normalize_observation_is_still_importable_from_discriminators():
    assert discriminators.normalize_observation is normalize_observation
