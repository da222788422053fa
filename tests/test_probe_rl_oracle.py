"""The RL-oracle probe: PPO of the recipes on the task's own reward (recipes/probes/rl_oracle.py)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

from probes.rl_oracle import main, oracle_reward


def test_oracle_reward_is_the_success_flag_or_the_env_reward() -> None:
    batch = TensorDict({"next": {"success": torch.tensor([[False], [True], [False]]),
                                 "reward": torch.tensor([[-0.3], [-0.01], [-0.2]])}}, batch_size=[3])
    assert oracle_reward(batch, "success").tolist() == [[0.0], [1.0], [0.0]]
    dense = oracle_reward(batch, "dense")
    assert dense.tolist() == batch["next", "reward"].tolist()
    dense += 1.0  # a copy: the env reward in the batch is left as it was
    assert batch["next", "reward"][0].item() == pytest.approx(-0.3)
    with pytest.raises(ValueError, match="unknown oracle reward 'shaped'; valid: success, dense"):
        oracle_reward(batch, "shaped")


def test_probe_smoke_writes_recipe_metrics(tmp_path: Path) -> None:
    last = main(["--task", "fetchpush", "--reward", "success", "--preset", "smoke", "--reward-norm", "false",
                 "--output-dir", str(tmp_path), "--progress", "false"])
    assert set(last) == {"eval/success_rate", "eval/return", "eval/episode_length"}
    run = tmp_path / "ppo_success_fetchpush_s0"
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["frames"] for r in records] == [512, 1024]
    for key in ("ppo/loss_objective", "train/success_rate", "time/fps", "reward/mean"):
        assert key in records[0], key
    # without normalisation the sparse reward's mean is the share of steps that reach the goal
    assert all(0.0 <= r["reward/mean"] <= 1.0 for r in records)
    assert json.loads((run / "config.json").read_text())["oracle_reward"] == "success"


@pytest.mark.parametrize("argv, preset", [([], "tuned"), (["--preset", "reference"], "reference")])
def test_probe_trains_what_the_recipe_command_runs(monkeypatch, argv: list[str], preset: str) -> None:
    # edail_fetchpush.py runs PRESET = "tuned" unless told otherwise; the oracle must train that learner
    import probes.rl_oracle as rl_oracle
    from edail_common.entry import recipe_defaults

    monkeypatch.setattr(rl_oracle, "run", lambda cfg, kind: cfg)
    cfg = rl_oracle.main(["--task", "fetchpush", *argv])
    assert cfg.preset == preset
    base_lr = recipe_defaults("fetchpush")[0].ppo.lr
    assert base_lr != pytest.approx(3e-5)
    assert cfg.ppo.lr == pytest.approx(3e-5 if preset == "tuned" else base_lr)


def test_a_stopped_oracle_run_resumes_where_it_stopped(tmp_path: Path) -> None:
    """--resume loads the checkpoint's state and counters: the log goes on from the frames it stopped at."""
    argv = ["--task", "fetchpush", "--reward", "success", "--preset", "smoke", "--reward-norm", "false",
            "--output-dir", str(tmp_path), "--progress", "false", "--checkpoint-interval", "512"]
    run = tmp_path / "ppo_success_fetchpush_s0"
    main([*argv, "--stop-at-frames", "512"])
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ckpt["frames"] == 512 and not (run / "final.pt").exists()
    (first,) = (run / "metrics.jsonl").read_text().splitlines()
    main([*argv, "--resume", str(run / "checkpoint.pt")])
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["frames"] for line in lines] == [512, 1024]
    assert lines[0] == first  # kept as the first run logged it (its timings), not trained and logged again from 0
    assert torch.load(run / "final.pt", weights_only=False)["iteration"] == 2


def test_probe_switches_success_bootstrapping_off_at_the_recipe_frame(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """``--bootstrap-success-until`` acts on the oracle's PPO as on the recipe's: the smoke run's two 512-frame
    updates bootstrap successes, then not from 1024 frames on."""
    from edail_trl.ppo import PPOUpdater

    seen = []
    real = PPOUpdater.update
    monkeypatch.setattr(PPOUpdater, "update", lambda self, batch: (seen.append(self.bootstrap_success),
                                                                   real(self, batch))[1])
    main(["--task", "fetchpush", "--preset", "smoke", "--bootstrap-success", "true",
          "--bootstrap-success-until", "1024", "--output-dir", str(tmp_path), "--progress", "false"])
    assert seen == [True, False]
