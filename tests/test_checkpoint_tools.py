"""Tools that read a run's checkpoints: recipes/evaluate.py (more evaluation episodes) and
recipes/probe_normaliser_drift.py (what the observation statistics' drift does to the policy and D)."""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

from edail_common import Config, train  # noqa: E402
from edail_common.config import apply_preset  # noqa: E402
from evaluate import evaluate_checkpoint  # noqa: E402
from probe_exploratory import normaliser  # noqa: E402
from probe_normaliser_drift import drift  # noqa: E402


@pytest.fixture(scope="module")
def final_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    cfg = dataclasses.replace(apply_preset(Config(task="fetchpush"), "smoke"), output_dir=str(out), logger="none",
                              progress=False)
    train(cfg)
    return out / cfg.name / "final.pt"


def test_evaluate_checkpoint_is_reproducible_and_reports_the_standard_error(final_checkpoint: Path) -> None:
    first = evaluate_checkpoint(final_checkpoint, episodes=3, seed=5)
    assert first == evaluate_checkpoint(final_checkpoint, episodes=3, seed=5)
    assert first["episodes"] == 3 and first["frames"] == 1024 and first["deterministic"] == 0.0
    p = first["success_rate"]
    assert p in (0.0, 1 / 3, 2 / 3, 1.0) and first["success_se"] == pytest.approx(math.sqrt(p * (1 - p) / 3))
    assert 1 <= first["episode_length"] <= 60  # FetchPush: 60 steps at most
    deterministic = evaluate_checkpoint(final_checkpoint, episodes=3, seed=5, deterministic=True)
    assert deterministic["deterministic"] == 1.0


def test_evaluate_checkpoint_rejects_no_episodes(final_checkpoint: Path) -> None:
    with pytest.raises(ValueError, match="episodes must be >= 1, got 0"):
        evaluate_checkpoint(final_checkpoint, episodes=0)


def test_evaluate_checkpoint_rejects_a_bc_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "bc_final.pt"
    torch.save({"actor": {}, "obs_norm": {}, "frames": 0, "config": {}}, path)
    with pytest.raises(ValueError, match="needs an adversarial run's checkpoint"):
        evaluate_checkpoint(path, episodes=2)


def test_normaliser_from_loads_the_other_checkpoints_statistics(final_checkpoint: Path, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import evaluate as evaluate_module

    own = evaluate_checkpoint(final_checkpoint, episodes=2, seed=3)
    assert evaluate_checkpoint(final_checkpoint, episodes=2, seed=3, normaliser_from=final_checkpoint) == own
    ckpt = torch.load(final_checkpoint, weights_only=True)
    extra = ckpt["vecnorm"]["_extra_state"]
    loc_key = next(k for k in extra if k.startswith("loc"))
    extra[loc_key] = extra[loc_key] + 100.0
    shifted = tmp_path / "shifted.pt"
    torch.save(ckpt, shifted)
    loaded = []
    real = evaluate_module.load_vecnorm_state
    monkeypatch.setattr(evaluate_module, "load_vecnorm_state", lambda vn, state: (loaded.append(state), real(vn, state)))
    evaluate_checkpoint(final_checkpoint, episodes=2, seed=3, normaliser_from=shifted)
    assert torch.equal(loaded[0]["_extra_state"][loc_key], extra[loc_key])


def test_drift_is_zero_against_itself_and_follows_a_shifted_mean(final_checkpoint: Path) -> None:
    ckpt = torch.load(final_checkpoint, weights_only=True)
    same = drift(ckpt, ckpt, draws=2)
    assert torch.allclose(same["scale_ratio"], torch.ones(16)) and torch.equal(same["mean_shift"], torch.zeros(16))
    assert same["action_shift"] == 0.0 and same["logit_shift"] == 0.0
    moved = torch.load(final_checkpoint, weights_only=True)
    extra = moved["vecnorm"]["_extra_state"]
    loc_key = next(k for k in extra if k.startswith("loc"))
    var_key = next(k for k in extra if k.startswith("var"))
    # the stored (EMA, not yet bias-corrected) E[x] of the gripper's x up by 0.01, E[x^2] raised to match:
    # its mean moves by 0.01 / correction, its scale stays
    old = extra[loc_key][0].clone()
    extra[loc_key][0] = old + 0.01
    extra[var_key][0] += (old + 0.01) ** 2 - old ** 2
    result = drift(ckpt, moved, draws=2)
    loc, scale = normaliser(ckpt)
    correction = old / loc[0]
    assert result["mean_shift"][0].item() == pytest.approx(0.01 / correction.item() / scale[0].item(), rel=1e-3)
    assert result["scale_ratio"][0].item() == pytest.approx(1.0, abs=1e-3)
    assert result["mean_shift"][1:].abs().max() == 0.0
    assert result["action_shift"] > 0.0 and result["logit_shift"] > 0.0
