"""What a FetchPush run's discriminator becomes when it trains on with and without the exploratory positives.

    python recipes/probe.py buffer_ablation runs/<fetchpush run>/final.pt --updates 50

From the checkpoint's discriminator, optimiser state and exploratory split, two copies train on for
``--updates`` discriminator updates of the run's own configuration (``build_trainer``: its negatives, batch
size, steps per update, gate and sampling), on the same data: the run's expert subset, and the pairs of the
checkpoint's policy (``--agent-envs`` envs × 60 steps, frozen normaliser) as the agent batch of every update.
``with`` keeps the buffer's pairs as extra positives, as EDAIL trains; ``without`` has none, as DRAIL trains.
The buffer stays at the checkpoint's contents (the loop would refresh it from every rollout).

For the checkpoint's D and for each copy it prints one JSON line: D (each logit averaged over ``--draws``
(t, eps) draws, then over the pairs) on the expert subset, on the buffer, and on the policy's own steps: those
with the block on the table, split into push steps (``edail_trl.envs.fetch_push.push_phase``) and the rest,
and those with the block off the table; and, on the policy's push steps, ``push_gain``: how much the mean
logit rises when the sideways (x) action moves by ``--shift`` towards the expert's mean push (the same draws
for both, so the gain carries no draw noise), next to ``one_draw_noise``, the noise of a one-draw logit that a
per-step reward carries. If the exploratory positives
are what makes D score the policy's non-push steps like the expert's, ``without`` scores them lower than
``with`` does, and its ``push_gain`` is larger.
"""
from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import torch
from tensordict import TensorDict

from edail_common.build import ACT, OBS, build_trainer
from edail_common.restore import RestoredRun, averaged_d, restore_run, shifted_logits

from edail_trl.envs.fetch_push import block_on_table, push_phase



def train_copy(run: RestoredRun, expert: TensorDict, agent: TensorDict, updates: int, *, exploratory: bool,
               seed: int) -> torch.nn.Module:
    """A copy of the run's D after ``updates`` more discriminator updates of the run's configuration on
    ``expert`` and ``agent`` (normalised pairs), with or without the buffer's pairs as extra positives."""
    disc = run.discriminator(expert[OBS].shape[-1], expert[ACT].shape[-1]).train()
    trainer = build_trainer(run.cfg, disc, copy.deepcopy(run.split), exploratory=exploratory)
    trainer.optimizer.load_state_dict(run.ckpt["disc_optim"])
    torch.manual_seed(seed)
    for _ in range(updates):
        trainer.update(expert, agent)
    return disc.eval()


def scores(disc: torch.nn.Module, sets: dict[str, tuple[torch.Tensor, torch.Tensor]], push: tuple[torch.Tensor, ...],
           shift: float, draws: int, seed: int) -> dict[str, float]:
    """D on each of ``sets`` (normalised pairs; NaN for an empty one), and the push steps' ``push_gain`` for
    ``push = (obs, act)`` with the sideways action moved by ``shift``, with ``one_draw_noise``."""
    out = {}
    for name, (obs, act) in sets.items():
        torch.manual_seed(seed)
        out[f"d_{name}"] = averaged_d(disc, obs, act, draws)
    if len(push[0]):
        by_shift, noise = shifted_logits(disc, push[0], push[1], 0, [shift], draws, seed)
        out |= {"push_gain": by_shift[shift] - by_shift[0.0], "one_draw_noise": noise}
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="an EDAIL FetchPush checkpoint.pt / final.pt")
    p.add_argument("--updates", type=int, default=50, help="discriminator updates of each copy")
    p.add_argument("--agent-envs", type=int, default=32, help="envs x 60 steps of the policy: the agent data")
    p.add_argument("--shift", type=float, default=0.2, help="size of the sideways action move on the push steps")
    p.add_argument("--draws", type=int, default=8, help="(t, eps) draws averaged per logit")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.updates < 0:
        raise SystemExit(f"probes.buffer_ablation: --updates must be >= 0, got {args.updates}")
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)  # the policy's action draws: the same pairs for the same --seed
    run = restore_run(args.checkpoint)
    if run.cfg.task != "fetchpush" or not run.cfg.exploratory:
        raise SystemExit("probes.buffer_ablation: needs an EDAIL FetchPush run (exploratory positives), got "
                         f"method {run.cfg.method!r} on task {run.cfg.task!r}")
    raw_expert = run.expert()
    expert = TensorDict({OBS: run.normalise(raw_expert[OBS]), ACT: raw_expert[ACT]}, batch_size=[len(raw_expert)])
    obs, act = run.agent_pairs(args.agent_envs, 60, args.seed + 321)
    agent = TensorDict({OBS: obs, ACT: act}, batch_size=[len(obs)])
    raw = run.denormalise(obs)
    pushing, on_table = push_phase(raw), block_on_table(raw)
    expert_push = push_phase(raw_expert[OBS])
    towards = torch.sign(raw_expert[ACT][expert_push, 0].mean() - act[pushing, 0].mean()).item() or 1.0
    sets = {"expert": (expert[OBS], expert[ACT]), "buffer": run.buffer_pairs(slot_order=True),
            "policy_push": (obs[pushing], act[pushing]),
            "policy_other_on_table": (obs[on_table & ~pushing], act[on_table & ~pushing]),
            "policy_off_table": (obs[~on_table], act[~on_table])}
    common = {"frames": run.frames, "policy_pairs": len(obs), "policy_push_steps": int(pushing.sum()),
              "policy_push_x": act[pushing, 0].mean().item() if pushing.any() else float("nan"),
              "shift": towards * args.shift, "updates": args.updates}
    discs = {"checkpoint": run.discriminator(obs.shape[-1], act.shape[-1])}
    for variant, exploratory in (("with", True), ("without", False)):
        discs[variant] = train_copy(run, expert, agent, args.updates, exploratory=exploratory, seed=args.seed)
    results = []
    for name, disc in discs.items():
        result = {"d": name, **common, **scores(disc, sets, (obs[pushing], act[pushing]), towards * args.shift,
                                                args.draws, args.seed)}
        print(json.dumps(result))
        results.append(result)
    return results


if __name__ == "__main__":
    main()
