"""SMILING's pieces (edail_trl.score_matching): the reward, the grid, the two models' training, the state."""
from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from edail_common import Config, parse_args, train
from edail_common.config import apply_preset

from edail_trl.exploration import ExploratorySplit
from edail_trl.rewards import standardized_reward
from edail_trl.score_matching import ScoreMatchingScorer, ScoreMatchingTrainer, grid_timesteps, smiling_reward


def test_the_reward_is_learner_error_minus_expert_error() -> None:
    assert smiling_reward(torch.tensor([0.25, 1.0]), torch.tensor([0.75, 0.5])).tolist() == [-0.5, 0.5]


def test_the_batch_standardisation_by_hand() -> None:
    r = standardized_reward(torch.tensor([1.0, 2.0, 6.0]))  # mean 3, std sqrt(7)
    expected = torch.tensor([-2.0, -1.0, 3.0]) / (7 ** 0.5 + 1e-6) * 0.1
    assert torch.allclose(r, expected)
    assert torch.allclose(standardized_reward(torch.tensor([1.0, 3.0]), target_std=1.0),
                          torch.tensor([-1.0, 1.0]) / (2 ** 0.5 + 1e-6))


def test_the_grid_is_the_authors_arange() -> None:
    assert grid_timesteps(5000, 500)[:3].tolist() == [0, 10, 20] and grid_timesteps(5000, 500).numel() == 500
    with pytest.raises(ValueError, match="must divide num_timesteps"):
        grid_timesteps(5000, 300)


def test_two_identical_models_give_zero_reward_because_they_share_every_draw() -> None:
    torch.manual_seed(0)
    scorer = ScoreMatchingScorer(3, hidden=8, num_timesteps=100, grid=10, pass_rows=4)
    scorer.learner.load_state_dict(scorer.expert.state_dict())
    assert torch.equal(scorer(torch.randn(5, 3)), torch.zeros(5, 1))  # blocks of 4 states and of 1
    with pytest.raises(ValueError, match="pass_rows must be >= 1, got 0"):
        ScoreMatchingScorer(3, pass_rows=0)


def test_every_state_meets_every_grid_timestep() -> None:
    class Record(torch.nn.Module):
        seen: list = []

        def forward(self, x_t, t):
            self.seen.append(t.clone())
            return torch.zeros_like(x_t)

    scorer = ScoreMatchingScorer(2, hidden=4, num_timesteps=60, grid=6, pass_rows=12)
    scorer.learner = scorer.expert = Record()
    scorer(torch.zeros(3, 2))
    per_state = torch.cat(Record.seen[::2]).reshape(-1)  # learner calls; chunk-major, 3 states per timestep
    assert per_state.tolist() == [t for t in range(0, 60, 10) for _ in range(3)]
    assert [t.numel() for t in Record.seen[::2]] == [12, 6]  # 4 timesteps x 3 states, then the last 2 timesteps
    Record.seen.clear()
    scorer.pass_rows = 2  # fewer rows than states: blocks of 2 states, one timestep a pass
    scorer(torch.zeros(3, 2))
    assert [t.numel() for t in Record.seen[::2]] == [2] * 6 + [1] * 6


def test_the_error_of_a_zero_predictor_is_the_mean_squared_noise() -> None:
    torch.manual_seed(1)
    scorer = ScoreMatchingScorer(4, hidden=4, num_timesteps=10, grid=10, pass_rows=20)
    class Zero(torch.nn.Module):
        def forward(self, x_t, t):
            return torch.zeros_like(x_t)

    scorer.learner, scorer.expert = Zero(), Zero()
    torch.manual_seed(2)
    learner, _ = scorer.errors(torch.zeros(2, 4))
    torch.manual_seed(2)
    noise = torch.randn(20, 4)
    assert torch.allclose(learner, noise.square().mean(-1).reshape(10, 2, 1).mean(0))


def _trainer(expert_steps: int = 30) -> tuple[ScoreMatchingTrainer, ScoreMatchingScorer]:
    scorer = ScoreMatchingScorer(3, hidden=16, num_timesteps=100, grid=10, capacity=64)
    module = TensorDictModule(scorer, in_keys=["observation"], out_keys=["disc_logit"])
    return ScoreMatchingTrainer(module, ExploratorySplit(), batch_size=16, expert_steps=expert_steps,
                                learner_steps=5), scorer


def test_the_expert_model_is_trained_once_then_frozen_and_the_learner_on_recent_states() -> None:
    torch.manual_seed(0)
    trainer, scorer = _trainer()
    expert = TensorDict(observation=torch.randn(40, 3) * 2 + 5, batch_size=[40])
    agent = lambda: TensorDict(observation=torch.randn(50, 3), batch_size=[50])  # noqa: E731
    first = trainer.update(expert, agent())
    assert bool(scorer.expert_trained) and "expert_score_loss" in first
    assert torch.allclose(scorer.loc, expert["observation"].mean(0))  # standardised by the expert states
    frozen = copy.deepcopy(scorer.expert.state_dict())
    learner = copy.deepcopy(scorer.learner.state_dict())
    second = trainer.update(expert, agent())
    assert "expert_score_loss" not in second
    assert all(torch.equal(frozen[k], v) for k, v in scorer.expert.state_dict().items())
    assert not all(torch.equal(learner[k], v) for k, v in scorer.learner.state_dict().items())
    assert len(scorer.memory) == 64 and second["score_memory"] == 64.0  # the FIFO keeps the latest 64


def test_the_state_round_trips_with_the_fifo() -> None:
    trainer, scorer = _trainer(expert_steps=2)
    trainer.update(TensorDict(observation=torch.randn(8, 3), batch_size=[8]),
                   TensorDict(observation=torch.randn(20, 3), batch_size=[20]))
    fresh_trainer, fresh = _trainer()
    fresh.load_state_dict(scorer.state_dict())
    assert bool(fresh.expert_trained) and len(fresh.memory) == 20
    assert torch.equal(fresh.memory[:]["state"], scorer.memory[:]["state"])
    torch.manual_seed(3)
    a = scorer(torch.ones(2, 3))
    torch.manual_seed(3)
    assert torch.equal(fresh(torch.ones(2, 3)), a)


def test_smiling_runs_resumes_and_refuses_reward_draws(tmp_path: Path) -> None:
    cfg = apply_preset(Config.from_flat(task="maze2d", method="smiling"), "smoke").replace(
        output_dir=str(tmp_path), logger="none", progress=False, total_frames=1536, checkpoint_interval=1024,
        keep_checkpoints=True)
    train(cfg)
    run = tmp_path / cfg.name
    resumed = parse_args(Config(), ["--resume", str(run / "checkpoint_1024.pt"), "--output-dir",
                                    str(tmp_path / "resumed")])
    train(resumed)
    import json
    rows = lambda p: [json.loads(line) for line in p.read_text().splitlines()]  # noqa: E731
    first = {r["frames"]: r for r in rows(run / "metrics.jsonl")}
    again = {r["frames"]: r for r in rows(tmp_path / "resumed" / cfg.name / "metrics.jsonl")}
    assert first[1536]["disc/score_memory"] == again[1536]["disc/score_memory"] == 1536.0
    assert "disc/expert_score_loss" in first[512] and "disc/expert_score_loss" not in again[1536]
    with pytest.raises(ValueError, match="--reward-draws averages a classifier's draws; --method smiling"):
        train(cfg.replace(reward_draws=2, output_dir=str(tmp_path / "x")))
