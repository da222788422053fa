"""StableVecNorm: VecNormV2's numbers, without the NaN scale of a constant feature."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs import GymEnv, TransformedEnv, VecNormV2

from edail_trl.normalization import StableVecNorm


def _env(norm_cls, seed=0):
    env = TransformedEnv(GymEnv("Pendulum-v1"), norm_cls(in_keys=["observation"], reduce_batch_dims=True))
    env.set_seed(seed)
    return env


def _poison(vecnorm) -> None:
    """E[x²] of feature 0 a hair below E[x]²: what float32 rounding of a constant feature's EMA gives."""
    loc = vecnorm._loc["observation"]
    vecnorm._var["observation"][0] = loc[0] ** 2 - 1e-7


def test_same_numbers_and_state_as_vecnormv2():
    torch.manual_seed(0)
    ref, new = _env(VecNormV2), _env(StableVecNorm)
    actions = torch.rand(50, 1) * 4 - 2
    tds = []
    for env in (ref, new):
        td = env.reset()
        rows = []
        for a in actions:
            td = env.step(td.set("action", a))
            rows.append(td["next", "observation"].clone())
            td = td["next"]
        tds.append(torch.stack(rows))
    assert torch.equal(tds[0], tds[1])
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
