"""Tools that read a run's checkpoints: recipes/evaluate.py (more evaluation episodes),
recipes/probes/normaliser_drift.py (what the observation statistics' drift does to the policy and D),
recipes/probes/push_failures.py (how FetchPush episodes fail), recipes/probes/action_sensitivity.py (how
sharply D scores an action change), recipes/probes/support.py (what the support gate would refuse),
recipes/probes/success_values.py (the critic's values where episodes succeed), recipes/probes/memorisation.py
(D on the expert pairs a run trained on against held-out ones) and recipes/probes/buffer_ablation.py (D trained
on with and without the exploratory positives)."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

from edail_common import Config, train
from edail_common.config import apply_preset
from edail_common.restore import draw_logits, restore_run, shifted_logits
from evaluate import evaluate_checkpoint
from evaluate import main as evaluate_main
from evaluate import summarise as summarise_evaluations
from probes.action_sensitivity import main as action_sensitivity
from probes.buffer_ablation import main as buffer_ablation
from probes.exploratory import push_steps
from probes.memorisation import mean_d, memorisation, split_demos
from probes.normaliser_drift import drift
from probes.push_failures import CLASSES, classify, rollout_raw, summarise
from probes.success_values import success_values
from probes.support import probe as probe_support
from probes.support import support_excess

from edail_trl.data import load_demos, subset_demos
from edail_trl.envs.fetch_push import push_phase
from edail_trl.exploration import ExploratorySplit


@pytest.fixture(scope="module")
def final_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    cfg = apply_preset(Config.from_flat(task="fetchpush"), "smoke").replace(output_dir=str(out), logger="none",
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


def test_summarise_evaluations_against_hand_computed_values() -> None:
    out = summarise_evaluations([{"success_rate": 0.2, "success_se": 0.03, "frames": 300.0},
                                 {"success_rate": 0.5, "success_se": 0.04, "frames": 100.0},
                                 {"success_rate": 0.8, "success_se": 0.0, "frames": 200.0}])
    assert out["checkpoints"] == 3 and out["success_rate_mean"] == pytest.approx(0.5)
    assert out["success_rate_std"] == pytest.approx(math.sqrt((0.09 + 0 + 0.09) / 3))  # population std
    assert out["success_se_of_mean"] == pytest.approx(0.05 / 3)  # sqrt(0.03² + 0.04² + 0²) / 3
    assert (out["first_frames"], out["last_frames"]) == (100.0, 300.0)
    with pytest.raises(ValueError, match="at least one evaluation"):
        summarise_evaluations([])


def test_evaluate_main_on_several_checkpoints_prints_each_then_their_summary(
        final_checkpoint: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    paths = [final_checkpoint.parent / "checkpoint.pt", final_checkpoint]
    summary = evaluate_main([*map(str, paths), "--episodes", "2", "--seed", "4"])
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    each = [evaluate_checkpoint(path, episodes=2, seed=4) for path in paths]
    assert [line["checkpoint"] for line in lines[:2]] == list(map(str, paths))
    assert [line["success_rate"] for line in lines[:2]] == [round(e["success_rate"], 4) for e in each]
    assert summary == summarise_evaluations(each)
    assert lines[2] == {"summary": {k: round(v, 4) for k, v in summary.items()}}
    # one checkpoint: its own line, as before (no "checkpoint" entry, no summary)
    assert evaluate_main([str(final_checkpoint), "--episodes", "2", "--seed", "4"]) == each[1]
    assert "checkpoint" not in json.loads(capsys.readouterr().out)


def test_evaluate_save_writes_each_line_beside_its_checkpoint(
        final_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json
    import shutil

    copy = tmp_path / "final.pt"
    shutil.copy(final_checkpoint, copy)
    evaluate_main([str(copy), "--episodes", "2", "--seed", "4", "--save"])
    printed = json.loads(capsys.readouterr().out)
    assert json.loads((tmp_path / "final_eval_2.json").read_text()) == printed
    evaluate_main([str(copy), "--episodes", "2", "--seed", "4", "--deterministic", "--save"])
    assert json.loads((tmp_path / "final_eval_2_deterministic.json").read_text())["deterministic"] == 1.0
    with pytest.raises(SystemExit):
        evaluate_main([str(copy), "--episodes", "2", "--save", "--normaliser-from", str(copy)])
    assert "--save keeps a checkpoint's own evaluation" in capsys.readouterr().err


def test_evaluate_module_doctests() -> None:
    import doctest

    import evaluate as evaluate_module
    result = doctest.testmod(evaluate_module)
    assert result.attempted >= 1 and result.failed == 0


def test_evaluate_checkpoint_rejects_a_bc_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "bc_final.pt"
    torch.save({"actor": {}, "obs_norm": {}, "frames": 0, "config": {}}, path)
    with pytest.raises(ValueError, match="needs an adversarial run's checkpoint"):
        evaluate_checkpoint(path, episodes=2)


def test_normaliser_from_loads_the_other_checkpoints_statistics(final_checkpoint: Path, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import edail_common.restore as restore_module

    own = evaluate_checkpoint(final_checkpoint, episodes=2, seed=3)
    assert evaluate_checkpoint(final_checkpoint, episodes=2, seed=3, normaliser_from=final_checkpoint) == own
    ckpt = torch.load(final_checkpoint, weights_only=True)
    extra = ckpt["vecnorm"]["_extra_state"]
    loc_key = next(k for k in extra if k.startswith("loc"))
    extra[loc_key] = extra[loc_key] + 100.0
    shifted = tmp_path / "shifted.pt"
    torch.save(ckpt, shifted)
    loaded = []
    real = restore_module.load_vecnorm_state
    monkeypatch.setattr(restore_module, "load_vecnorm_state", lambda vn, state: (loaded.append(state), real(vn, state)))
    evaluate_checkpoint(final_checkpoint, episodes=2, seed=3, normaliser_from=shifted)
    assert torch.equal(loaded[0]["_extra_state"][loc_key], extra[loc_key])


def _statistics(ckpt: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(loc, scale) of the checkpoint's observation normaliser, in the observations' float32."""
    vecnorm = restore_run(ckpt).vecnorm
    return vecnorm.loc["observation"].float(), vecnorm.scale["observation"].float()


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
    loc, scale = _statistics(ckpt)
    correction = old / loc[0]
    assert result["mean_shift"][0].item() == pytest.approx(0.01 / correction.item() / scale[0].item(), rel=1e-3)
    assert result["scale_ratio"][0].item() == pytest.approx(1.0, abs=1e-3)
    assert result["mean_shift"][1:].abs().max() == 0.0
    assert result["action_shift"] > 0.0 and result["logit_shift"] > 0.0


