"""The EDAIL transforms on batched envs: on a SerialEnv or ParallelEnv they work in the main process (the
exploratory buffer fills where the loss reads it); built into each ParallelEnv worker they are refused at
start, before any frame (docs/CONTRACTS.md, "Batched and parallel envs")."""
from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv, TransformedEnv

from edail_trl.discriminators import MLPLogitDiscriminator
from edail_trl.exploration import ExploratorySplit
from edail_trl.transforms import AsymmetricReward

pytestmark = pytest.mark.timeout(300)  # these start worker processes


def _pendulum() -> GymEnv:
    return GymEnv("Pendulum-v1")


def _split(disc) -> ExploratorySplit:
    return ExploratorySplit(discriminator=disc, tau_min=0.0, capacity=64)  # tau 0: every pair is exploratory


def _inside(split: ExploratorySplit) -> TransformedEnv:
    return TransformedEnv(_pendulum(), split)


@pytest.mark.parametrize("batched", [SerialEnv, ParallelEnv])
def test_transforms_on_a_batched_env_fill_the_main_process_buffer(batched) -> None:
    torch.manual_seed(0)
    disc = MLPLogitDiscriminator(3, 1, hidden=8, depth=1)
    split = _split(disc)
    env = TransformedEnv(batched(2, _pendulum), split)
    env.append_transform(AsymmetricReward(0.4, discriminator=disc))
    try:
        data = env.rollout(3)
    finally:
        env.close()
    assert data["next", "exploratory"].shape == (2, 3, 1) and bool(data["next", "exploratory"].all())
    assert len(split) == 6  # 2 envs x 3 steps, in this process
    logit = disc(data["observation"], data["action"])
    assert torch.allclose(data["next", "reward"], logit + 0.4, atol=1e-6)


def test_a_split_inside_parallel_workers_is_refused_at_start() -> None:
    """The workers (spawned) would each fill a copy of the buffer that the main process never reads: TorchRL
    refuses to send the split's empty lazy storage to another process, so the env does not start."""
    split = _split(MLPLogitDiscriminator(3, 1, hidden=8, depth=1))
    env = ParallelEnv(1, functools.partial(_inside, split))
    with pytest.raises(RuntimeError, match="Cowardly refusing to share a storage"):
        env.rollout(2)
    assert len(split) == 0
