"""The recipes' defaults are the reference's training loop (lipengcheng-nudt/EDAIL): one test per point where
they once differed (docs/concepts.md, "Deviations"), against hand-computed values."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import ValueOperator

ROOT = Path(__file__).resolve().parents[1]

import edail_common.loop as loop
import edail_common.run_control as run_control
from edail_common import Config
from edail_common.config import apply_preset
import edail_common.build as build
from edail_common.build import build_components, build_ppo, build_trainer
from edail_trl.discriminators import DiffusionDiscriminator, MLPLogitDiscriminator
from edail_trl.trainer import DiscriminatorTrainer
from edail_trl.policies import make_actor_critic
from edail_trl.exploration import ExploratorySplit

GAMMA = 0.99


def recipe_config(name: str) -> Config:
    return __import__(f"edail_{name}").CONFIG


# --- 1. the time limit: terminal for Fetch, Hand, Maze; its own value where TimeLimit is outermost ---------

def one_step_episodes() -> TensorDict:
    """Two envs, one step each: env 0 hits the time limit, env 1 succeeds. Reward 1, next observations 2 / 3."""
    nxt = TensorDict(observation=torch.tensor([[[2.0]], [[3.0]]]), reward=torch.ones(2, 1, 1),
                     done=torch.ones(2, 1, 1, dtype=torch.bool),
                     terminated=torch.tensor([[[False]], [[True]]]), truncated=torch.tensor([[[True]], [[False]]]),
                     success=torch.tensor([[[False]], [[True]]]), batch_size=[2, 1])
    return TensorDict(observation=torch.zeros(2, 1, 1), action=torch.zeros(2, 1, 1),
                      sample_log_prob=torch.zeros(2, 1), next=nxt, batch_size=[2, 1])


def value_targets(cfg: Config) -> list[float]:
    """GAE value targets of :func:`one_step_episodes` under the PPO update ``cfg`` builds, with a critic
    V(s) = s (so V(s0) = 0, V(s_timeout) = 2, V(s_success) = 3)."""
    torch.manual_seed(0)
    actor, _ = make_actor_critic(1, 1, hidden=4)
    linear = nn.Linear(1, 1)
    with torch.no_grad():
        linear.weight.fill_(1.0)
        linear.bias.zero_()
    critic = ValueOperator(linear, in_keys=["observation"])
    batch = build_ppo(cfg.replace(frames_per_batch=2, num_envs=2), actor, critic).compute_advantage(
        one_step_episodes())
    return batch["value_target"].flatten().tolist()


@pytest.mark.parametrize("task", ["fetchpush", "maze2d", "handrotate"])
def test_time_limit_is_a_terminal_for_end_on_success_tasks(task: str) -> None:
    # the reference's TimeLimitMask never applies (other wrappers sit outside TimeLimit): both targets are r
    assert value_targets(recipe_config(task)) == pytest.approx([1.0, 1.0])


@pytest.mark.parametrize("task", ["hopper", "walker", "antreach"])
def test_time_limit_is_its_own_value_where_the_reference_masks_it(task: str) -> None:
    # the reference's bad_masks: the limit step's target is its own state's value V(s0) = 0, its reward unused
    # (bootstrapping would give 1 + 0.99 * 2); a terminal stays r
    assert value_targets(recipe_config(task)) == pytest.approx([0.0, 1.0])


def test_tuned_preset_bootstraps_the_time_limit_and_positive_successes() -> None:
    # tuned: time limit bootstrapped, success bootstrapped from max(V, 0) = 3
    assert value_targets(apply_preset(recipe_config("fetchpush"), "tuned")) == pytest.approx(
        [1.0 + GAMMA * 2.0, 1.0 + GAMMA * 3.0])


# --- 2. independent (t, eps) draws per class branch ---------------------------------------------------------

class ZeroDenoiser(nn.Module):
    """eps_hat = 0 whatever the label (a parameter only so that the discriminator finds its dtype)."""

    def __init__(self) -> None:
        super().__init__()
        self.unused = nn.Parameter(torch.zeros(()))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, label) -> torch.Tensor:
        return torch.zeros_like(x_t)


def test_independent_draws_give_the_logit_variance_of_two_draws() -> None:
    # eps_hat = 0: L = mean_d(eps^2) per branch; Var(eps^2) = 2, so Var(L- - L+) = 2 * 2 / d with independent
    # draws (d = 19 features: 4 / 19 = 0.2105) and exactly 0 with shared draws
    torch.manual_seed(0)
    cfg = recipe_config("fetchpush")
    disc = build_components(cfg, 16, 3, None).disc
    assert disc.common_noise is False
    disc.denoiser = ZeroDenoiser()
    pairs = TensorDict(observation=torch.zeros(40_000, 16), action=torch.zeros(40_000, 3), batch_size=[40_000])
    logit = disc(pairs.clone())["disc_logit"]
    assert logit.var().item() == pytest.approx(4 / 19, rel=0.04)
    disc.common_noise = True
    assert disc(pairs.clone())["disc_logit"].abs().max().item() == 0.0


def test_untrained_logit_spread_independent_vs_shared_draws() -> None:
    # the recipe's 1024-wide D at initialisation, one pair scored 2,000 times: the draw noise alone gives
    # the independent-draw logit a spread ~50x that of shared draws
    torch.manual_seed(0)
    disc = DiffusionDiscriminator(16, 3, hidden=1024, depth=3)
    pairs = TensorDict(observation=torch.randn(1, 16).expand(2000, 16), action=torch.randn(1, 3).expand(2000, 3),
                       batch_size=[2000])
    with torch.no_grad():
        independent = disc(pairs.clone())["disc_logit"].std().item()
        disc.common_noise = True
        shared = disc(pairs.clone())["disc_logit"].std().item()
    assert 0.3 < independent < 1.0 and shared < 0.05 and independent > 20 * shared


# --- 3. the number of discriminator steps per iteration -----------------------------------------------------

def trainer_of(cfg: Config, split: ExploratorySplit | None = None) -> DiscriminatorTrainer:
    """The recipe's discriminator trainer for ``cfg`` (``build_trainer``), on a small MLP discriminator of
    2-d observations."""
    return build_trainer(cfg, MLPLogitDiscriminator(2, 1, hidden=8),
                         split if split is not None else ExploratorySplit(capacity=1024))


def disc_steps(cfg: Config, num_expert: int, buffer: int = 0) -> dict[str, float]:
    torch.manual_seed(0)
    trainer = trainer_of(cfg)
    if buffer:
        trainer.split.buffer.extend(pairs(buffer, 5.0))
    return trainer.update(pairs(num_expert), pairs(4096))


def pairs(n: int, offset: float = 0.0) -> TensorDict:
    return TensorDict(observation=torch.randn(n, 2) + offset, action=torch.randn(n, 1), batch_size=[n])


@pytest.mark.parametrize("task, num_expert, steps", [
    ("fetchpush", 203, 1),     # 1 epoch x floor(203 / 128)
    ("fetchpush", 2031, 15),   # 10 %: floor(2031 / 128)
    ("hopper", 400, 3),
    ("maze2d", 185, 5),        # 5 epochs x 1
    ("handrotate", 100, 1),    # fewer pairs than a batch: one batch drawn with replacement
])
def test_disc_steps_per_iteration_are_the_references(task: str, num_expert: int, steps: int) -> None:
    assert disc_steps(recipe_config(task), num_expert)["steps"] == steps


def test_tuned_preset_takes_at_least_four_disc_steps() -> None:
    assert disc_steps(apply_preset(recipe_config("fetchpush"), "tuned"), 203)["steps"] == 4


# --- 4. the batch layout: 32 envs x 128 steps, no resets outside episodes -----------------------------------

def test_default_batch_is_32_envs_by_128_steps() -> None:
    cfg = recipe_config("fetchpush")
    train_env, vecnorm, eval_env, _ = build.make_envs(cfg.replace(eval_episodes=1))
    eval_env.close()
    actor, _ = make_actor_critic(16, 3, hidden=8, action_spec=train_env.action_spec)
    collector = build.make_collector(cfg, train_env, actor, vecnorm)
    try:
        batch = next(iter(collector))
    finally:
        build.close_collector(collector)
    assert batch.shape == (32, 128)


def test_no_env_reset_at_a_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    real = run_control.reseed_collector  # RunControl seeds the envs at the start and at a reset boundary

    def recording(cfg: Config, collector, seed: int, *, running: bool) -> None:
        calls.append(seed)
        real(cfg, collector, seed, running=running)

    monkeypatch.setattr(run_control, "reseed_collector", recording)
    base = apply_preset(Config.from_flat(task="maze2d"), "smoke").replace(total_frames=2048,
                               checkpoint_interval=512, eval_interval=0, output_dir=str(tmp_path), logger="none",
                               progress=False)
    loop.train(base.replace(run_name="reference"))
    assert calls == [base.seed]  # once, before the first frame
    calls.clear()
    loop.train(base.replace(run_name="resets", reset_at_checkpoint=True))
    assert calls == [base.seed + k * build.ENV_SEED_STRIDE for k in range(5)]  # and at every boundary


# --- 5. the exploratory positives: the reference's gate, and batches without replacement --------------------

def test_gate_opens_after_floor_n_over_batch_batches() -> None:
    split = ExploratorySplit(capacity=1024)
    trainer, batch_gate = trainer_of(Config(), split), trainer_of(Config.from_flat(explore_gate="batch"), split)
    split.buffer.extend(pairs(128))
    assert not trainer.gate_open(203) and batch_gate.gate_open(203)  # the reference needs more than 1 x 128
    split.buffer.extend(pairs(1))
    assert trainer.gate_open(203) and not trainer.gate_open(400)      # 129 > 128; 129 <= 3 x 128
    split.buffer.extend(pairs(1024))
    assert not trainer.gate_open(2031)  # 10 %: floor(2031 / 128) * 128 = 1920 > capacity, never


def test_before_the_gate_a_second_expert_batch_is_the_extra_positive() -> None:
    out = disc_steps(recipe_config("fetchpush"), 203, buffer=128)
    assert out["explore_gate_open"] == 0.0 and math.isnan(out["d_exploratory"])
    assert out["num_exploratory"] == 0.0
    expert = pairs(203)
    second = list(trainer_of(Config()).expert_standin_batches(expert))
    assert len(second) == 1 and second[0].shape == (128,)
    rows = {tuple(r) for r in expert["observation"].tolist()}
    drawn = [tuple(r) for r in second[0]["observation"].tolist()]
    assert all(r in rows for r in drawn) and len(set(drawn)) == 128  # one shuffled pass: no repeats


def test_tuned_preset_uses_the_buffer_from_one_batch_on_and_nothing_before() -> None:
    tuned = apply_preset(recipe_config("fetchpush"), "tuned")
    assert disc_steps(tuned, 203, buffer=127)["num_exploratory"] == 0.0
    assert disc_steps(tuned, 203, buffer=128)["num_exploratory"] == 128.0


def test_exploratory_batches_are_drawn_without_replacement_per_update() -> None:
    split = ExploratorySplit(capacity=1024)
    split.buffer.extend(TensorDict(observation=torch.arange(300.0)[:, None], action=torch.zeros(300, 1),
                                   batch_size=[300]))
    batches = list(trainer_of(Config(), split).exploratory_batches())
    seen = torch.cat([b["observation"].flatten() for b in batches])
    assert [b.shape[0] for b in batches] == [128, 128] and seen.unique().numel() == 256  # disjoint, drop_last
    out = disc_steps(recipe_config("fetchpush"), 203, buffer=300)
    assert out["explore_gate_open"] == 1.0 and out["num_exploratory"] == 128.0
    assert not math.isnan(out["d_exploratory"])  # the buffer's pairs were scored
    # Maze's 5 epochs share one pass over the buffer: 300 pairs are 2 batches, so the update ends after 2
    assert disc_steps(recipe_config("maze2d"), 185, buffer=300)["steps"] == 2


def test_an_update_takes_at_most_one_step_per_agent_batch() -> None:
    # Maze 10 %: 5 epochs x floor(1852 / 128) = 70 expert batches, but the rollout has 4096 / 128 = 32
    assert disc_steps(recipe_config("maze2d"), 1852)["steps"] == 32


def test_the_update_sets_tau_from_the_first_expert_batches() -> None:
    out = disc_steps(recipe_config("fetchpush"), 203)
    assert out["tau"] == max(out["d_expert"], 0.9)


# --- 6. the preset that keeps the earlier best configuration reachable ---------------------------------------

def test_tuned_preset_is_the_configuration_of_its_logged_runs() -> None:
    logged = ROOT / "docs/results/normaliser/edail_fetchpush_0.01_s0_bootsuccpos_lr3e-5_f64_5e6/config.json"
    saved = Config.from_saved(json.loads(logged.read_text())).flat()
    tuned = apply_preset(recipe_config("fetchpush"), "tuned").flat()
    per_run = {"seed", "preset", "checkpoint_interval", "logger", "output_dir", "run_name", "resume", "progress",
               "stop_at_frames"}
    assert {k: v for k, v in tuned.items() if k not in per_run} == {k: v for k, v in saved.items()
                                                                    if k not in per_run}


def test_reference_preset_is_the_default_loop() -> None:
    cfg = recipe_config("fetchpush")
    assert apply_preset(cfg, "reference").replace(preset=None) == cfg
