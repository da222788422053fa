"""What the critic thinks a success is worth: the value of the states episodes end in at a success.

    python recipes/probe.py success_values runs/<run>/checkpoint.pt --episodes 200

Whether a success should bootstrap hangs on the sign of V(s') there (docs/concepts.md, deviation 17): with
``--bootstrap-success positive`` GAE bootstraps exactly the successes whose value is positive. This probe runs
the checkpoint's policy for the first episode of ``--episodes`` envs, as ``recipes/evaluate.py`` does (frozen
normaliser, env seeds 20000 + k, sampled actions), and applies the checkpoint's critic to the states its
successes end in. It prints one JSON line: ``success_rate``, ``success_value_mean``, ``success_value_positive``
(the share of successes with V(s') > 0, which ``positive`` would bootstrap) and ``state_value_mean`` (over every
state acted in before the episodes ended, for comparison).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from edail_common.evaluation import first_episodes
from edail_common.build import OBS, build_actor_critic
from edail_common.restore import frozen_policy_env, restore_run



def success_values(path: str | Path, episodes: int = 200, *, seed: int = 20_000) -> dict[str, float]:
    """The critic's values at the successes (and at every state acted in) of ``episodes`` episodes of the
    checkpoint's policy; envs seeded ``seed + k``, actions drawn from ``torch.manual_seed(seed)``."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    run = restore_run(path)
    ckpt, cfg = run.ckpt, run.cfg
    if "critic" not in ckpt:
        raise ValueError(f"{path}: needs an adversarial run's checkpoint (with a 'critic'); a BC run has none")
    env, actor = frozen_policy_env(ckpt, episodes, seed)
    try:
        _, critic = build_actor_critic(cfg, env.observation_spec[OBS].shape[-1], env.action_spec.shape[-1],
                                       env.action_spec)
        critic.load_state_dict(ckpt["critic"])
        at_success, visited = [], []
        finished = torch.zeros(episodes, dtype=torch.bool)
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            for td, new in first_episodes(actor, env):
                with torch.no_grad():
                    visited.append(critic(td.select("observation"))["state_value"].reshape(episodes)[~finished])
                    ended = new & td["next", "success"].reshape(episodes)
                    if ended.any():
                        nxt = td["next"].select("observation")
                        at_success.append(critic(nxt)["state_value"].reshape(episodes)[ended])
                finished |= new
    finally:
        env.close()
    v_success = torch.cat(at_success) if at_success else torch.zeros(0)
    nan = float("nan")
    return {"episodes": float(episodes), "frames": float(ckpt["frames"]),
            "success_rate": v_success.numel() / episodes,
            "success_value_mean": float(v_success.mean()) if v_success.numel() else nan,
            "success_value_positive": float((v_success > 0).float().mean()) if v_success.numel() else nan,
            "state_value_mean": float(torch.cat(visited).mean())}


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="a run's checkpoint.pt / final.pt")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=20_000, help="env seeds seed + k; the action noise's seed")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    result = success_values(args.checkpoint, args.episodes, seed=args.seed)
    print(json.dumps({k: round(v, 4) for k, v in result.items()}))
    return result

