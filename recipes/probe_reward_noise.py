"""How much of a diffusion discriminator's per-pair logit is (t, eps) draw noise, on a run's own data.

    python recipes/probe_reward_noise.py runs/s6/edail_fetchpush_0.01_s0_bootsucc_5e6/checkpoint.pt

For a DRAIL/EDAIL checkpoint it scores three sets of pairs ``--draws`` times each (one (t, eps) draw per call,
as the rollout reward does with ``reward_draws=1``):

* the run's expert subset (normalised with the checkpoint's statistics),
* fresh agent pairs: ``--envs`` training envs run for ``--steps`` steps with the checkpoint's policy and
  frozen normaliser,
* the exploratory buffer (stored normalised),

and prints, per set, the mean logit, the spread across pairs of each pair's draw-mean, and the mean spread
across draws of one pair. For the agent pairs it also prints the share of the one-draw logit's variance that is
draw noise, how well the mean of K draws tracks the mean of all draws (correlation), and the AUC of expert
against agent pairs for several K: what ``--reward-draws K`` buys.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parent))

from edail_common.config import Config  # noqa: E402
from edail_common.methods import METHODS, build_discriminator  # noqa: E402
from edail_common.run_io import load_checkpoint  # noqa: E402
from evaluate import frozen_policy_env  # noqa: E402
from probe_exploratory import buffer_pairs, normalise  # noqa: E402

from edail_trl.data import load_demos, subset_demos  # noqa: E402


@torch.no_grad()
def draw_logits(disc, obs: torch.Tensor, act: torch.Tensor, draws: int) -> torch.Tensor:
    """``[draws, N]``: one-draw logits of every pair, ``draws`` times."""
    td = TensorDict(observation=obs, action=act, batch_size=[obs.shape[0]])
    return torch.stack([disc(td.clone())["disc_logit"].squeeze(-1) for _ in range(draws)])


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """P(score of a random positive > score of a random negative)."""
    return (pos[:, None] > neg[None, :]).float().mean().item()


@torch.no_grad()
def agent_pairs(ckpt: dict, envs: int, steps: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pairs of ``steps`` steps in ``envs`` envs (episodes restart as they end), with the checkpoint's policy
    and frozen normaliser."""
    env, actor = frozen_policy_env(ckpt, envs, seed)
    try:
        obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
        rollout = env.rollout(steps, actor, break_when_any_done=False)
    finally:
        env.close()
    return rollout["observation"].reshape(-1, obs_dim), rollout["action"].reshape(-1, act_dim)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="a DRAIL / EDAIL checkpoint.pt / final.pt")
    p.add_argument("--draws", type=int, default=64, help="one-draw scores per pair (the 'all draws' mean)")
    p.add_argument("--envs", type=int, default=16, help="envs of the fresh agent rollout")
    p.add_argument("--steps", type=int, default=60,
                   help="steps of the fresh agent rollout (a FetchPush episode: 60)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)

    ckpt = load_checkpoint(args.checkpoint)
    cfg = Config.from_saved(ckpt["config"])
    if METHODS[cfg.method].discriminator != "diffusion":
        raise SystemExit(f"probe_reward_noise: needs a diffusion-classifier run (drail/edail), got {cfg.method!r}")
    expert = subset_demos(load_demos(cfg.demos or cfg.task), cfg.demo_fraction, seed=cfg.seed)
    sets = {"expert": (normalise(expert["observation"], ckpt), expert["action"]),
            "agent": agent_pairs(ckpt, args.envs, args.steps, args.seed + 123)}
    buffer = buffer_pairs(ckpt)
    if buffer[0].shape[0]:
        sets["buffer"] = buffer
    obs_dim, act_dim = (v.shape[-1] for v in sets["expert"])
    disc = build_discriminator(METHODS[cfg.method], cfg, obs_dim, act_dim)
    disc.load_state_dict(ckpt["disc"])

    print(f"{args.checkpoint}: {ckpt['frames']} frames, {args.draws} one-draw scores per pair")
    logits = {}
    for name, (obs, act) in sets.items():
        logits[name] = draws = draw_logits(disc, obs, act, args.draws)
        mean = draws.mean(0)
        print(f"  {name:7s} {obs.shape[0]:5d} pairs: mean logit {mean.mean():+.3f}, across pairs (std of each "
              f"pair's mean) {mean.std():.3f}, across draws (mean std per pair) {draws.std(0).mean():.3f}")
    agent = logits["agent"]
    noise_share = (agent.var(0).mean() / agent.var()).item()
    print(f"  agent one-draw logit: {noise_share:.0%} of its variance is draw noise")
    reference = agent.mean(0)
    for k in (1, 4, 8, 16):
        if k < args.draws:
            corr = torch.corrcoef(torch.stack([agent[:k].mean(0), reference]))[0, 1].item()
            print(f"  mean of {k:2d} draws: correlation {corr:.3f} with the {args.draws}-draw mean; AUC expert vs "
                  f"agent {auc(logits['expert'][:k].mean(0), agent[:k].mean(0)):.3f}")
    print(f"  mean of all {args.draws} draws: AUC expert vs agent "
          f"{auc(logits['expert'].mean(0), reference):.3f}")


if __name__ == "__main__":
    main()
