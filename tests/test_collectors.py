"""The multi-process collectors against the in-process one (``--collector``; docs/benchmarks.md).

What is the same: the batch layout (``[num_envs, T]``, workers concatenated along the env dim), the frame
count, every env starting from a reset, and one set of observation statistics that every worker's frames
update and the main process reads. What differs, as docs/benchmarks.md says: the envs are seeded per worker
(TorchRL chains a seed through the workers), so the episodes are not the in-process collector's, and a
stochastic policy draws its actions from each worker's own RNG stream; the multi-process runs are therefore
not bit-reproducible (``async`` also lags the policy by up to one batch).
"""
from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from edail_common import build
from edail_common.config import Config, apply_preset

pytestmark = pytest.mark.timeout(300)  # starts worker processes


def _first_batch(cfg: Config, policy: TensorDictModule):
    train_env, vecnorm, eval_env, _ = build.make_envs(cfg)
    eval_env.close()
    collector = build.make_collector(cfg, train_env, policy, vecnorm)
    try:
        build.reseed_collector(cfg, collector, cfg.seed, running=False)  # as train() starts
        batch = next(iter(collector)).clone()
        stats = {k: v.clone() for k, v in vecnorm.state_dict()["_extra_state"].items() if torch.is_tensor(v)}
    finally:
        build.close_collector(collector)
    return batch, stats


def test_multisync_batch_against_the_in_process_batch() -> None:
    cfg = apply_preset(Config.from_flat(task="maze2d", seed=3), "smoke").replace(
        num_envs=4, frames_per_batch=64, collector_workers=2, eval_episodes=1, logger="none")
    torch.manual_seed(0)
    policy = TensorDictModule(nn.Sequential(nn.Linear(6, 2), nn.Tanh()), in_keys=["observation"],
                              out_keys=["action"])  # deterministic: any difference comes from the envs
    sync, sync_stats = _first_batch(cfg.replace(collector="sync"), policy)
    multi, multi_stats = _first_batch(cfg.replace(collector="multisync"), policy)
    # the same: layout, keys, fresh episodes, and statistics that saw every worker's frames
    assert sync.batch_size == multi.batch_size == (4, 16)
    assert set(multi.keys(True, True)) == set(sync.keys(True, True))
    assert bool((multi["step_count"][:, 0] == 0).all()) and bool((sync["step_count"][:, 0] == 0).all())
    # 64 steps + at least one reset of each env; each worker updates the shared statistics with only its own
    # 2 envs, so a count this high means both workers' frames reached the main process
    assert int(sync_stats["count.-|-.observation"]) >= 64 + 4
    assert int(multi_stats["count.-|-.observation"]) >= 64 + 4
    # the documented difference: other env seeds, so other episodes
    assert not torch.allclose(multi["observation"][:, 0], sync["observation"][:, 0])