def _push_episode(block_path: list[tuple[float, float, float]]) -> torch.Tensor:
    """Raw 16-d FetchPush states: gripper at the origin, goal at (0, -0.2), the block along ``block_path``."""
    raw = torch.zeros(len(block_path), 16)
    raw[:, 3:6] = torch.tensor(block_path)
    raw[:, 6:9] = raw[:, 3:6] - raw[:, 0:3]
    raw[:, 13:15] = torch.tensor([0.0, -0.2])
    return raw


def test_push_failure_classes_and_distances_by_hand() -> None:
    z = 0.425
    episodes = torch.stack([
        _push_episode([(0, 0, z), (0, -0.1, z), (0.01, -0.18, z)]),          # success (flag set)
        _push_episode([(0, 0, z), (-0.1, -0.2, z), (-0.3, -0.5, 0.02)]),     # passes 10 cm to the side, falls
        _push_episode([(0, 0, z), (0.005, 0, z), (0.005, 0, z)]),            # moves 5 mm: untouched
        _push_episode([(0, 0, z), (0, 0.05, z), (0, 0.1, z)]),               # pushed the wrong way
        _push_episode([(0, 0, z), (0, -0.05, z), (0.03, -0.1, z)]),          # half-way, 3 cm to the side
    ])
    out = classify(episodes, torch.tensor([True, False, False, False, False]))
    assert [CLASSES[i] for i in out["label"]] == list(CLASSES)
    assert out["final_distance"].tolist() == pytest.approx([math.hypot(0.01, 0.02), math.hypot(0.3, 0.3),
                                                             math.hypot(0.005, 0.2), 0.3, math.hypot(0.03, 0.1)],
                                                            abs=1e-6)
    assert out["closest_distance"][1].item() == pytest.approx(0.1, abs=1e-6)
    # level with the goal at step 1 (10 cm off the line); never level, largest progress at the last step
    assert out["lateral_miss"].tolist() == pytest.approx([0.01, 0.1, 0.0, 0.0, 0.03], abs=1e-6)
    # travelling -y, +x is on the left: episodes 0 and 4 end left of the line, episode 1 right
    assert out["miss_left"].tolist() == [True, False, False, False, True]
    # the gripper sits at the origin; the goal is at -y, so "behind" the block is +y of it: of the touched
    # blocks (moved 1 cm or more), only episode 3's (pushed to +y, away) met the gripper on the goal's side
    assert out["touched"].tolist() == [True, True, False, True, True]
    assert [b for b, t in zip(out["contact_behind"].tolist(), out["touched"].tolist()) if t] == [True, True, False, True]
    summary = summarise(out)
    assert [summary[c] for c in CLASSES] == [0.2] * 5 and summary["episodes"] == 5.0
    # closest distances of the four failures: 0.1, 0.2, 0.2, hypot(0.03, 0.1); torch's median is the lower middle
    assert summary["failed_closest_distance_median"] == pytest.approx(math.hypot(0.03, 0.1), abs=1e-6)
    assert summary["failed_miss_left_share"] == 0.5  # of the failures > 1 cm off the line: episodes 1 and 4
    assert summary["contact_behind_share"] == 0.75  # of the four touched blocks


