"""Train a PPO expert on the TRUE env reward (Hopper-v5 / Walker2d-v5) with edail_trl's PPO pieces.

    python recipes/train_expert.py --task hopper --total-frames 2000000 --seed 0 \
        --out src/edail_trl/assets/experts/hopper.pt

Setup (SB3 PPO MuJoCo defaults + VecNormalize, which reached Hopper 3.3k / Walker 4.4k in ~0.6M steps):

* env: ``--num-envs`` (16) Hopper/Walker copies in one gymnasium ``SyncVectorEnv`` (SAME_STEP autoreset)
  wrapped by TorchRL's ``GymWrapper`` (vectorising amortises TorchRL's per-step overhead);
  ``VecNormV2`` (cumulative, pooled over envs) normalises ``"observation"`` in place, then clip ±10;
  the action sent to MuJoCo is clipped to the bounds (``ClipTransform`` on the inverse path), the
  stored ``"action"`` stays the raw Gaussian sample;
* rewards scaled by the running std of the discounted return, clipped ±10
  (:class:`edail_trl.rewards.DiscountedReturnNormalizer` with clip 10, = SB3 ``VecNormalize(norm_reward=True)``);
* PPO: 2048 frames per update (16 envs × 128), 10 epochs × 32 minibatches of 64, lr 3e-4 decaying
  linearly to 0, γ 0.99, λ 0.95, clip 0.2, no entropy bonus, critic_coeff 0.5 (SB3 vf_coef), no value
  clipping, grad-norm 0.5, Adam eps 1e-5; 64×64 tanh actor and critic, log-std init 0;
* every ``--eval-every`` frames: 10 deterministic (mean-action) episodes on separate envs with the
  current, frozen normaliser statistics (fixed seeds); a new best is re-checked on
  ``--confirm-episodes`` (20) fresh seeds and scored by the mean over all of them; the best checkpoint
  is written to ``--out`` (the expert file format of :mod:`edail_trl.experts.rl`), an eval log to
  ``<out>.log.csv``, and a resumable training checkpoint to ``--ckpt`` (default
  ``outputs/experts/<task>_last.pt``; ``--resume`` continues from it).

``--export-from CKPT --out FILE --eval-episodes N`` turns a resumable checkpoint into an expert file.
See docs/experts.md for the runs and their numbers.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import warnings
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from torchrl.collectors import Collector
from torchrl.envs import ClipTransform, Compose, DoubleToFloat, GymWrapper, RewardSum, TransformedEnv, VecNormV2

from edail_trl.errors import run_command
from edail_trl.experts.rl import ENV_IDS, build_policy, expert_state
from edail_trl.files import load_torch_file
from edail_trl.normalization import StableVecNorm
from edail_trl.policies import make_actor_critic
from edail_trl.ppo import PPOUpdater
from edail_trl.rewards import DiscountedReturnNormalizer

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(ENV_IDS), required=True)
    p.add_argument("--total-frames", type=int, default=2_000_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="best expert file (default assets/experts/<task>.pt)")
    p.add_argument("--ckpt", type=Path, default=None, help="resumable checkpoint (default outputs/experts/<task>_last.pt)")
    p.add_argument("--resume", action="store_true", help="resume from --ckpt if it exists")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--frames-per-batch", type=int, default=2048)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--lr-schedule", choices=["linear", "constant"], default="linear")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--lmbda", type=float, default=0.95)
    p.add_argument("--clip-epsilon", type=float, default=0.2)
    p.add_argument("--entropy-coeff", type=float, default=0.0)
    p.add_argument("--critic-coeff", type=float, default=0.5)
    p.add_argument("--clip-value", type=float, default=None)
    p.add_argument("--max-grad-norm", type=float, default=0.5)
    p.add_argument("--adam-eps", type=float, default=1e-5)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--num-layers", type=int, default=2)
    p.add_argument("--log-std-init", type=float, default=0.0)
    p.add_argument("--obs-clip", type=float, default=10.0)
    p.add_argument("--no-reward-norm", action="store_true")
    p.add_argument("--eval-every", type=int, default=50_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--confirm-episodes", type=int, default=20,
                   help="extra episodes (other seeds) run when an eval beats the best; the score is the mean of all")
    p.add_argument("--export-from", type=Path, default=None,
                   help="no training: turn a resumable checkpoint into an expert file at --out (with an eval)")
    p.add_argument("--threads", type=int, default=1)
    return p.parse_args(argv)


def make_train_env(env_id: str, num_envs: int, seed: int, obs_clip: float) -> tuple[TransformedEnv, VecNormV2]:
    """Vectorised TorchRL env with in-place observation normalisation and clipped env actions."""
    vec = gym.vector.SyncVectorEnv([partial(gym.make, env_id)] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # nested-TransformedEnv unwrap / batched VecNormV2 notes
        base = GymWrapper(vec)
    base.set_seed(seed)
    low = base.action_spec.space.low.flatten()[0].item()
    high = base.action_spec.space.high.flatten()[0].item()
    vecnorm = StableVecNorm(in_keys=["observation"], decay=1.0, eps=1e-4, reduce_batch_dims=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        env = TransformedEnv(
            base,
            Compose(
                DoubleToFloat(),
                RewardSum(),
                vecnorm,
                ClipTransform(in_keys=["observation"], low=-obs_clip, high=obs_clip),
                ClipTransform(in_keys_inv=["action"], low=low, high=high),
            ),
        )
    return env, vecnorm


def loc_scale_from_state(vecnorm_state: dict, eps: float = 1e-4) -> tuple[torch.Tensor, torch.Tensor]:
    """loc/scale of a cumulative (decay=1) ``VecNormV2`` from its state_dict (``_extra_state``)."""
    extra = vecnorm_state["_extra_state"]
    sep = VecNormV2.SEP
    loc = extra[f"loc{sep}observation"].float()
    var = extra[f"var{sep}observation"].float() - loc.pow(2)
    return loc.clone(), var.sqrt().clamp_min(eps)


def export_checkpoint(args: argparse.Namespace, out: Path) -> dict:
    """Resumable checkpoint (``--export-from``) → expert file at ``out``, evaluated on ``--eval-episodes``."""
    env_id = ENV_IDS[args.task]
    st = load_torch_file(args.export_from, "checkpoint")
    prefix = "module.0.module."
    net_state = {k[len(prefix):]: v for k, v in st["actor"].items() if k.startswith(prefix)}
    obs_dim, act_dim = net_state["body.0.weight"].shape[1], net_state["mean.weight"].shape[0]
    actor, _ = make_actor_critic(obs_dim, act_dim, hidden=args.hidden, num_layers=args.num_layers)
    net = actor.module[0].module
    net.load_state_dict(net_state)
    loc, scale = loc_scale_from_state(st["vecnorm"])
    space = gym.make(env_id).action_space
    state = expert_state(net, obs_loc=loc, obs_scale=scale, obs_clip=args.obs_clip,
                         action_low=torch.as_tensor(space.low), action_high=torch.as_tensor(space.high),
                         hidden=args.hidden, num_layers=args.num_layers)
    rets, lens = evaluate(build_policy(state), env_id, args.eval_episodes, 20_000 + 100 * args.seed)
    state["metadata"] = {
        "task": args.task, "env_id": env_id, "frames": int(st["frames"]), "eval_return": float(np.mean(rets)),
        "eval_return_std": float(np.std(rets)), "eval_episodes": args.eval_episodes, "seed": args.seed,
        "command": f"python recipes/train_expert.py --task {args.task} --export-from {args.export_from}",
        "algo": "PPO (edail_trl.ppo.PPOUpdater)",
    }
    torch.save(state, out)
    falls = int(sum(n < 1000 for n in lens))
    print(f"exported {args.export_from} ({st['frames']} frames) -> {out}: eval {np.mean(rets):.1f} ± {np.std(rets):.1f}"
          f" (min {min(rets):.0f}) over {len(rets)} episodes, {falls} shorter than 1000 steps", flush=True)
    return {"eval_mean": float(np.mean(rets)), "eval_std": float(np.std(rets)), "falls": falls, "out": str(out)}


def vecnorm_loc_scale(vecnorm: VecNormV2) -> tuple[torch.Tensor, torch.Tensor]:
    loc, scale = vecnorm._get_loc_scale()
    return loc["observation"].detach().float().clone(), scale["observation"].detach().float().clone()


@torch.no_grad()
def evaluate(policy: torch.nn.Module, env_id: str, episodes: int, seed: int) -> tuple[list[float], list[int]]:
    """Deterministic episodes (one per env, stepped in a batch) with plain gymnasium envs."""
    envs = [gym.make(env_id) for _ in range(episodes)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    active = np.ones(episodes, dtype=bool)
    rets, lens = np.zeros(episodes), np.zeros(episodes, dtype=np.int64)
    while active.any():
        idx = np.flatnonzero(active)
        act = policy(torch.as_tensor(obs[idx], dtype=torch.float32)).numpy()
        for j, i in enumerate(idx):
            o, r, term, trunc, _ = envs[i].step(act[j])
            obs[i] = o
            rets[i] += r
            lens[i] += 1
            if term or trunc:
                active[i] = False
    for e in envs:
        e.close()
    return rets.tolist(), lens.tolist()


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    warnings.filterwarnings("ignore", category=FutureWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", message=".*VecNormV2 for containers with non-empty batch-size.*")
    warnings.filterwarnings("ignore", message=".*is not exactly divisible by frames_per_batch.*")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    env_id = ENV_IDS[args.task]
    out = args.out or ROOT / "src/edail_trl/assets/experts" / f"{args.task}.pt"
    ckpt = args.ckpt or ROOT / "outputs/experts" / f"{args.task}_last.pt"
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    log_path = out.with_suffix(".log.csv")
    command = "python recipes/train_expert.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.export_from is not None:
        return export_checkpoint(args, out)

    env, vecnorm = make_train_env(env_id, args.num_envs, args.seed, args.obs_clip)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    act_low = env.action_spec.space.low.reshape(-1, act_dim)[0].float()
    act_high = env.action_spec.space.high.reshape(-1, act_dim)[0].float()
    actor, critic = make_actor_critic(
        obs_dim, act_dim, hidden=args.hidden, num_layers=args.num_layers, log_std_init=args.log_std_init
    )
    total_updates = max(args.total_frames // args.frames_per_batch, 1)
    ppo = PPOUpdater(
        actor,
        critic,
        lr=args.lr,
        total_updates=total_updates if args.lr_schedule == "linear" else None,
        epochs=args.epochs,
        num_minibatches=args.num_minibatches,
        clip_epsilon=args.clip_epsilon,
        entropy_coeff=args.entropy_coeff,
        critic_coeff=args.critic_coeff,
        clip_value=args.clip_value,
        gamma=args.gamma,
        lmbda=args.lmbda,
        max_grad_norm=args.max_grad_norm,
        adam_eps=args.adam_eps,
        bootstrap_truncation=True,  # the RL expert's own PPO (SB3-style): it bootstraps at the time limit
    )
    scaler = None if args.no_reward_norm else DiscountedReturnNormalizer(gamma=args.gamma, clip=10.0)
    policy_net = actor.module[0].module  # GaussianPolicyNet

    frames, best, history, t_train = 0, -math.inf, [], 0.0
    if args.resume and ckpt.exists():
        st = load_torch_file(ckpt, "checkpoint")
        actor.load_state_dict(st["actor"])
        critic.load_state_dict(st["critic"])
        ppo.load_state_dict(st["ppo"])
        env.reset()  # initialises VecNormV2's buffers before loading its statistics
        vecnorm.load_state_dict(st["vecnorm"])
        if scaler is not None and st.get("scaler") is not None:
            scaler.load_state_dict(st["scaler"])
        frames, best, t_train = int(st["frames"]), float(st["best"]), float(st["time"])
        torch.set_rng_state(st["torch_rng"])
        print(f"resumed from {ckpt} at {frames} frames (best {best:.1f})", flush=True)
    remaining = args.total_frames - frames
    if remaining <= 0:
        print("nothing to do", flush=True)
        return {"best_eval_return": best, "frames": frames}

    collector = Collector(
        env,
        actor,
        frames_per_batch=args.frames_per_batch,
        total_frames=remaining,
        auto_register_policy_transforms=False,
    )
    next_eval = (frames // args.eval_every + 1) * args.eval_every
    recent: list[float] = []
    t0 = time.time() - t_train
    t_last, f_last = time.time(), frames
    fields = ["frames", "time_s", "fps", "eval_mean", "eval_std", "eval_min", "eval_len", "train_return", "lr",
              "kl_approx", "clip_fraction", "explained_variance", "entropy", "score", "best"]
    if not (args.resume and log_path.exists()):
        with open(log_path, "w", newline="") as f:
            csv.writer(f).writerow(fields)
    result: dict = {}
    try:
        for batch in collector:
            frames += batch.numel()
            done = batch["next", "done"].squeeze(-1)
            recent += batch["next", "episode_reward"].squeeze(-1)[done].tolist()
            recent = recent[-100:]
            if scaler is not None:
                batch.set(("next", "reward"), scaler(batch["next", "reward"], batch["next", "done"],
                                                     time_dim=batch.ndim - 1))
            metrics = ppo.update(batch)
            train_ret = float(np.mean(recent)) if recent else float("nan")
            if frames >= next_eval or frames >= args.total_frames:
                next_eval += args.eval_every
                loc, scale = vecnorm_loc_scale(vecnorm)
                state = expert_state(
                    policy_net, obs_loc=loc, obs_scale=scale, obs_clip=args.obs_clip,
                    action_low=act_low, action_high=act_high, hidden=args.hidden, num_layers=args.num_layers,
                    metadata={},
                )
                t_eval = time.time()
                policy = build_policy(state)
                rets, lens = evaluate(policy, env_id, args.eval_episodes, 10_000 + 100 * args.seed)
                ev_mean, ev_std = float(np.mean(rets)), float(np.std(rets))
                score, score_std, n_score = ev_mean, ev_std, len(rets)
                if ev_mean > best and args.confirm_episodes > 0:
                    # new best on the fixed eval seeds: confirm on fresh seeds, score = mean over all episodes
                    more, _ = evaluate(policy, env_id, args.confirm_episodes,
                                       20_000 + 100 * args.seed + 50 * (frames // args.eval_every))
                    score, score_std, n_score = float(np.mean(rets + more)), float(np.std(rets + more)), len(rets + more)
                now = time.time()
                fps = (frames - f_last) / max(t_eval - t_last, 1e-9)  # training fps (eval time excluded)
                t_last, f_last = now, frames
                if score > best:
                    best = score
                    state["metadata"] = {
                        "task": args.task, "env_id": env_id, "frames": frames, "eval_return": score,
                        "eval_return_std": score_std, "eval_episodes": n_score, "seed": args.seed,
                        "command": command, "algo": "PPO (edail_trl.ppo.PPOUpdater)",
                    }
                    torch.save(state, out)
                row = [frames, round(now - t0, 1), round(fps, 1), round(ev_mean, 1), round(ev_std, 1),
                       round(min(rets), 1), float(np.mean(lens)), round(train_ret, 1), metrics["lr"],
                       round(metrics["kl_approx"], 5), round(metrics["clip_fraction"], 4),
                       round(metrics["explained_variance"], 3), round(metrics.get("entropy", float("nan")), 3),
                       round(score, 1), round(best, 1)]
                history.append(dict(zip(fields, row)))
                with open(log_path, "a", newline="") as f:
                    csv.writer(f).writerow(row)
                print(f"[eval] frames {frames:>8d}  t {now - t0:7.0f}s  fps {fps:6.0f}  eval {ev_mean:8.1f} ± {ev_std:6.1f}"
                      f"  (min {min(rets):.0f}, len {np.mean(lens):.0f})  score {score:8.1f} ({n_score} eps)"
                      f"  train {train_ret:8.1f}  best {best:8.1f}",
                      flush=True)
                torch.save(
                    {"actor": actor.state_dict(), "critic": critic.state_dict(), "ppo": ppo.state_dict(),
                     "vecnorm": vecnorm.state_dict(), "scaler": None if scaler is None else scaler.state_dict(),
                     "frames": frames, "best": best, "time": now - t0, "torch_rng": torch.get_rng_state()},
                    ckpt,
                )
            elif ppo.num_updates % 10 == 0:
                print(f"frames {frames:>8d}  train {train_ret:8.1f}  kl {metrics['kl_approx']:.4f}"
                      f"  clip {metrics['clip_fraction']:.3f}  ev {metrics['explained_variance']:.2f}"
                      f"  lr {metrics['lr']:.2e}", flush=True)
        result = {"best_eval_return": best, "frames": frames, "history": history, "out": str(out)}
    finally:
        collector.shutdown()
    print(f"done: {frames} frames, best eval return {best:.1f} -> {out}", flush=True)
    return result


if __name__ == "__main__":
    run_command(main)
