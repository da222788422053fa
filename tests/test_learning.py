"""One statistically guarded learning test (slow): EDAIL on Hopper from 1 % of the demonstrations lifts the
evaluation return far above a random policy's within 150k frames."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def random_policy_returns(episodes: int, seed: int) -> torch.Tensor:
    from edail_trl.envs import make_env

    env = make_env("hopper", seed=seed)
    out = []
    for _ in range(episodes):
        td = env.rollout(1000, break_when_any_done=True)
        out.append(td["next", "reward"].sum().item())
    env.close()
    return torch.tensor(out)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_edail_hopper_return_rises_well_above_random(tmp_path: Path) -> None:
    import edail_hopper
    from edail_common import train

    cfg = edail_hopper.CONFIG.replace(total_frames=150_000, eval_interval=0, eval_episodes=20,
                              output_dir=str(tmp_path), logger="none", progress=False, disc_hidden=256)
    result = train(cfg)
    rows = [json.loads(l) for l in (tmp_path / cfg.name / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["eval/return"] == result["eval/return"]
    random = random_policy_returns(20, seed=123)
    # Guard: the learned policy's 20-episode mean must beat the random policy's mean by more than 5 standard
    # errors of the random mean *and* by a factor of 3 (random Hopper returns are ~20 +- 15).
    se = random.std().item() / math.sqrt(len(random))
    assert result["eval/return"] > random.mean().item() + 5 * se
    assert result["eval/return"] > 3 * random.mean().item(), (result, random.mean().item())
