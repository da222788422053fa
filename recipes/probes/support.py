"""Where a policy's exploratory candidates lie relative to the expert data: what the support gate would refuse.

    python recipes/probe.py support runs/<edail run>/checkpoint.pt --envs 32 --margins 1 2 3

The checkpoint's policy plays ``--envs`` envs for 60 steps (frozen normaliser, as ``probes.reward_noise``). Its
*candidates* are the pairs the run's ``ExploratorySplit`` would select: one-draw ``D >= tau``, with the
checkpoint's ``tau``. For each pair, :func:`support_excess` gives how far each normalised observation entry lies
outside the per-entry [min, max] box of the run's expert subset; a pair passes
``--explore-support-margin m`` (``ExploratorySplit(support_margin=m)``, docs/concepts.md deviation 20) exactly
when its largest excess is ``<= m``. It prints one JSON line: the number of pairs and of candidates, the share of
candidates and of all pairs that each margin admits, and the observation entries that most often put a
candidate more than the first margin outside (FetchPush entries by name).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from edail_common.methods import METHODS
from edail_common.restore import draw_logits, restore_run

FETCHPUSH_ENTRIES = ("grip_x", "grip_y", "grip_z", "block_x", "block_y", "block_z", "rel_x", "rel_y", "rel_z",
                     "finger_r", "finger_l", "block_tilt_x", "block_tilt_y", "goal_x", "goal_y", "goal_z")


def support_excess(obs: torch.Tensor, expert_obs: torch.Tensor) -> torch.Tensor:
    """``[N, F]``: how far each entry of ``obs`` lies below the expert's per-entry minimum or above its maximum
    (0 inside). ``ExploratorySplit(support_margin=m)`` admits a pair iff its row's largest value is ``<= m``.

    >>> support_excess(torch.tensor([[0.5, 3.0], [-2.0, 1.0]]), torch.tensor([[0.0, 0.0], [1.0, 2.0]]))
    tensor([[0., 1.],
            [2., 0.]])
    """
    low, high = expert_obs.amin(0), expert_obs.amax(0)
    return torch.maximum(low - obs, obs - high).clamp_min(0.0)


@torch.no_grad()
def probe(ckpt: str | Path | dict, envs: int, margins: list[float], seed: int = 0) -> dict:
    """The summary the module docstring describes, for a checkpoint (a path or a loaded dict)."""
    run = restore_run(ckpt)
    cfg = run.cfg
    if METHODS[cfg.method].discriminator != "diffusion":
        raise ValueError(f"probes.support: needs a diffusion-classifier run (drail/edail), got {cfg.method!r}")
    torch.manual_seed(seed)
    expert = run.normalise(run.expert()["observation"])
    obs, act = run.agent_pairs(envs, 60, seed + 321)
    disc = run.discriminator(obs.shape[-1], act.shape[-1])
    tau = run.split.tau if "split" in run.ckpt else cfg.edail.tau_min
    candidate = torch.sigmoid(draw_logits(disc, obs, act, 1)[0]) >= tau
    excess = support_excess(obs, expert)
    largest = excess.amax(-1)
    names = FETCHPUSH_ENTRIES if cfg.task == "fetchpush" else tuple(str(i) for i in range(obs.shape[-1]))
    outside = (excess[candidate] > margins[0]).float().mean(0) if candidate.any() else torch.zeros(obs.shape[-1])
    top = outside.argsort(descending=True)[:4]

    def share(mask: torch.Tensor, m: float) -> float:
        return round((largest[mask] <= m).float().mean().item(), 4) if mask.any() else float("nan")

    everything = torch.ones_like(candidate)
    return {"frames": run.ckpt["frames"], "tau": round(tau, 4), "pairs": len(obs), "candidates": int(candidate.sum()),
            "candidates_admitted": {str(m): share(candidate, m) for m in margins},
            "pairs_admitted": {str(m): share(everything, m) for m in margins},
            f"entries_most_outside_{margins[0]}": {names[i]: round(outside[i].item(), 4) for i in top.tolist()}}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="a DRAIL / EDAIL checkpoint.pt / final.pt")
    p.add_argument("--envs", type=int, default=32, help="envs x 60 steps of the checkpoint's policy")
    p.add_argument("--margins", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    result = probe(args.checkpoint, args.envs, args.margins, args.seed)
    print(json.dumps(result))
    return result