def test_push_failure_rollout_matches_evaluate(final_checkpoint: Path) -> None:
    """The probe plays the same episodes as recipes/evaluate.py: the same success flags, seed for seed."""
    ckpt = torch.load(final_checkpoint, weights_only=True)
    raw, success = rollout_raw(ckpt, episodes=3, seed=5)
    assert raw.shape[0] == 3 and raw.shape[-1] == 16 and 2 <= raw.shape[1] <= 61
    assert success.float().mean().item() == evaluate_checkpoint(final_checkpoint, episodes=3, seed=5)["success_rate"]
    assert (raw[:, 0, 5] - 0.425).abs().max() < 0.01  # the raw block height on the table, not a normalised one
    with pytest.raises(ValueError, match="reads the 16-d fetchpush observation; this run's task is 'maze2d'"):
        rollout_raw({**ckpt, "config": {**ckpt["config"], "task": "maze2d"}}, episodes=1)


def test_probes_normalise_expert_states_as_the_run_did(final_checkpoint: Path) -> None:
    """The probes' raw -> normalised map (RestoredRun.normalise) is the run's: its statistics, then its clip
    (the default +-10)."""
    ckpt = torch.load(final_checkpoint, weights_only=True)
    run = restore_run(ckpt)
    loc, scale = _statistics(ckpt)
    raw = torch.stack([loc + 0.5 * scale, loc + 1e6 * scale, loc - 1e6 * scale])
    z = run.normalise(raw)
    assert torch.allclose(z[0], torch.full((16,), 0.5), atol=1e-4)
    assert torch.equal(z[1], torch.full((16,), 10.0)) and torch.equal(z[2], torch.full((16,), -10.0))
    back = run.denormalise(z)  # raw again, except that a clipped entry comes back at the clip's edge
    assert torch.allclose(back[0], raw[0], rtol=1e-5, atol=1e-5)
    assert torch.allclose(back[1], loc + 10 * scale) and torch.allclose(back[2], loc - 10 * scale)
    unclipped = {**ckpt, "config": {**ckpt["config"], "obs_clip": 0.0}}
    assert restore_run(unclipped).normalise(raw)[1].min() > 1e5


