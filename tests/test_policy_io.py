"""Standalone policy files: save / load round trip, the raw-observation contract, and evaluate.py on them."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

ROOT = Path(__file__).resolve().parents[1]

import evaluate
import export_policy
from edail_common import Config, train
from edail_common.config import apply_preset

from edail_trl import FrozenObservationNorm, load_policy, save_policy
from edail_trl.policies import make_actor_critic


def saved_policy(tmp_path: Path) -> tuple[Path, torch.nn.Module]:
    torch.manual_seed(0)
    actor, _ = make_actor_critic(2, 1, hidden=8)
    norm = FrozenObservationNorm(torch.tensor([1.0, -1.0], dtype=torch.float64), torch.tensor([2.0, 0.5]),
                                 clip=3.0)
    path = tmp_path / "policy.pt"
    save_policy(path, actor, norm, hidden=8, task="maze2d", frames=0, init_noise=0.0)
    return path, actor


def test_loaded_policy_normalises_raw_observations_then_acts(tmp_path: Path) -> None:
    path, actor = saved_policy(tmp_path)
    raw = torch.tensor([[3.0, -1.0], [1.0, 9.0]])
    normalised = torch.tensor([[1.0, 0.0], [0.0, 3.0]])  # (3 - 1) / 2, (-1 + 1) / 0.5; 20 clipped to 3
    policy = load_policy(path, deterministic=True)
    out = policy(TensorDict(observation=raw, batch_size=[2]))
    expected = actor(TensorDict(observation=normalised, batch_size=[2]))["loc"]
    assert torch.equal(out["action"], expected) and set(out.keys()) == {"observation", "action"}
    assert torch.equal(out["observation"], raw)  # the caller's observations are left as they were


def test_policy_samples_by_default_and_reads_with_weights_only(tmp_path: Path) -> None:
    path, _ = saved_policy(tmp_path)
    state = torch.load(path, weights_only=True)
    assert state["format"] == "edail_trl.policy/1" and state["metadata"]["task"] == "maze2d"
    policy, td = load_policy(path), TensorDict(observation=torch.zeros(4, 2), batch_size=[4])
    assert not torch.equal(policy(td.clone())["action"], policy(td.clone())["action"])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(policy(td.clone())["action"], policy(td.clone())["action"])


def test_load_policy_refuses_a_training_checkpoint(tmp_path: Path) -> None:
    torch.save({"actor": {}, "frames": 0}, tmp_path / "checkpoint.pt")
    with pytest.raises(ValueError, match="not an edail_trl policy file.*export_policy.py"):
        load_policy(tmp_path / "checkpoint.pt")


def test_run_policy_file_evaluates_exactly_as_its_checkpoint(tmp_path: Path) -> None:
    cfg = apply_preset(Config.from_flat(task="fetchpush"), "smoke").replace(output_dir=str(tmp_path),
                              logger="none", progress=False)
    train(cfg)
    run = tmp_path / cfg.name
    assert (run / "policy.pt").stat().st_size < 1_000_000
    exported = export_policy.main([str(run / "final.pt"), str(tmp_path / "exported.pt")])
    from_ckpt = evaluate.evaluate_checkpoint(run / "final.pt", episodes=4, seed=5)
    assert evaluate.evaluate_checkpoint(run / "policy.pt", episodes=4, seed=5) == from_ckpt
    assert evaluate.evaluate_checkpoint(exported, episodes=4, seed=5) == from_ckpt
    with pytest.raises(ValueError, match="need a training checkpoint, not a policy file"):
        evaluate.evaluate_checkpoint(run / "policy.pt", episodes=4, normaliser_from=run / "final.pt")


SHIPPED = sorted((ROOT / "docs" / "results" / "policies").glob("*.pt"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_each_shipped_policy_is_the_run_its_name_says(path: Path) -> None:
    """Every policy in docs/results/policies loads and is named after the run that made it."""
    meta = torch.load(path, weights_only=True)["metadata"]
    assert path.stem.startswith(f"{meta['method']}_{meta['task']}_{meta['demo_fraction']:g}_s{meta['seed']}")
    policy = load_policy(path, deterministic=True)
    state = torch.load(path, weights_only=True)
    out = policy(TensorDict(observation=torch.zeros(3, state["obs_dim"]), batch_size=[3]))
    assert out["action"].shape == (3, state["act_dim"]) and torch.isfinite(out["action"]).all()


def test_a_shipped_maze2d_policy_still_solves_the_maze() -> None:
    """The Maze2D EDAIL policy of seed 0 at 1e7 frames, measured at 80.5 % on 200 episodes, succeeds in at least
    half of 20 (P(< 10 of 20 | p = 0.8) < 0.001): a change to the env, the normaliser or the policy file that
    breaks a trained policy fails here."""
    result = evaluate.evaluate_checkpoint(ROOT / "docs" / "results" / "policies" / "edail_maze2d_0.01_s0_1e7.pt",
                                          episodes=20)
    assert result["success_rate"] >= 0.5, result
