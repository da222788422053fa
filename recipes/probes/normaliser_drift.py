"""How far a run's observation statistics move between two of its checkpoints, and what that does to the policy
and the discriminator on the same raw states.

    python recipes/probe.py normaliser_drift runs/<run>/checkpoint_1500000.pt runs/<run>/checkpoint_1750000.pt

Both checkpoints must come from one run (same task and sizes). On the raw observations of the run's expert
subset, it prints:

* per feature, the ratio of the second checkpoint's scale to the first's, and the shift of the mean in units
  of the first's scale;
* the policy of the FIRST checkpoint, normalised once with its own statistics and once with the second's: the
  mean change of its action mean, in units of its action std (how far the statistics alone move what it does);
* the same for the first checkpoint's discriminator logit on the expert pairs (common (t, eps) draws for both
  normalisations, averaged over ``--draws`` draws), when the run has a diffusion discriminator.

The recipes' count-based normaliser (``--obs-norm-decay 1.0``, the default) moves little late in a run; an EMA
(``--obs-norm-decay 0.9999``, an earlier default) follows the policy's state distribution of the last
few iterations.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tensordict import TensorDict

from edail_common.methods import METHODS
from edail_common.build import build_actor_critic
from edail_common.restore import restore_run



@torch.no_grad()
def drift(first: str | Path | dict, second: str | Path | dict, draws: int = 16,
          seed: int = 0) -> dict[str, torch.Tensor | float]:
    """``scale_ratio`` and ``mean_shift`` per feature, ``action_shift`` (mean |Δ action mean| / action std) and
    ``logit_shift`` (mean |Δ logit|, NaN without a diffusion discriminator) on the first checkpoint's expert
    subset, as described in the module docstring (checkpoints as paths or loaded dicts)."""
    run_a, run_b = restore_run(first), restore_run(second)
    cfg = run_a.cfg
    expert = run_a.expert()
    obs, act = expert["observation"], expert["action"]
    (loc_a, scale_a), (loc_b, scale_b) = ((run.vecnorm.loc["observation"].float(),
                                           run.vecnorm.scale["observation"].float()) for run in (run_a, run_b))
    if loc_a.shape != loc_b.shape:
        raise ValueError(f"observation sizes differ: {loc_a.shape[-1]} and {loc_b.shape[-1]}; same run needed")
    norm_a, norm_b = run_a.normalise(obs), run_b.normalise(obs)  # each with its statistics, then its clip
    actor, _ = build_actor_critic(cfg, obs.shape[-1], act.shape[-1])
    actor.load_state_dict(run_a.ckpt["actor"])
    net = actor.module[0].module  # obs -> (loc, scale)
    (mu_a, std), (mu_b, _) = net(norm_a), net(norm_b)
    result: dict[str, torch.Tensor | float] = {
        "scale_ratio": scale_b / scale_a, "mean_shift": (loc_b - loc_a) / scale_a,
        "action_shift": ((mu_b - mu_a).abs() / std).mean().item(), "logit_shift": float("nan")}
    if METHODS[cfg.method].discriminator == "diffusion":
        disc = run_a.discriminator(obs.shape[-1], act.shape[-1])
        shifts = []
        for k in range(draws):  # the same draws for both normalisations: only the statistics differ
            logits = []
            for norm in (norm_a, norm_b):
                torch.manual_seed(seed + k)
                logits.append(disc(TensorDict(observation=norm, action=act, batch_size=[obs.shape[0]]))["disc_logit"])
            shifts.append(logits[1] - logits[0])
        result["logit_shift"] = torch.stack(shifts).mean(0).abs().mean().item()
    return result


def main(argv: list[str] | None = None) -> dict[str, torch.Tensor | float]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("first", type=Path, help="the earlier checkpoint: its policy and D are probed")
    p.add_argument("second", type=Path, help="the later checkpoint: only its statistics are used")
    p.add_argument("--draws", type=int, default=16, help="(t, eps) draws averaged per logit")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    first, second = restore_run(args.first), restore_run(args.second)
    result = drift(first.ckpt, second.ckpt, draws=args.draws)
    print(f"{args.first} ({first.frames} frames) -> statistics of {args.second} ({second.frames} frames)")
    print("  scale ratio per feature:", [round(v, 3) for v in result["scale_ratio"].tolist()])
    print("  mean shift per feature (old scales):", [round(v, 3) for v in result["mean_shift"].tolist()])
    print(f"  policy: mean |change of the action mean| {result['action_shift']:.3f} action stds")
    print(f"  discriminator: mean |change of the logit| on the expert pairs {result['logit_shift']:.3f}")
    return result

