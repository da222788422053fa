"""How much of a diffusion discriminator's per-pair logit is (t, eps) draw noise, on a run's own data.

    python recipes/probe.py reward_noise runs/s6/edail_fetchpush_0.01_s0_bootsucc_5e6/checkpoint.pt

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
from pathlib import Path

import torch

from edail_common.methods import METHODS
from edail_common.restore import draw_logits, restore_run


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """P(score of a random positive > score of a random negative)."""
    return (pos[:, None] > neg[None, :]).float().mean().item()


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

    run = restore_run(args.checkpoint)
    if METHODS[run.cfg.method].discriminator != "diffusion":
        raise SystemExit(f"probes.reward_noise: needs a diffusion-classifier run (drail/edail), "
                         f"got {run.cfg.method!r}")
    expert = run.expert()
    sets = {"expert": (run.normalise(expert["observation"]), expert["action"]),
            "agent": run.agent_pairs(args.envs, args.steps, args.seed + 123)}
    buffer = run.buffer_pairs(slot_order=True)  # the order the draws met the pairs in the recorded numbers
    if buffer[0].shape[0]:
        sets["buffer"] = buffer
    obs_dim, act_dim = (v.shape[-1] for v in sets["expert"])
    disc = run.discriminator(obs_dim, act_dim)

    print(f"{args.checkpoint}: {run.frames} frames, {args.draws} one-draw scores per pair")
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

