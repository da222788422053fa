"""How sharply a run's discriminator rewards a change of the agent's action, against its draw noise.

    python recipes/probe.py action_sensitivity runs/<run>/final.pt --dim 0 --shifts -0.2 -0.1 0.1 0.2 [--push-phase]

The checkpoint's policy plays ``--envs`` × ``--steps`` steps (frozen normaliser, as ``recipes/evaluate.py``).
On those states, the agent's actions are shifted by each ``--shifts`` value along action entry ``--dim`` and
scored by the checkpoint's discriminator, every variant with the same ``--draws`` (t, ε) draws (common random
numbers: the differences between variants carry no draw noise). It prints one JSON line: the agent pairs' mean
action and its std, the mean logit (mean of the draws) of each shift, and the one-draw logit's noise (the std
across draws of one pair's logit, averaged over pairs) that a per-step reward of one draw carries.

``--push-phase`` (FetchPush only) keeps the steps where the gripper is at the block's height and within 6 cm
of it, with the block on the table: the push itself.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from edail_common.methods import METHODS
from edail_common.restore import restore_run, shifted_logits

from edail_trl.envs.fetch_push import push_phase


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="a DRAIL / EDAIL checkpoint.pt / final.pt")
    p.add_argument("--dim", type=int, default=0, help="action entry to shift")
    p.add_argument("--shifts", type=float, nargs="+", default=[-0.2, -0.1, 0.1, 0.2])
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--draws", type=int, default=32, help="(t, eps) draws per logit")
    p.add_argument("--push-phase", action="store_true", help="FetchPush: only the steps of the push")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)  # the policy's action draws: the same pairs for the same --seed
    run = restore_run(args.checkpoint)
    if METHODS[run.cfg.method].discriminator != "diffusion":
        raise SystemExit("probes.action_sensitivity: needs a diffusion-classifier run (drail/edail), "
                         f"got {run.cfg.method!r}")
    if args.push_phase and run.cfg.task != "fetchpush":
        raise SystemExit(f"probes.action_sensitivity: --push-phase reads FetchPush states, got task {run.cfg.task!r}")
    obs, act = run.agent_pairs(args.envs, args.steps, args.seed + 123)
    if not 0 <= args.dim < act.shape[-1]:
        raise SystemExit(f"probes.action_sensitivity: --dim must be in [0, {act.shape[-1]}), got {args.dim}")
    if args.push_phase:
        keep = push_phase(run.denormalise(obs))
        obs, act = obs[keep], act[keep]
    disc = run.discriminator(obs.shape[-1], act.shape[-1])
    logits, noise = shifted_logits(disc, obs, act, args.dim, args.shifts, args.draws, args.seed)
    result = {"pairs": obs.shape[0], "action_mean": act.mean(0).tolist(), "action_std": act.std(0).tolist(),
              "mean_logit": {f"{k:+g}": v for k, v in logits.items()}, "one_draw_noise": noise}
    print(json.dumps(result))
    return result

