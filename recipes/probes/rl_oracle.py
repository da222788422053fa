"""What the recipe's PPO learns on a task when the reward is the task's own: the RL side of an IL result.

    python recipes/probe.py rl_oracle --task fetchpush --reward success --total-frames 1e6 \
        --output-dir runs/oracle --run-name ppo_success_fetchpush_s0

An imitation run can only be as fast as its learner. This probe trains the recipe's actor, critic and
``PPOUpdater`` (what the task's recipe command runs, its default ``PRESET`` included, and every recipe flag:
``--preset``, ``--seed``, ``--ppo-lr``, ``--bootstrap-success`` and its ``--bootstrap-success-until``, ...) on
the same training envs, normaliser and collector, but with no discriminator: ``("next", "reward")`` is

* ``success``: 1 on the step that reaches the goal, else 0 (a sparse oracle of the tasks that end at success);
* ``dense``: the env's own reward (FetchPush: −‖object − goal‖, DRAIL's default);

divided by the std of its discounted return when the recipe normalises its IL reward (``--reward-norm``).
Its run management is the recipes' (:class:`~edail_common.run_control.RunControl`): ``<output-dir>/<run-name>/``
gets ``metrics.jsonl`` with the recipe's ``train/``, ``eval/``, ``ppo/`` and ``time/fps`` keys (so
``window_means.py`` and ``plot_curves.py`` read it like any run), evaluations every ``--eval-interval`` frames and
at the end, checkpoints every ``--checkpoint-interval`` frames, ``final.pt`` and ``policy.pt``, and SIGINT/SIGTERM
stop it after the iteration with a checkpoint.
"""
from __future__ import annotations

import argparse
import time

import torch

from edail_common.config import Config, parse_args
from edail_common.devices import learner_device, sync_collector_policy
from edail_common.entry import recipe_defaults
from edail_common.build import (OBS, bootstrap_success_at, build_actor_critic, build_ppo, close_collector,
                                make_collector, make_envs)
from edail_common.evaluation import evaluate_now
from edail_common.loop import episode_stats
from edail_common.run_control import RunControl

from edail_trl.rewards import DiscountedReturnNormalizer

REWARDS = ("success", "dense")


def oracle_reward(batch, kind: str) -> torch.Tensor:
    """The oracle's per-step reward ``[*batch, 1]``: the success flag (``"success"``) or the env reward."""
    if kind == "success":
        return batch["next", "success"].float()
    if kind == "dense":
        return batch["next", "reward"].clone()
    raise ValueError(f"unknown oracle reward {kind!r}; valid: {', '.join(REWARDS)}")


def run(cfg: Config, kind: str) -> dict[str, float]:
    # the run's directory, config.json, evaluations, checkpoints, stops: as train()'s
    run = RunControl(cfg, recorded={"oracle_reward": kind})
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.run.threads)
    device = learner_device(cfg.run.device)
    train_env, vecnorm, eval_env, eval_vecnorm = make_envs(cfg)
    actor, critic = build_actor_critic(cfg, train_env.observation_spec[OBS].shape[-1],
                                       train_env.action_spec.shape[-1], train_env.action_spec, device)
    ppo = build_ppo(cfg, actor, critic)
    scaler = (DiscountedReturnNormalizer(gamma=cfg.ppo.gamma, start=cfg.edail.reward_norm_start).to(device)
              if cfg.edail.reward_norm else None)  # the main loop's
    collector = make_collector(cfg, train_env, actor, vecnorm)
    state = {"actor": actor, "critic": critic, "ppo": ppo, **({"reward_scaler": scaler} if scaler else {})}
    run.resume(state, vecnorm, collector)  # --resume: the checkpoint's state, envs seeded from its boundary
    run.start(state, vecnorm, evaluate=lambda frames: evaluate_now(cfg, actor, eval_env, eval_vecnorm, vecnorm,
                                                                   frames))
    try:
        for batch in run.batches(device):  # counted, checked finite
            t1 = time.perf_counter()
            reward = oracle_reward(batch, kind)
            if scaler is not None:
                reward = scaler(reward, batch["next", "done"], time_dim=batch.ndim - 1)
            batch["next", "reward"] = reward
            ppo.bootstrap_success = bootstrap_success_at(cfg.research.bootstrap_success,
                                                         cfg.research.bootstrap_success_until, run.frames)
            metrics = {f"ppo/{k}": v for k, v in ppo.update(batch).items()}
            sync_collector_policy(collector, actor)
            metrics.update(episode_stats(batch), **{"reward/mean": reward.mean().item(),
                                                     "time/ppo_s": time.perf_counter() - t1})
            run.check_losses(metrics)
            run.end_iteration(metrics, batch.numel())
        return run.finish()
    finally:
        run.close()
        close_collector(collector)
        eval_env.close()


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                add_help=False)
    p.add_argument("--task", default="fetchpush")
    p.add_argument("--reward", choices=REWARDS, default="success")
    args, rest = p.parse_known_args(argv)
    base, preset = recipe_defaults(args.task)
    cfg = parse_args(base, rest, preset=preset)  # what `python recipes/edail_<task>.py` runs, flags on top
    if cfg.run.run_name is None:
        cfg = cfg.replace(run_name=f"ppo_{args.reward}_{cfg.task}_s{cfg.seed}")
    return run(cfg, args.reward)


if __name__ == "__main__":
    print(main())