def test_restored_buffer_pairs_oldest_first_or_in_slot_order() -> None:
    """RestoredRun.buffer_pairs: a wrapped ring buffer's pairs oldest first, or in its slot order (the order the
    probes score them in, so that each pair meets the (t, eps) draws it met before)."""
    split = ExploratorySplit(capacity=5)
    split.buffer.extend(TensorDict(observation=torch.arange(7.0)[:, None], action=-torch.arange(7.0)[:, None],
                                   batch_size=[7]))  # 7 writes into 5 slots: 5 and 6 overwrote 0 and 1
    run = restore_run({"config": {"task": "fetchpush", "explore_capacity": 5}, "split": split.state_dict()})
    obs, act = run.buffer_pairs()
    assert obs.squeeze(-1).tolist() == [2.0, 3.0, 4.0, 5.0, 6.0] and torch.equal(act, -obs)
    obs, act = run.buffer_pairs(slot_order=True)
    assert obs.squeeze(-1).tolist() == [5.0, 6.0, 2.0, 3.0, 4.0] and torch.equal(act, -obs)
    assert run.split.tau == split.tau
    empty = restore_run({"config": {"task": "fetchpush", "explore_capacity": 5},
                         "split": ExploratorySplit(capacity=5).state_dict()})
    for slot_order in (False, True):
        assert [t.shape[0] for t in empty.buffer_pairs(slot_order=slot_order)] == [0, 0]


def test_draw_logits_stacks_one_draw_logits() -> None:
    """draw_logits: [draws, N], one call of D per row; their mean is DrawAveragedLogit's score."""
    from edail_trl import DiffusionDiscriminator, DrawAveragedLogit

    disc = DiffusionDiscriminator(3, 2, hidden=16, depth=1)
    obs, act = torch.randn(6, 3), torch.randn(6, 2)
    torch.manual_seed(0)
    logits = draw_logits(disc, obs, act, 4)
    torch.manual_seed(0)
    calls = [disc(TensorDict(observation=obs, action=act, batch_size=[6]))["disc_logit"].squeeze(-1) for _ in range(4)]
    assert logits.shape == (4, 6) and torch.equal(logits, torch.stack(calls))
    assert logits.std(0).mean() > 0  # the draws differ: the rows are separate draws
    torch.manual_seed(0)
    averaged = DrawAveragedLogit(disc, 4)(TensorDict(observation=obs, action=act, batch_size=[6]))["disc_logit"]
    assert torch.allclose(logits.mean(0), averaged.squeeze(-1))


def test_shifted_logits_by_hand() -> None:
    """A discriminator whose logit is -(a_x - 0.1)^2 + noise: the mean logits of the shifts are exact (common
    draws cancel the noise in the differences) and the one-draw noise is the noise's std."""
    from tensordict import TensorDict

    def disc(td: TensorDict) -> TensorDict:
        noise = torch.randn(td.batch_size[0], 1)
        return td.set("disc_logit", -(td["action"][:, :1] - 0.1) ** 2 + noise)

    obs, act = torch.zeros(4000, 2), torch.zeros(4000, 3)
    logits, noise = shifted_logits(disc, obs, act, 0, [-0.1, 0.1, 0.2], draws=8)
    assert list(logits) == [-0.1, 0.0, 0.1, 0.2]
    base = logits[0.0]
    for shift, value in logits.items():  # differences are exact: the same draws for every shift
        assert value - base == pytest.approx(-(shift - 0.1) ** 2 + 0.01, abs=1e-5)
    assert noise == pytest.approx(1.0, abs=0.05)


def test_push_phase_keeps_the_push() -> None:
    raw = torch.zeros(3, 16)
    raw[:, 2], raw[:, 5] = torch.tensor([0.43, 0.55, 0.43]), torch.tensor([0.425, 0.425, 0.30])
    raw[:, 6:8] = torch.tensor([[0.04, 0.0], [0.04, 0.0], [0.04, 0.0]])
    assert push_phase(raw).tolist() == [True, False, False]  # gripper above the block; block off the table


