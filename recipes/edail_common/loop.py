"""The EDAIL training loop (Algorithm 1 in the reference code's order), shared by every recipe.

One iteration, top to bottom:
  1. collect ``frames_per_batch`` frames with the current policy (observations normalised by StableVecNorm,
     a NaN-safe VecNormV2);
  2. update the discriminator: positives = expert batch (+ exploratory batch), negatives = agent pairs (Eq. 5);
  3. tau = clip(mean D(expert), tau_min, 1) (Eq. 4);
  4. evaluate D once on the batch with the updated discriminator; that logit feeds both the split
     (exploratory pairs -> FIFO buffer, Eq. 3) and the reward (Eq. 8, written to ("next", "reward"));
  5. PPO update (stock GAE + ClipPPOLoss) on that reward;
  6. log, evaluate, checkpoint.
"""
from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase
from torchrl.envs import VecNormV2

from edail_trl import normalize_observation
from edail_trl.data import demo_source, load_demos, validate_demos

from .bc_trainer import train_bc
from .build import (ACT, OBS, Components, build_components, close_collector, expert_pairs,
                    make_collector, make_envs)
from .config import Config
from .devices import learner_device, sync_collector_policy
from .evaluation import evaluate_now
from .methods import METHODS
from .run_control import Report, RunControl


def episode_stats(batch: TensorDictBase) -> dict[str, float]:
    """Success, env return and length of the training episodes that ended in this batch."""
    done = batch["next", "done"]
    if not done.any():
        return {}
    return {"train/success_rate": batch["next", "success"][done].float().mean().item(),
            "train/episode_return": batch["next", "episode_reward"][done].mean().item(),
            "train/episode_length": batch["next", "step_count"][done].float().mean().item(),
            "train/episodes": float(done.sum().item())}


def imitation_update(cfg: Config, comps: Components, batch: TensorDictBase, expert: TensorDictBase,
                     vecnorm: VecNormV2, frames: int) -> tuple[dict[str, float], dict[str, float]]:
    """Steps 2-5 of one iteration on a collected ``batch`` that brings the run to ``frames`` (modified in place:
    ``disc_logit``, the split's mask, the IL reward). Returns the metrics and the phase timings
    (``time/disc_s``, ``time/reward_s``, ``time/ppo_s``). Shared by :func:`train` and
    ``benchmarks/throughput.py``."""
    t1 = time.perf_counter()
    # 2-3. discriminator update, tau; expert pairs normalised with the live statistics, as the agent's are
    raw_expert = expert.select(OBS, ACT)
    expert = normalize_observation(raw_expert, vecnorm, clip=cfg.env.obs_clip or None)
    expert_in, agent_in = comps.disc_inputs(raw_expert, expert, batch.reshape(-1).select(OBS, ACT), vecnorm)
    update = comps.trainer.update(expert_in, agent_in)
    metrics = {f"disc/{k}": v for k, v in update.items()}
    t2 = time.perf_counter()
    # 4. D once per pair -> split (with its gates; none for a method without exploratory positives) and reward
    with torch.no_grad():
        comps.score(batch, agent_in)
        metrics.update(comps.explore(batch, expert, vecnorm))
        comps.reward(comps.rescore(batch))  # with reward_draws > 1 the mean of that many more draws
    t3 = time.perf_counter()
    # 5. PPO
    metrics.update({f"ppo/{k}": v for k, v in comps.ppo_update(batch, frames).items()})
    t4 = time.perf_counter()
    return metrics, {"time/disc_s": t2 - t1, "time/reward_s": t3 - t2, "time/ppo_s": t4 - t3}


def iteration_metrics(batch: TensorDictBase, comps: Components) -> dict[str, float]:
    """What step 6 logs of a batch after the update: its training episodes, D on it, the buffer, the reward."""
    return {**episode_stats(batch),
            "disc/buffer_size": float(len(comps.split)),
            "disc/d_batch": torch.sigmoid(batch["disc_logit"]).mean().item(),
            "reward/mean": batch["next", "reward"].mean().item(),
            "reward/std": batch["next", "reward"].std().item()}


def train(cfg: Config, report: Report | None = None) -> dict[str, float]:
    """Train with ``cfg``; returns the last evaluation's metrics.

    ``report(metrics, checkpoint)``, if given, is called after every evaluation (see
    :class:`~edail_common.run_control.RunControl`); BC calls it once, with its final evaluation at 0 frames."""
    run = RunControl(cfg, report)  # the run's directory, config.json, the checkpoint to resume from

    # --- seeding ---------------------------------------------------------------------------------------
    torch.manual_seed(cfg.seed)  # seeds the CUDA generators too
    torch.set_num_threads(cfg.run.threads)
    device = learner_device(cfg.run.device)  # a missing GPU fails here, before any env is built

    # --- envs: training envs normalise observations in place; eval envs use a frozen copy of the stats ---
    train_env, vecnorm, eval_env, eval_vecnorm = make_envs(cfg)
    obs_dim = train_env.observation_spec[OBS].shape[-1]
    act_dim = train_env.action_spec.shape[-1]

    # --- demonstrations (raw observations; normalised with the live stats once per iteration) ----------
    demos_all = load_demos(cfg.demos or cfg.task)
    validate_demos(demos_all, train_env, source=demo_source(cfg.demos or cfg.task))
    expert = expert_pairs(cfg, demos_all)  # on the CPU: BC moves what it trains on, the loop below moves it once
    if expert.batch_size[0] < cfg.disc.batch_size:
        print(f"[edail] {expert.batch_size[0]} expert pairs < disc_batch_size {cfg.disc.batch_size}: "
              "expert batches are drawn with replacement")
    if METHODS[cfg.method].trainer == "bc":  # supervised only: the training envs were needed just to validate
        train_env.close()
        eval_env.close()
        result = train_bc(cfg, run.dir, expert)
        if report is not None:
            report({"frames": 0, **result}, run.dir / "final.pt")
        return result

    # --- components ----------------------------------------------------------------------------------
    comps = build_components(cfg, obs_dim, act_dim, train_env.action_spec, device)
    expert = expert.to(comps.device)
    collector = make_collector(cfg, train_env, comps.actor, vecnorm)
    run.resume(comps.stateful(), vecnorm, collector)  # and the envs seeded from the checkpoint boundary
    run.start(comps.stateful(), vecnorm,
              evaluate=lambda frames: evaluate_now(cfg, comps.actor, eval_env, eval_vecnorm, vecnorm, frames))

    try:
        for batch in run.batches(comps.device):  # 1. collect (counted; checked finite before D, GAE, PPO)
            # 2-5. discriminator update, tau, D once -> split and reward, PPO
            metrics, timing = imitation_update(cfg, comps, batch, expert, vecnorm, run.frames)
            sync_collector_policy(collector, comps.actor)
            run.check_losses(metrics)  # stop before a broken state can overwrite checkpoint.pt
            # 6. log / evaluate / checkpoint
            metrics.update(iteration_metrics(batch, comps), **timing)
            run.end_iteration(metrics, batch.numel())
        return run.finish()
    finally:
        run.close()
        close_collector(collector)
        eval_env.close()
