"""What is in a FetchPush run's exploratory buffer, and how a discriminator scores it.

    python recipes/probe.py exploratory runs/grid/edail_fetchpush_0.01_s1/final.pt \
        --score-with runs/grid/drail_fetchpush_0.01_s1/final.pt

For the checkpoint of an EDAIL FetchPush run it prints:

* the agent's mean block height, from the observation normaliser's running mean (entry 5 of the 16-d
  observation; the block rests on the table at z = 0.425, so a lower mean means blocks knocked off the table);
* how many of the buffer's pairs have the block below the table (z < 0.4);
* D (each logit averaged over ``--draws`` (t, eps) draws) on the run's expert subset, on the buffer's
  off-table and on-table pairs and on the off-table and on-table pairs of the checkpoint's own policy
  (``--agent-envs`` envs × 60 steps, frozen normaliser), with the mean largest |normalised feature| of each set;
* of the push steps in those sets (``edail_trl.envs.fetch_push.push_phase``: gripper at the block, block on the
  table) their number, the sideways (x) action's mean ± std and D, which shows whether the buffer hands D the
  policy's own way of pushing as positives;

and the same D columns for every ``--score-with`` checkpoint (e.g. a DRAIL run, whose D never trained on
exploratory positives), each with its own normaliser statistics. The buffer stores observations normalised with
the statistics in force when they were selected; they are mapped back with the checkpoint's final statistics,
which is exact for the recipes' count-based normaliser and an approximation for an EMA (docs/concepts.md §6).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from edail_common.restore import averaged_d, restore_run

from edail_trl.envs.fetch_push import BLOCK_Z_INDEX, block_on_table, push_phase


def push_steps(name: str, raw: torch.Tensor, act: torch.Tensor, d_of) -> str:
    """``name: n N, x action mean ± std, D d`` over the push steps of raw observations ``raw``; ``d_of(obs,
    act)`` scores them."""
    keep = push_phase(raw)
    if not keep.any():
        return f"{name}: n 0"
    x = act[keep, 0]
    spread = x.std().item() if len(x) > 1 else float("nan")
    return f"{name}: n {len(x)}, x action {x.mean():+.3f} ± {spread:.3f}, D {d_of(raw[keep], act[keep]):.3f}"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="an EDAIL FetchPush checkpoint.pt / final.pt")
    p.add_argument("--score-with", type=Path, nargs="*", default=[], help="other runs' checkpoints whose D to use")
    p.add_argument("--draws", type=int, default=8, help="(t, eps) draws averaged per logit")
    p.add_argument("--agent-envs", type=int, default=32,
                   help="envs x 60 steps of the checkpoint's policy whose pairs D also scores (0: none)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.manual_seed(args.seed)

    run = restore_run(args.checkpoint)
    if run.cfg.task != "fetchpush":
        raise SystemExit(f"probes.exploratory: FetchPush runs only (entry {BLOCK_Z_INDEX} is the block height), "
                         f"got task {run.cfg.task!r}")
    loc = run.vecnorm.loc["observation"].float()
    obs, act = run.buffer_pairs(slot_order=True)  # the order the draws met the pairs in the recorded numbers
    n = obs.shape[0]
    expert = run.expert()
    if n:
        obs = run.denormalise(obs)
    else:  # nothing selected yet (e.g. a smoke run)
        obs, act = expert["observation"][:0], expert["action"][:0]
    off = ~block_on_table(obs)
    print(f"{args.checkpoint}: {run.frames} frames; agent block height (normaliser mean) "
          f"{loc[BLOCK_Z_INDEX]:.3f}; buffer {n} pairs, {int(off.sum())} ({off.float().mean():.0%}) with the block "
          f"below the table")
    sets = {"expert subset": (expert["observation"], expert["action"]),
            "buffer off-table": (obs[off], act[off]), "buffer on-table": (obs[~off], act[~off])}
    if args.agent_envs:
        agent_obs, agent_act = run.agent_pairs(args.agent_envs, 60, args.seed + 321)
        agent_obs = run.denormalise(agent_obs)
        agent_off = ~block_on_table(agent_obs)
        print(f"  agent pairs {len(agent_obs)}, {int(agent_off.sum())} ({agent_off.float().mean():.0%}) with the "
              f"block below the table")
        sets |= {"agent off-table": (agent_obs[agent_off], agent_act[agent_off]),
                 "agent on-table": (agent_obs[~agent_off], agent_act[~agent_off])}
    disc_own = run.discriminator(obs.shape[-1], act.shape[-1])
    for path in [args.checkpoint, *args.score_with]:
        other = run if path == args.checkpoint else restore_run(path)
        disc = disc_own if other is run else other.discriminator(obs.shape[-1], act.shape[-1])
        mu, sd = other.vecnorm.loc["observation"].float(), other.vecnorm.scale["observation"].float()
        cells = []
        for name, (o, a) in sets.items():
            absmax = ((o - mu) / sd).abs().amax(-1).mean().item() if len(o) else float("nan")  # before the clip
            cells.append(f"{name}: D {averaged_d(disc, other.normalise(o), a, args.draws):.3f}, max|z| {absmax:.1f}")
        print(f"  D of {path} ({other.cfg.method}): " + "; ".join(cells))
    on_table = {name: pair for name, pair in sets.items() if "off-table" not in name}
    print("  push steps, with the checkpoint's D: " + "; ".join(
        push_steps(name, o, a, lambda o, a: averaged_d(disc_own, run.normalise(o), a, args.draws))
        for name, (o, a) in on_table.items()))