def test_push_steps_summarises_the_push_only() -> None:
    raw = torch.zeros(4, 16)
    raw[:, 2], raw[:, 5] = 0.43, torch.tensor([0.425, 0.425, 0.425, 0.30])  # the last block is off the table
    raw[:, 6:8] = torch.tensor([[0.04, 0.0], [0.0, 0.05], [0.2, 0.0], [0.04, 0.0]])  # the third is 20 cm away
    act = torch.tensor([[0.1, 9.0, 9.0], [0.3, 9.0, 9.0], [5.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    seen = []
    line = push_steps("buffer", raw, act, lambda o, a: seen.append(len(o)) or 0.25)
    # x actions 0.1 and 0.3: mean 0.2, sample std sqrt(0.02) = 0.141
    assert line == "buffer: n 2, x action +0.200 ± 0.141, D 0.250" and seen == [2]
    assert push_steps("agent", raw[2:], act[2:], lambda o, a: 1.0) == "agent: n 0"


def test_action_sensitivity_runs_on_a_checkpoint(final_checkpoint: Path) -> None:
    out = action_sensitivity([str(final_checkpoint), "--envs", "2", "--steps", "5", "--draws", "2",
                              "--shifts", "0.5"])
    assert out["pairs"] == 10 and set(out["mean_logit"]) == {"+0", "+0.5"} and out["one_draw_noise"] > 0
    torch.rand(7)  # whatever the process drew before, the same --seed gives the same pairs and scores
    assert action_sensitivity([str(final_checkpoint), "--envs", "2", "--steps", "5", "--draws", "2",
                               "--shifts", "0.5"]) == out
    with pytest.raises(SystemExit, match="--dim must be in \\[0, 3\\), got 3"):
        action_sensitivity([str(final_checkpoint), "--envs", "1", "--steps", "2", "--dim", "3"])


def test_support_excess_is_the_margin_the_library_gate_needs() -> None:
    """A pair passes ExploratorySplit(support_margin=m) exactly when probes.support's largest excess is <= m."""
    torch.manual_seed(0)
    expert, obs = torch.randn(50, 4), 2 * torch.randn(200, 4)
    largest = support_excess(obs, expert).amax(-1)
    for m in (0.0, 0.5, 1.5):
        split = ExploratorySplit(tau_min=0.0, support_margin=m)
        split.update_support(expert)
        batch = TensorDict(disc_logit=torch.full((200, 1), 5.0), observation=obs, action=torch.zeros(200, 1),
                           batch_size=[200])
        assert torch.equal(split(batch)["exploratory"].squeeze(-1), largest <= m)
    assert 0 < (largest <= 0.5).sum() < 200  # the margins above split the pairs: the test has bite


def test_probe_support_reports_admitted_shares(final_checkpoint: Path) -> None:
    ckpt = torch.load(final_checkpoint, weights_only=True)
    out = probe_support(ckpt, envs=2, margins=[1.0, 100.0])
    assert out["pairs"] == 120 and out["tau"] == 0.9 and out["pairs_admitted"]["100.0"] == 1.0
    assert 0.0 <= out["pairs_admitted"]["1.0"] <= 1.0 and len(out["entries_most_outside_1.0"]) == 4
    with pytest.raises(ValueError, match="needs a diffusion-classifier run .* got 'gail'"):
        probe_support({**ckpt, "config": {**ckpt["config"], "method": "gail"}}, envs=1, margins=[1.0])


def test_action_std_from_replaces_only_the_log_std(final_checkpoint: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import evaluate as evaluate_module

    own = evaluate_checkpoint(final_checkpoint, episodes=2, seed=3)
    assert evaluate_checkpoint(final_checkpoint, episodes=2, seed=3, action_std_from=final_checkpoint) == own
    ckpt = torch.load(final_checkpoint, weights_only=True)
    ckpt["actor"][evaluate_module.LOG_STD] = torch.full_like(ckpt["actor"][evaluate_module.LOG_STD], -7.0)
    other = tmp_path / "narrow.pt"
    torch.save(ckpt, other)
    seen = []
    real = evaluate_module.frozen_policy_env
    monkeypatch.setattr(evaluate_module, "frozen_policy_env",
                        lambda c, *a, **k: (seen.append(c["actor"]), real(c, *a, **k))[1])
    evaluate_checkpoint(final_checkpoint, episodes=2, seed=3, action_std_from=other)
    original = torch.load(final_checkpoint, weights_only=True)["actor"]
    assert torch.equal(seen[0][evaluate_module.LOG_STD], torch.full_like(original[evaluate_module.LOG_STD], -7.0))
    assert all(torch.equal(seen[0][k], v) for k, v in original.items() if k != evaluate_module.LOG_STD)


def test_success_values_reads_the_checkpoints_critic(final_checkpoint: Path, tmp_path: Path) -> None:
    """With the critic's head set to V = -0.25 everywhere, every value the probe reports is -0.25, and it plays
    the episodes of recipes/evaluate.py (the same success rate, seed for seed)."""
    ckpt = torch.load(final_checkpoint, weights_only=True)
    critic = dict(ckpt["critic"], **{"module.head.weight": torch.zeros(1, ckpt["critic"]["module.head.weight"]
                                                                       .shape[-1]),
                                     "module.head.bias": torch.tensor([-0.25])})
    path = tmp_path / "constant_critic.pt"
    torch.save({**ckpt, "critic": critic}, path)
    out = success_values(path, episodes=3, seed=5)
    assert out["state_value_mean"] == pytest.approx(-0.25)
    assert out["success_rate"] == evaluate_checkpoint(final_checkpoint, episodes=3, seed=5)["success_rate"]
    if out["success_rate"] > 0:
        assert out["success_value_mean"] == pytest.approx(-0.25) and out["success_value_positive"] == 0.0
    else:
        assert math.isnan(out["success_value_mean"]) and math.isnan(out["success_value_positive"])
    torch.save({k: v for k, v in ckpt.items() if k != "critic"}, tmp_path / "bc.pt")
    with pytest.raises(ValueError, match="needs an adversarial run's checkpoint \\(with a 'critic'\\)"):
        success_values(tmp_path / "bc.pt", episodes=1)


def test_memorisation_probe_holds_out_pairs_the_run_never_trained_on(final_checkpoint: Path) -> None:
    ckpt = torch.load(final_checkpoint, weights_only=True)
    cfg = Config.from_saved(ckpt["config"])
    train_pairs, heldout = split_demos(cfg, heldout=300, seed=1)
    n_total = load_demos(cfg.task).shape[0]
    assert train_pairs.shape[0] == int(n_total * cfg.demo_fraction) and heldout.shape[0] == 300
    assert not set(train_pairs["row"].tolist()) & set(heldout["row"].tolist())
    assert torch.equal(train_pairs["observation"], subset_demos(load_demos(cfg.task), cfg.demo_fraction,
                                                                 seed=cfg.seed)["observation"])
    result = memorisation(ckpt, heldout=300, draws=2, seed=1)
    assert result == memorisation(ckpt, heldout=300, draws=2, seed=1)  # seeded draws: reproducible
    assert 0.0 < result["d_train"] < 1.0 and 0.0 < result["d_heldout"] < 1.0
    assert result["gap"] == pytest.approx(result["d_train"] - result["d_heldout"])
    assert result["n_heldout"] == 300.0


def test_mean_d_averages_sigmoids_of_single_draws() -> None:
    class Fixed(torch.nn.Module):  # logit = first observation feature + N(0, 1) noise
        def forward(self, td):
            return td.set("disc_logit", td["observation"][..., 0] + torch.randn(td.shape))

    obs, act = torch.tensor([[0.0], [2.0]]), torch.zeros(2, 1)
    torch.manual_seed(3)
    expected = torch.stack([torch.sigmoid(obs[:, 0] + torch.randn(2)) for _ in range(4)]).mean(0)
    assert torch.allclose(mean_d(Fixed(), obs, act, draws=4, seed=3), expected)


def test_memorisation_probe_needs_held_out_pairs(final_checkpoint: Path) -> None:
    ckpt = torch.load(final_checkpoint, weights_only=True)
    ckpt["config"] = {**ckpt["config"], "demo_fraction": 1.0}
    with pytest.raises(ValueError, match="demo_fraction 1.0 leaves no held-out pair"):
        memorisation(ckpt, heldout=10)


@pytest.fixture(scope="module")
def buffered_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A FetchPush smoke run with tau_min = 0: every agent pair is exploratory, so its buffer is full."""
    out = tmp_path_factory.mktemp("buffered")
    cfg = apply_preset(Config.from_flat(task="fetchpush"), "smoke").replace(
        output_dir=str(out), logger="none", progress=False, tau_min=0.0)
    train(cfg)
    return out / cfg.name / "final.pt"


def test_buffer_ablation_copies_start_from_the_checkpoint_and_diverge(buffered_checkpoint: Path) -> None:
    small = [str(buffered_checkpoint), "--agent-envs", "4", "--draws", "2"]
    untrained = buffer_ablation(small + ["--updates", "0"])
    assert [r["d"] for r in untrained] == ["checkpoint", "with", "without"]
    keys = ("d_expert", "d_buffer", "d_policy_push", "d_policy_other_on_table", "d_policy_off_table")
    for row in untrained[1:]:  # no update: both copies are the checkpoint's D, scored with the same draws
        assert all(row[k] == untrained[0][k] or (math.isnan(row[k]) and math.isnan(untrained[0][k])) for k in keys)
    assert 0.0 < untrained[0]["d_buffer"] < 1.0 and untrained[0]["policy_pairs"] == 240
    trained = buffer_ablation(small + ["--updates", "3"])
    with_buffer, without = trained[1], trained[2]
    assert with_buffer["d_expert"] != without["d_expert"] and with_buffer["d_buffer"] != without["d_buffer"]
    assert trained[0]["d_expert"] == untrained[0]["d_expert"]  # the checkpoint's own D is left as it was
    # the policy's pairs come from --seed alone, not from what the process drew before
    assert trained[0]["d_policy_other_on_table"] == untrained[0]["d_policy_other_on_table"]


def test_buffer_ablation_rejects_negative_updates(buffered_checkpoint: Path) -> None:
    with pytest.raises(SystemExit, match="--updates must be >= 0, got -1"):
        buffer_ablation([str(buffered_checkpoint), "--updates", "-1"])


def test_a_restored_split_has_the_runs_own_options() -> None:
    # restore builds the split through build.py as the loop does: a run with tau_min 0.8 and a support margin
    # probes with them, not with the defaults (0.9, no support test)
    cfg = {"task": "fetchpush", "explore_capacity": 5, "tau_min": 0.8, "explore_support_margin": 0.5}
    split = ExploratorySplit(capacity=5, tau_min=0.8, support_margin=0.5)
    run = restore_run({"config": cfg, "split": split.state_dict()})
    assert (run.split.tau_min, run.split.support_margin, run.split.tau) == (0.8, 0.5, 0.8)


def test_a_restored_normaliser_and_actor_are_built_with_the_runs_own_options(final_checkpoint: Path) -> None:
    # the normaliser and the actor come from build.py's builders too: a run with other normaliser rules and
    # another policy width restores with them (its statistics and weights then load into them)
    ckpt = torch.load(final_checkpoint, weights_only=False)
    run = restore_run({**ckpt, "config": {**ckpt["config"], "obs_norm_counting": "per_env_step",
                                          "obs_norm_scale": "add_eps", "obs_norm_decay": 0.999}})
    vecnorm = run.vecnorm
    assert (vecnorm.counting, vecnorm.scale_rule, vecnorm.decay) == ("per_env_step", "add_eps", 0.999)
    assert vecnorm.frozen
    from edail_common.restore import frozen_policy_env

    wide = {**ckpt, "config": {**ckpt["config"], "ppo_hidden": 2 * ckpt["config"]["ppo_hidden"]}}
    with pytest.raises(RuntimeError, match="size mismatch"):  # built as the config says, so the weights do not fit
        frozen_policy_env(wide, 1, seed=0)
    env, actor = frozen_policy_env(ckpt, 1, seed=0)
    env.close()
    assert all(torch.equal(value, ckpt["actor"][key]) for key, value in actor.state_dict().items())
