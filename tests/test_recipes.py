"""Smoke runs of every recipe, the W&B-offline default, checkpoints, exact resume and CPU determinism."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

from edail_common import Config, parse_args, train
from edail_common.config import apply_preset


def rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]


def strip_timing(records: list[dict]) -> list[dict]:
    """Drop wall-clock metrics; NaN (an empty set's mean) becomes a string so that == compares it."""
    return [{k: "nan" if v != v else v for k, v in r.items() if not k.startswith("time/")} for r in records]


def smoke(tmp_path: Path, **overrides) -> Config:
    base = apply_preset(Config.from_flat(task="fetchpush"), "smoke")
    return base.replace(output_dir=str(tmp_path), logger="none", progress=False, **overrides)


def test_main_command_smoke_writes_offline_wandb_run_and_checkpoint(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB")}
    env["HOME"] = str(tmp_path)  # no ~/.netrc: the W&B run must go offline by itself
    out = subprocess.run([sys.executable, "recipes/edail_fetchpush.py", "--preset", "smoke",
                          "--output-dir", str(tmp_path / "runs"), "--progress", "false"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert not out.stderr.strip(), out.stderr[-3000:]  # no warning or notice a user cannot act on
    run = tmp_path / "runs" / "edail_fetchpush_0.01_s0"
    assert (run / "final.pt").is_file() and (run / "checkpoint.pt").is_file()
    offline = list((run / "wandb").glob("offline-run-*"))
    assert offline and list(offline[0].glob("*.wandb")), "expected an offline W&B run"
    records = rows(run)
    assert any("eval/success_rate" in r for r in records)
    for key in ("disc/loss", "disc/tau", "disc/buffer_size", "disc/exploratory_fraction", "reward/mean",
                "reward/std", "time/fps", "ppo/loss_objective", "disc/accuracy_expert", "disc/expert_obs_absmax"):
        assert key in records[0], key
    probe = subprocess.run([sys.executable, "recipes/probe.py", "exploratory", str(run / "final.pt"), "--draws", "2",
                            "--agent-envs", "2"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr[-3000:]
    assert "with the block below the table" in probe.stdout and "expert subset: D 0." in probe.stdout
    assert "agent pairs 120, " in probe.stdout and "agent on-table: D 0." in probe.stdout
    assert "push steps, with the checkpoint's D: expert subset: n " in probe.stdout


@pytest.mark.parametrize("recipe", ["edail_maze2d", "edail_hopper", "edail_walker"])
def test_other_recipes_smoke(tmp_path: Path, recipe: str) -> None:
    module = __import__(recipe)
    cfg = parse_args(module.CONFIG, ["--preset", "smoke", "--output-dir", str(tmp_path), "--logger", "csv",
                                     "--progress", "false"])
    result = train(cfg)
    assert set(result) >= {"eval/success_rate", "eval/return", "eval/episode_length"}
    assert (tmp_path / cfg.name / "final.pt").is_file()


def test_resume_continues_exactly(tmp_path: Path) -> None:
    # tau_min = 0: every agent pair is exploratory, so the checkpoint holds a non-empty buffer to restore;
    # env states are not checkpointed, so an exact resume needs the envs reset at every checkpoint
    full = smoke(tmp_path / "full", total_frames=2048, checkpoint_interval=1024, keep_checkpoints=True,
                 tau_min=0.0, reset_at_checkpoint=True)
    train(full)
    reference = strip_timing(rows(tmp_path / "full" / full.name))
    ckpt = tmp_path / "full" / full.name / "checkpoint_1024.pt"
    resumed_cfg = parse_args(Config(), ["--resume", str(ckpt), "--output-dir", str(tmp_path / "resumed")])
    assert resumed_cfg.total_frames == 2048 and resumed_cfg.seed == full.seed
    train(resumed_cfg)
    assert next(r for r in reference if r["frames"] == 1024)["disc/buffer_size"] > 0
    resumed = strip_timing(rows(tmp_path / "resumed" / full.name))
    after = [r for r in reference if r["frames"] > 1024]
    assert [r for r in resumed if r["frames"] > 1024] == after and after
    # the final state, not only the metrics: every network, optimiser, buffer, statistic and the RNG
    final_full = load_state(tmp_path / "full" / full.name / "final.pt")
    final_resumed = load_state(tmp_path / "resumed" / full.name / "final.pt")
    assert {"actor", "critic", "disc", "disc_optim", "ppo", "split", "reward", "vecnorm", "rng"} <= set(final_full)
    assert_same_state(final_resumed, final_full)


def load_state(path: Path) -> dict:
    import torch
    state = torch.load(path, weights_only=False)
    state.pop("config")  # holds the output directory and the resume path
    return state


def assert_same_state(a, b, where: str = "") -> None:
    """Exact equality of two nested checkpoint states (tensors with torch.equal, the rest with ==)."""
    import torch
    if isinstance(a, dict):
        assert set(a) == set(b), (where, set(a) ^ set(b))
        for key in a:
            assert_same_state(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{where}[{i}]")
    elif torch.is_tensor(a):
        assert torch.equal(a, b), where
    else:
        assert a == b, where


def test_same_seed_same_metrics_and_another_seed_another_run(tmp_path: Path) -> None:
    a, b, c = smoke(tmp_path / "a"), smoke(tmp_path / "b"), smoke(tmp_path / "c", seed=1)
    for cfg in (a, b, c):
        train(cfg)
    assert strip_timing(rows(tmp_path / "a" / a.name)) == strip_timing(rows(tmp_path / "b" / b.name))
    final = {cfg.run.output_dir: load_state(Path(cfg.run.output_dir) / cfg.name / "final.pt") for cfg in (a, b, c)}
    assert_same_state(final[a.run.output_dir], final[b.run.output_dir])
    other = strip_timing(rows(tmp_path / "c" / c.name))
    assert [r["frames"] for r in other] == [r["frames"] for r in strip_timing(rows(tmp_path / "a" / a.name))]
    assert other != strip_timing(rows(tmp_path / "a" / a.name))
    with pytest.raises(AssertionError):
        assert_same_state(final[c.run.output_dir], final[a.run.output_dir])


def test_fetchpush_command_runs_the_tuned_preset_and_reference_undoes_it() -> None:
    import edail_fetchpush
    from edail_common.config import PRESETS

    base, preset = edail_fetchpush.CONFIG, edail_fetchpush.PRESET
    default = parse_args(base, [], preset=preset).flat()
    assert preset == "tuned" and default["preset"] == "tuned"
    assert {k: default[k] for k in PRESETS["tuned"]} == PRESETS["tuned"]  # e.g. num_envs 8, ppo_lr 3e-5
    reference = parse_args(base, ["--preset", "reference"], preset=preset).flat()
    assert reference == {**base.flat(), **PRESETS["reference"], "preset": "reference"}  # not stacked on tuned
    assert (reference["num_envs"], reference["ppo_lr"], reference["bootstrap_truncation"]) == (32, 1e-4, False)
    smoke = parse_args(base, ["--preset", "smoke", "--seed", "3"], preset=preset).flat()
    assert smoke["num_envs"] == 2 and smoke["ppo_lr"] == 1e-4 and smoke["seed"] == 3


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="--demo-fraction must be in \\(0, 1\\]"):
        Config.from_flat(demo_fraction=0.0)
    with pytest.raises(ValueError, match="--bias must be finite"):
        Config.from_flat(bias=float("inf"))
    with pytest.raises(ValueError, match="--tau-min must be in \\[0, 1\\]"):
        Config.from_flat(tau_min=1.5)
    with pytest.raises(ValueError, match="unknown preset 'fast'; valid presets: smoke"):
        parse_args(Config(), ["--preset", "fast"])
    with pytest.raises(ValueError, match="--num-envs must be > 0, got 0"):
        Config.from_flat(num_envs=0)
    with pytest.raises(ValueError, match="--reward-draws must be > 0, got 0"):
        Config.from_flat(reward_draws=0)
    with pytest.raises(ValueError, match="--obs-norm-decay must be in \\(0, 1\\]"):
        Config.from_flat(obs_norm_decay=0.0)
    with pytest.raises(ValueError, match="--obs-clip must be >= 0, got -1.0"):
        Config.from_flat(obs_clip=-1.0)


def test_default_normaliser_is_the_references_vecnormalize() -> None:
    """The recipes' default normaliser is the reference's VecNormalize: count-based statistics, clip +-10,
    in the Config and in ``make_train_env`` alike."""
    from edail_common.build import env_vecnorm, make_train_env
    from torchrl.envs import ClipTransform

    cfg = Config()
    assert (cfg.env.obs_norm_decay, cfg.env.obs_clip) == (1.0, 10.0)
    env = make_train_env("maze2d", num_envs=2, seed=0)
    try:
        assert env_vecnorm(env).decay == 1.0
        clips = [t for t in env.transform if isinstance(t, ClipTransform)]
        assert len(clips) == 1 and (clips[0].low.item(), clips[0].high.item()) == (-10.0, 10.0)
    finally:
        env.close()


def test_default_exploratory_capacity_is_the_references() -> None:
    """The buffer holds the reference's 1024 pairs, in the Config, in the library's default and in the split
    the loop builds; a saved config keeps the capacity it ran with."""
    from edail_common.build import build_components
    from torchrl.data import Bounded

    from edail_trl.exploration import ExploratorySplit

    assert Config().edail.capacity == 1024 == ExploratorySplit().capacity
    spec = Bounded(-1.0, 1.0, shape=(2,))
    comps = build_components(Config.from_flat(task="maze2d"), obs_dim=6, act_dim=2, action_spec=spec)
    assert comps.split.capacity == 1024
    saved = Config.from_flat(task="maze2d", explore_capacity=4096).flat()
    assert Config.from_saved(saved).edail.capacity == 4096


def test_obs_norm_options_reach_env_and_expert_batches() -> None:
    """``obs_norm_decay=1`` is count-based (every frame weighs the same); ``obs_clip`` clips the env's
    normalised observations and the expert batches alike."""
    import torch
    from edail_common.build import env_vecnorm, make_train_env
    from tensordict import TensorDict
    from edail_trl import StableVecNorm, normalize_observation

    env = make_train_env("maze2d", num_envs=2, seed=0, obs_norm_decay=1.0, obs_clip=0.5)
    vecnorm = env_vecnorm(env)
    rollout = env.rollout(20, break_when_any_done=False)
    assert rollout["observation"].abs().max() <= 0.5 and (rollout["observation"].abs() == 0.5).any()
    expert = TensorDict(observation=torch.full((3, 6), 100.0), batch_size=[3])
    assert torch.equal(normalize_observation(expert, vecnorm, clip=0.5)["observation"], torch.full((3, 6), 0.5))
    env.close()

    count_based = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True)
    ema = StableVecNorm(in_keys=["observation"], decay=0.9999, reduce_batch_dims=True)  # an earlier default
    for vn in (count_based, ema):
        vn._maybe_stateful_init(TensorDict(observation=torch.zeros(8, 1), batch_size=[8]))
        for value, steps in ((0.0, 5000), (1.0, 1250)):  # 40k frames of 0, then 10k frames of 1
            for _ in range(steps):
                vn._stateful_update(TensorDict(observation=torch.full((8, 1), value), batch_size=[8]))
    assert count_based.loc["observation"].item() == pytest.approx(0.2, abs=1e-4)  # 10k of 50k frames
    # the EMA's memory is ~1/(1-decay) = 10k *frames* (VecNormV2 decays once per frame of the batch)
    decay = 0.9999
    assert ema.loc["observation"].item() == pytest.approx((1 - decay**10_000) / (1 - decay**50_000), abs=1e-4)


def test_exploratory_extent_hand_computed() -> None:
    """Mean largest |normalised feature| of the selected exploratory pairs vs the (normalised) expert set:
    selected pair [5, -3] -> 5; expert [0.5, 2] and [0, 0] -> (2 + 0) / 2 = 1; no selected pair -> NaN."""
    import math

    import torch
    from edail_common.split_step import exploratory_extent
    from tensordict import TensorDict

    batch = TensorDict(observation=torch.tensor([[[5.0, -3.0], [-9.0, 0.0]]]),
                       exploratory=torch.tensor([[[True], [False]]]), batch_size=[1, 2])
    expert = TensorDict(observation=torch.tensor([[0.5, 2.0], [0.0, 0.0]]), batch_size=[2])
    out = exploratory_extent(batch, expert)
    assert out == {"disc/exploratory_obs_absmax": 5.0, "disc/expert_obs_absmax": 1.0}
    batch["exploratory"] = torch.zeros_like(batch["exploratory"])
    assert math.isnan(exploratory_extent(batch, expert)["disc/exploratory_obs_absmax"])


def test_reward_draws_builds_the_rollout_scorer(tmp_path: Path) -> None:
    """``reward_draws = K > 1`` builds the reward's re-scorer, the mean of K calls of the trained D; K = 1 keeps
    the logit of step 4's one draw (an identity); a smoke run with K = 3 trains end to end."""
    import torch
    from edail_common.build import build_components
    from edail_trl.discriminators import DrawAveragedLogit
    from torchrl.data import Bounded

    spec = Bounded(-1.0, 1.0, shape=(3,))
    one = build_components(smoke(tmp_path), 16, 3, spec)
    batch = TensorDict(disc_logit=torch.ones(2, 1), batch_size=[2])
    assert one.rescore(batch) is batch and torch.equal(batch["disc_logit"], torch.ones(2, 1))
    three = build_components(smoke(tmp_path, reward_draws=3), 16, 3, spec)
    assert isinstance(three.rescore, DrawAveragedLogit) and three.rescore.module is three.disc
    assert three.rescore.num_draws == 3
    assert "eval/success_rate" in train(smoke(tmp_path, reward_draws=3))


def components_and_rollout(cfg: Config):
    """A 2-env training env of ``cfg``'s task (the caller closes it), the recipe's components and a 16-step
    rollout of its untrained actor."""
    import torch
    from edail_common.build import build_components, make_train_env

    env = make_train_env(cfg.task, 2, 0)
    comps = build_components(cfg, 16, 3, env.action_spec)
    with torch.no_grad():
        batch = env.rollout(16, comps.actor, break_when_any_done=False)
    return env, comps, batch


def test_split_reads_one_draw_and_reward_reads_the_draw_mean(tmp_path: Path) -> None:
    """In ``imitation_update`` the exploratory split scores with ``comps.disc`` (one draw, the reference's
    selection) and the reward with ``comps.rescore``: here disc says logit +10 (every pair >= tau) and the scorer
    -10, so every pair is exploratory and the raw reward is -10 + b."""
    import torch
    from edail_common.build import env_vecnorm
    from edail_common.loop import imitation_update

    cfg = smoke(tmp_path, reward_draws=4, reward_norm=False)
    env, comps, batch = components_and_rollout(cfg)
    try:
        expert = TensorDict(observation=torch.randn(64, 16), action=torch.randn(64, 3), batch_size=[64])
        constant = lambda value: lambda td: td.set("disc_logit", torch.full((*td.batch_size, 1), value))  # noqa: E731
        comps.disc, comps.rescore = constant(10.0), constant(-10.0)  # the loss keeps the real discriminator
        imitation_update(cfg, comps, batch, expert, env_vecnorm(env), batch.numel())
    finally:
        env.close()
    assert batch["exploratory"].all()
    assert torch.allclose(batch["next", "reward"], torch.full_like(batch["next", "reward"], -10.0 + cfg.edail.bias))


def test_support_margin_gates_the_split_with_the_expert_box(tmp_path: Path) -> None:
    """``explore_support_margin > 0``: ``imitation_update`` gives the split the expert set's box in the batch's
    normalised units. With every expert state equal to the batch's first state and D saying "exploratory" to
    all, exactly the pairs within the margin of that state in every entry are selected."""
    import torch
    from edail_common.build import env_vecnorm
    from edail_common.loop import imitation_update

    cfg = smoke(tmp_path, explore_support_margin=0.5, reward_norm=False)
    env, comps, batch = components_and_rollout(cfg)
    try:
        vecnorm = env_vecnorm(env)
        loc, scale = (t["observation"] for t in vecnorm._get_loc_scale())
        first = batch["observation"][0, 0]
        expert = TensorDict(observation=(first * scale + loc).expand(64, 16).clone(), action=torch.zeros(64, 3),
                            batch_size=[64])
        comps.disc = lambda td: td.set("disc_logit", torch.full((*td.batch_size, 1), 10.0))
        imitation_update(cfg, comps, batch, expert, vecnorm, batch.numel())
    finally:
        env.close()
    inside = ((batch["observation"] - first).abs() <= 0.5 + 1e-4).all(-1, keepdim=True)
    assert batch["exploratory"][0, 0].item() and torch.equal(batch["exploratory"], inside)
    assert 0 < inside.sum() < inside.numel()  # the gate removed some pairs D would have admitted
    with pytest.raises(ValueError, match="--explore-support-margin must be >= 0, got -0.5"):
        Config.from_flat(explore_support_margin=-0.5)


def test_a_method_without_exploratory_positives_splits_nothing(tmp_path: Path) -> None:
    """DRAIL's step 4 is :class:`NoSplit`: with D saying "exploratory" to every pair, no pair is marked, the buffer
    stays empty and the logged fraction is 0; EDAIL's is the gated split, which marks them all."""
    import torch
    from edail_common.build import env_vecnorm
    from edail_common.loop import imitation_update
    from edail_common.split_step import GatedSplit, NoSplit

    for method, split_kind, marked in (("drail", NoSplit, False), ("edail", GatedSplit, True)):
        cfg = smoke(tmp_path, method=method, tau_min=0.0, reward_norm=False)
        env, comps, batch = components_and_rollout(cfg)
        try:
            expert = TensorDict(observation=torch.randn(64, 16), action=torch.randn(64, 3), batch_size=[64])
            comps.disc = lambda td: td.set("disc_logit", torch.full((*td.batch_size, 1), 10.0))
            metrics, _ = imitation_update(cfg, comps, batch, expert, env_vecnorm(env), batch.numel())
        finally:
            env.close()
        assert isinstance(comps.explore, split_kind), method
        assert ("exploratory" in batch.keys()) == marked and (len(comps.split) > 0) == marked, method
        assert metrics["disc/exploratory_fraction"] == float(marked), method


def test_a_gated_split_needs_its_rule_exactly_when_the_split_reads_one() -> None:
    from edail_common.split_step import GatedSplit

    from edail_trl.exploration import ExploratorySplit

    with pytest.raises(ValueError, match="give an admissible rule exactly when the split has an admit_key "
                                         r"\(admit_key='admissible', rule given: False\)"):
        GatedSplit(ExploratorySplit(admit_key="admissible"))
    with pytest.raises(ValueError, match="admit_key=None, rule given: True"):
        GatedSplit(ExploratorySplit(), admissible=lambda obs: obs[..., 0] > 0)


def test_explore_admissible_keeps_fallen_blocks_out_of_the_exploratory_set(tmp_path: Path) -> None:
    """``explore_admissible``: ``imitation_update`` maps the batch's normalised observations back to raw ones
    and the split admits only pairs the task's rule accepts (FetchPush: block on the table). With D saying
    "exploratory" to all and the block of some pairs moved below the table, exactly those are refused."""
    import torch
    from edail_common.build import env_vecnorm
    from edail_common.loop import imitation_update

    from edail_trl import denormalize_observation
    from edail_trl.envs.fetch_push import BLOCK_Z_INDEX, TABLE_TOP_Z

    cfg = smoke(tmp_path, explore_admissible=True, reward_norm=False)
    env, comps, batch = components_and_rollout(cfg)
    try:
        vecnorm = env_vecnorm(env)
        loc, scale = (t["observation"] for t in vecnorm._get_loc_scale())
        raw = batch["observation"].double() * scale + loc  # what the rule must read: raw units
        back = denormalize_observation(batch.select("observation"), vecnorm)["observation"]
        assert back.dtype == torch.float32 and torch.allclose(back.double(), raw)
        fallen = torch.zeros(batch.shape, dtype=torch.bool)
        fallen[0, 3:7] = fallen[1, 10] = True
        z = (TABLE_TOP_Z - 0.05 - loc[BLOCK_Z_INDEX]) / scale[BLOCK_Z_INDEX]  # 5 cm below the table top
        batch["observation"][..., BLOCK_Z_INDEX][fallen] = z.float()
        comps.disc = lambda td: td.set("disc_logit", torch.full((*td.batch_size, 1), 10.0))
        expert = TensorDict(observation=torch.randn(64, 16), action=torch.randn(64, 3), batch_size=[64])
        imitation_update(cfg, comps, batch, expert, vecnorm, batch.numel())
    finally:
        env.close()
    assert torch.equal(batch["exploratory"].squeeze(-1), ~fallen)
    assert torch.equal(batch["admissible"], ~fallen)
    with pytest.raises(ValueError, match="task 'maze2d' has no admissible-state rule; tasks with one: fetchpush"):
        from edail_common.build import build_components
        build_components(cfg.replace(task="maze2d"), 6, 2, None)


@pytest.mark.parametrize("method", ["edail", "drail", "drail-positive", "diffail", "gail", "bc",
                                    "edail-explore-only", "edail-asym-only", "smiling"])
def test_every_method_runs_a_smoke_iteration(tmp_path: Path, method: str) -> None:
    cfg = apply_preset(Config.from_flat(task="maze2d", method=method), "smoke").replace(
        output_dir=str(tmp_path), logger="none", progress=False)
    result = train(cfg)
    assert "eval/success_rate" in result
    run = tmp_path / cfg.name
    assert (run / "final.pt").is_file()
    saved = json.loads((run / "config.json").read_text())
    if method in ("drail", "edail-explore-only", "gail", "diffail", "smiling"):
        assert saved["bias"] == 0.0
    if method == "drail-positive":  # the DRAIL code's airl-positive: log-odds + 20
        assert saved["bias"] == 20.0
    assert Config.from_saved(saved).exploratory == (method in ("edail", "edail-explore-only"))  # the method's


@pytest.mark.parametrize("recipe,obs_dim,act_dim", [("edail_handrotate", 68, 20), ("edail_antreach", 132, 8)])
def test_hand_and_ant_recipes_smoke_on_stand_in_demos(tmp_path: Path, recipe: str, obs_dim: int,
                                                      act_dim: int) -> None:
    """Their expert datasets are a later issue: this runs the recipe end to end on random stand-in pairs."""
    import numpy as np
    from edail_trl.data import save_demos

    n = 300
    rng = np.random.default_rng(0)
    path = tmp_path / "stand_in.npz"
    save_demos(path, observation=rng.normal(size=(n, obs_dim)).astype(np.float32),
               action=rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
               next_observation=rng.normal(size=(n, obs_dim)).astype(np.float32),
               done=np.zeros(n, bool), episode=np.zeros(n, np.int64), task=recipe.split("_")[1])
    module = __import__(recipe)
    cfg = parse_args(module.CONFIG, ["--preset", "smoke", "--output-dir", str(tmp_path), "--logger", "none",
                                     "--progress", "false", "--demos", str(path), "--init-noise", "0.01"])
    result = train(cfg)
    assert set(result) >= {"eval/success_rate", "eval/return"}


def test_train_end_on_success_false_runs_training_episodes_to_the_time_limit() -> None:
    """``--train-end-on-success false`` reaches the training envs of tasks that end at success, and only those:
    the phased expert's FetchPush episode then succeeds, stays successful and ends at the 60-step limit."""
    from edail_common.config import Config
    from edail_common.build import train_env_options
    from edail_trl.envs import make_env
    from edail_trl.experts import as_policy, make_expert

    assert train_env_options(Config()) == {}
    assert train_env_options(Config.from_flat(task="hopper", train_end_on_success=False)) == {}
    options = train_env_options(Config.from_flat(train_end_on_success=False))
    assert options == {"end_on_success": False}
    env = make_env("fetchpush", num_envs=1, seed=0, **options)
    try:
        td = env.rollout(60, as_policy(make_expert("fetchpush")), break_when_any_done=False)
    finally:
        env.close()
    success = td["next", "success"].flatten()
    first = int(success.nonzero()[0])
    assert success[first:].all() and not td["next", "terminated"].any()
    assert td["next", "done"].flatten().nonzero().flatten().tolist() == [59]


def test_saved_config_keeps_the_normaliser_it_ran_with(tmp_path: Path) -> None:
    """A checkpoint saved before ``obs_norm_decay``/``obs_clip`` existed ran with the EMA and no clip; resuming
    it (and evaluating it) must not switch it to the new count-based default."""
    import torch

    old = Config().flat()
    del old["obs_norm_decay"], old["obs_clip"]
    assert (Config.from_saved(old).env.obs_norm_decay, Config.from_saved(old).env.obs_clip) == (0.9999, 0.0)
    new = {**old, "obs_norm_decay": 1.0, "obs_clip": 10.0}
    assert (Config.from_saved(new).env.obs_norm_decay, Config.from_saved(new).env.obs_clip) == (1.0, 10.0)
    path = tmp_path / "checkpoint.pt"
    torch.save({"config": old}, path)
    cfg = parse_args(Config(), ["--resume", str(path), "--seed", "7"])
    assert (cfg.env.obs_norm_decay, cfg.env.obs_clip, cfg.seed) == (0.9999, 0.0, 7)


SCRIPTS = sorted(str(p.relative_to(ROOT / "recipes")) for p in [*(ROOT / "recipes").glob("*.py"),
                                                                  *(ROOT / "recipes" / "expert_search").glob("*.py")]
                 if 'if __name__ == "__main__":' in p.read_text())  # not the modules the scripts import
PROBES = sorted(p.stem for p in (ROOT / "recipes" / "probes").glob("*.py") if p.stem != "__init__")


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_script_prints_its_help(script: str, monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """``--help`` renders for every script: argparse %-formats help text, so a raw "1 % Push" crashed it."""
    import runpy
    monkeypatch.setattr(sys, "argv", [script, "--help"])
    monkeypatch.syspath_prepend(str((ROOT / "recipes" / script).parent))  # as Python does for a script
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(ROOT / "recipes" / script), run_name="__main__")
    assert exit_info.value.code == 0
    assert "usage:" in capsys.readouterr().out


@pytest.mark.parametrize("probe", PROBES)
def test_every_probe_prints_its_help_and_is_listed(probe: str, monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    import runpy
    monkeypatch.setattr(sys, "argv", ["probe.py", "--help"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(ROOT / "recipes" / "probe.py"), run_name="__main__")
    assert exit_info.value.code == 0 and f"  {probe} " in capsys.readouterr().out
    monkeypatch.setattr(sys, "argv", ["probe.py", probe, "--help"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(ROOT / "recipes" / "probe.py"), run_name="__main__")
    assert exit_info.value.code == 0
    assert f"usage: probe.py {probe}" in capsys.readouterr().out


def test_probe_refuses_an_unknown_probe(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import runpy
    monkeypatch.setattr(sys, "argv", ["probe.py", "nope"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(ROOT / "recipes" / "probe.py"), run_name="__main__")
    assert exit_info.value.code == 2
    assert "probe.py: error: unknown probe 'nope'; probes: action_sensitivity," in capsys.readouterr().err


def test_bootstrap_success_until_switches_the_ppo_update_to_true_terminals(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``bootstrap_success_until`` the updates of batches that reach that many frames use the reference's
    terminals: the smoke run's two 512-frame batches, switched at 1024 frames."""
    from edail_common.build import Components
    from edail_trl.ppo import PPOUpdater

    seen = []
    real = PPOUpdater.update
    monkeypatch.setattr(PPOUpdater, "update", lambda self, batch: (seen.append(self.bootstrap_success),
                                                                   real(self, batch))[1])
    train(smoke(tmp_path, bootstrap_success=True, bootstrap_success_until=1024))
    assert seen == [True, False]
    assert [Components(*[None] * 7, bootstrap_success=b, bootstrap_success_until=u).bootstraps_success(f)
            for b, u, f in [(True, 0, 10**9), (False, 0, 1), (True, 100, 99), (True, 100, 100)]] == [
        True, False, True, False]
    with pytest.raises(ValueError, match="--bootstrap-success-until must be >= 0, got -1"):
        Config.from_flat(bootstrap_success_until=-1)


def test_bootstrap_success_positive_mode_from_the_command_line(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """``--bootstrap-success positive`` reaches the PPO update of a smoke run (which logs the fraction of
    successes it bootstrapped); ``true``/``false`` still parse as booleans; other words are refused."""
    from edail_trl.ppo import PPOUpdater

    assert [parse_args(Config(), ["--bootstrap-success", w]).research.bootstrap_success
            for w in ("positive", "true", "false", "Positive")] == ["positive", True, False, "positive"]
    with pytest.raises(SystemExit):
        parse_args(Config(), ["--bootstrap-success", "always"])
    with pytest.raises(ValueError, match="bootstrap_success must be false, true or positive, got 'always'"):
        Config.from_flat(bootstrap_success="always")
    seen = []
    real = PPOUpdater.update
    monkeypatch.setattr(PPOUpdater, "update", lambda self, batch: (seen.append(self.bootstrap_success),
                                                                   real(self, batch))[1])
    cfg = parse_args(Config(), ["--preset", "smoke", "--bootstrap-success", "positive", "--logger", "csv",
                                "--progress", "false", "--output-dir", str(tmp_path)])
    train(cfg)
    assert seen == ["positive", "positive"]
    rows = [json.loads(line) for line in (tmp_path / cfg.name / "metrics.jsonl").read_text().splitlines()]
    updates = [row for row in rows if "ppo/lr" in row]
    assert len(updates) == 2 and all("ppo/success_bootstrap_fraction" in row for row in updates)


SHARED = ROOT / "recipes" / "edail_common"
EXAMPLES = sorted(p.stem for p in SHARED.glob("*.py") if ">>>" in p.read_text())  # the shared modules with examples


@pytest.mark.parametrize("module", EXAMPLES)
def test_recipe_module_examples_run(module: str) -> None:
    """The docstring examples of the recipes' shared modules run (the library's run in test_nets_diffusion)."""
    import doctest
    import importlib
    result = doctest.testmod(importlib.import_module(f"edail_common.{module}"), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_runs_go_to_edail_runs_when_it_is_set(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("EDAIL_RUNS", raising=False)
    assert Config().run.output_dir == "runs"
    monkeypatch.setenv("EDAIL_RUNS", str(tmp_path))
    assert Config().run.output_dir == str(tmp_path) and parse_args(Config(), []).run.output_dir == str(tmp_path)
    assert parse_args(Config(), ["--output-dir", "elsewhere"]).run.output_dir == "elsewhere"



def test_report_hook_gets_every_evaluation_and_the_checkpoint_written_since(tmp_path: Path) -> None:
    """``train(cfg, report=f)``: what a grid reports to Ray Tune, for the adversarial loop, a stopped run and BC."""
    calls: list[tuple[dict, Path | None]] = []
    cfg = smoke(tmp_path, total_frames=2048, eval_interval=1024, checkpoint_interval=512)
    last = train(cfg, report=lambda metrics, ckpt: calls.append((metrics, ckpt)))
    run = tmp_path / cfg.name
    assert [(m["frames"], c) for m, c in calls] == [(1024, run / "checkpoint.pt"), (2048, run / "checkpoint.pt")]
    evals = [r for r in rows(run) if "eval/success_rate" in r]
    assert [m for m, _ in calls] == [{k: v for k, v in r.items() if k == "frames" or k.startswith("eval/")}
                                     for r in evals]
    assert calls[-1][0] == {"frames": 2048, **last}
    calls.clear()  # stopped after an unreported iteration: its last evaluation, with the checkpoint it stopped on
    stopped = smoke(tmp_path, total_frames=2048, eval_interval=1024, checkpoint_interval=1024, stop_at_frames=1536,
                    run_name="stopped")
    train(stopped, report=lambda metrics, ckpt: calls.append((metrics, ckpt)))
    assert [(m["frames"], c.name) for m, c in calls] == [(1024, "checkpoint.pt"), (1024, "checkpoint.pt")]
    assert load_state(tmp_path / "stopped" / "checkpoint.pt")["frames"] == 1536
    calls.clear()  # no evaluation at the last iteration: the final one, with final.pt
    odd = smoke(tmp_path, total_frames=1536, eval_interval=1024, run_name="odd")
    train(odd, report=lambda metrics, ckpt: calls.append((metrics, ckpt)))
    assert [(m["frames"], c.name) for m, c in calls] == [(1024, "checkpoint.pt"), (1536, "final.pt")]
    calls.clear()
    bc = smoke(tmp_path, method="bc", run_name="bc")
    result = train(bc, report=lambda metrics, ckpt: calls.append((metrics, ckpt)))
    assert calls == [({"frames": 0, **result}, tmp_path / "bc" / "final.pt")]
