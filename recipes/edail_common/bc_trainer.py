"""The BC baseline's training path: supervised on the demonstrations, the env used only for evaluation.

Rows are written at ``frames = 0`` (BC uses no environment frames), so the results table counts BC at every
frame budget and the curves draw it as a horizontal line, as in the paper's Fig. 3/4.
"""
from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from edail_trl.bc import BCLoss, demo_observation_norm
from edail_trl.envs import make_env

from .build import ACT, EVAL_SEED_OFFSET, OBS, build_actor_critic, task_env_options
from .config import Config
from .devices import acting_policy, learner_device
from .evaluation import evaluate
from .run_io import MetricsRecord, close_logger, log_metrics, make_logger, save_checkpoint


def train_bc(cfg: Config, run_dir: Path, expert: TensorDictBase) -> dict[str, float]:
    """Fit the Gaussian actor to ``expert`` (raw observations) with ``BCLoss`` on ``--device``; returns the last
    evaluation."""
    device = learner_device(cfg.run.device)
    norm = demo_observation_norm(expert)  # fixed demo statistics, shared by the data and the eval env
    data = norm(expert.clone()).to(device)
    eval_env = make_env(cfg.task, num_envs=cfg.run.eval_episodes, seed=cfg.seed + EVAL_SEED_OFFSET,
                        init_noise=cfg.env.init_noise, **task_env_options(cfg))
    eval_env = eval_env.append_transform(norm.clone()) if hasattr(eval_env, "append_transform") else eval_env
    actor, _ = build_actor_critic(cfg, data[OBS].shape[-1], data[ACT].shape[-1], eval_env.action_spec, device)
    loss_fn = BCLoss(actor, loss_type=cfg.bc.loss)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=cfg.bc.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(optim, cfg.bc.steps)
    logger = make_logger(cfg, run_dir, step_metric="bc/step")
    record = MetricsRecord(run_dir / "metrics.jsonl")
    n = data.batch_size[0]
    result: dict[str, float] = {}
    try:
        for step in range(1, cfg.bc.steps + 1):
            out = loss_fn(data[torch.randint(n, (cfg.bc.batch_size,))])
            optim.zero_grad(set_to_none=True)
            out["loss_bc"].backward()
            optim.step()
            sched.step()
            last = step == cfg.bc.steps
            if last or (cfg.bc.eval_interval and step % cfg.bc.eval_interval == 0):
                eval_env.set_seed(cfg.seed + EVAL_SEED_OFFSET + step)
                with torch.random.fork_rng():
                    scores = evaluate(acting_policy(actor), eval_env, deterministic=cfg.run.eval_deterministic)
                    result = {f"eval/{k}": v for k, v in scores.items()}
                row = {f"bc/{k}": v.item() for k, v in out.items()} | {"bc/step": float(step)} | result
                log_metrics(logger, record, row, frames=0, step=step)
        save_checkpoint(run_dir / "final.pt", {"actor": actor.state_dict(), "obs_norm": norm.state_dict(),
                                               "config": cfg.flat(), "frames": 0})
    finally:
        eval_env.close()
        close_logger(logger, run_dir)
    return result
