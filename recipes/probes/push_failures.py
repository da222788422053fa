"""How a FetchPush policy's episodes end: success, or which kind of failure.

    python recipes/probe.py push_failures runs/<fetchpush run>/final.pt --episodes 200 [--deterministic]

The checkpoint's policy runs the first episode of ``--episodes`` evaluation envs, exactly as
``recipes/evaluate.py`` does (frozen normaliser, env seeds 20000 + k, stochastic actions unless
``--deterministic``), and each episode is put in one class by its raw (unnormalised) states:

* ``success``: the block came within 5 cm of the goal (the task's success);
* ``fell``: the block ended below ``z = 0.40`` (the table top holds it at 0.425): pushed off the table;
* ``untouched``: the block moved less than 1 cm in xy;
* ``away``: the block moved but ended no nearer the goal than it started;
* ``short``: the block ended nearer the goal, not within 5 cm.

It prints one JSON line: the fraction of episodes in each class, plus the medians over the failed episodes of
the block's final and closest distance to the goal, the gripper's closest distance to the block, and the
block's lateral miss (its distance from the start→goal line when it is first level with the goal, or at its
largest progress towards it), and, of the failures more than 1 cm off that line, the share on its left (seen
travelling from the block's start to the goal; a policy without a bias misses on either side about equally).
Over all episodes whose block moved, ``contact_behind_share`` is the share whose first contact (the first state
with the block 1 cm from its start) had the gripper behind the block, on its far side from the goal, where the
expert pushes from; a policy that goes straight for the block meets it from the goal's side and pushes it away.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from torchrl.envs import RenameTransform

from edail_common.evaluation import first_episodes
from edail_common.restore import frozen_policy_env, restore_run

from edail_trl.envs.fetch_push import block_on_table

GRIP, BLOCK, REL, GOAL = slice(0, 3), slice(3, 6), slice(6, 9), slice(13, 16)  # the 16-d DRAIL observation
CLASSES = ("success", "fell", "untouched", "away", "short")


def classify(raw: torch.Tensor, success: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-episode class and distances from raw observations ``[n, T + 1, 16]`` (the reset state, then each
    step's next state, up to the end of the episode; a finished episode's later rows repeat its last state)
    and the success flag ``[n]``.

    >>> raw = torch.zeros(2, 3, 16); raw[..., 5] = 0.425; raw[:, :, 13] = 0.2   # goal 20 cm along x
    >>> raw[0, 1:, 3] = 0.18                                       # episode 0: block pushed to 2 cm off
    >>> out = classify(raw, torch.tensor([True, False]))
    >>> [CLASSES[i] for i in out["label"]], [round(d, 2) for d in out["final_distance"].tolist()]
    (['success', 'untouched'], [0.02, 0.2])
    """
    block0, goal = raw[:, 0, BLOCK][:, :2], raw[:, 0, GOAL][:, :2]
    block_xy = raw[..., BLOCK][..., :2]
    start = (block0 - goal).norm(dim=-1)
    dist = (block_xy - goal[:, None]).norm(dim=-1)
    final = dist[:, -1]
    moved = (block_xy[:, -1] - block0).norm(dim=-1)
    fell = ~block_on_table(raw[:, -1])  # the episode's last state
    label = torch.full_like(final, CLASSES.index("short"), dtype=torch.long)
    label[final >= start] = CLASSES.index("away")
    label[moved < 0.01] = CLASSES.index("untouched")
    label[fell] = CLASSES.index("fell")
    label[success] = CLASSES.index("success")
    # lateral miss: the block's distance from the start->goal line at the first step it is level with the goal
    # (its progress along the line reaches the goal's), or at its largest progress if it never gets there
    axis = (goal - block0) / start.clamp_min(1e-6)[:, None]
    along = ((block_xy - block0[:, None]) * axis[:, None]).sum(-1)
    reached = along >= start[:, None]
    level = torch.where(reached.any(dim=1), reached.float().argmax(dim=1), along.argmax(dim=1))
    offset = block_xy[torch.arange(len(raw)), level] - block0
    lateral = (offset - (offset * axis).sum(-1, keepdim=True) * axis).norm(dim=-1)
    left = axis[:, 0] * offset[:, 1] - axis[:, 1] * offset[:, 0] > 0  # seen travelling from the start to the goal
    # first contact: the first state with the block 1 cm or more from its start (the "untouched" threshold);
    # was the gripper behind it (on its far side from the goal, where a push sends it towards the goal)?
    shifted = (block_xy - block0[:, None]).norm(dim=-1) >= 0.01
    first = shifted.float().argmax(dim=1)
    gripper_from_block = -raw[torch.arange(len(raw)), first, REL][:, :2]
    return {"label": label, "final_distance": final, "closest_distance": dist.min(dim=1).values,
            "closest_gripper": raw[..., REL].norm(dim=-1).min(dim=1).values, "lateral_miss": lateral,
            "miss_left": left, "touched": shifted.any(dim=1),
            "contact_behind": (gripper_from_block * -axis).sum(-1) > 0}


def rollout_raw(ckpt: str | Path | dict, episodes: int, seed: int = 20_000,
                deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The raw observations ``[episodes, T + 1, 16]`` of each env's first episode (padded with its last state)
    and their success flags, from the checkpoint's (a path or a loaded dict) policy in frozen-normaliser
    evaluation envs."""
    run = restore_run(ckpt)
    if run.cfg.task != "fetchpush":
        raise ValueError("probes.push_failures reads the 16-d fetchpush observation; this run's task is "
                         f"{run.cfg.task!r}")
    env, actor = frozen_policy_env(run.ckpt, episodes, seed)
    try:
        # a copy of the observation before the normaliser sees it (the env's first transform)
        env.insert_transform(0, RenameTransform(["observation"], ["raw_observation"], create_copy=True))
        with torch.random.fork_rng():
            torch.manual_seed(seed)  # as recipes/evaluate.py: the same episodes, the same action noise
            states, success = [], torch.zeros(episodes, dtype=torch.bool)
            finished = torch.zeros(episodes, dtype=torch.bool)
            for td, new in first_episodes(actor, env, deterministic=deterministic):
                if not states:
                    states.append(td["raw_observation"])  # the reset state
                # a finished episode's row keeps repeating its final state
                states.append(torch.where(finished[:, None], states[-1], td["next", "raw_observation"]))
                success[new] = td["next", "success"].reshape(episodes)[new]
                finished |= new
    finally:
        env.close()
    raw = torch.stack(states, dim=1)
    return raw, success


def summarise(out: dict[str, torch.Tensor]) -> dict[str, float]:
    n = len(out["label"])
    result = {c: (out["label"] == i).sum().item() / n for i, c in enumerate(CLASSES)}
    failed = out["label"] != CLASSES.index("success")
    for key in ("final_distance", "closest_distance", "closest_gripper", "lateral_miss"):
        result[f"failed_{key}_median"] = out[key][failed].median().item() if failed.any() else float("nan")
    touched = out["touched"]
    result["contact_behind_share"] = (out["contact_behind"][touched].float().mean().item() if touched.any()
                                      else float("nan"))
    aside = failed & (out["lateral_miss"] > 0.01)  # failures whose block left the line by more than 1 cm
    result["failed_miss_left_share"] = out["miss_left"][aside].float().mean().item() if aside.any() else float("nan")
    return {**result, "episodes": float(n)}


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="a fetchpush run's checkpoint.pt / final.pt")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--deterministic", action="store_true", help="the mean action instead of a sample")
    p.add_argument("--seed", type=int, default=20_000)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    raw, success = rollout_raw(args.checkpoint, args.episodes, args.seed, args.deterministic)
    result = summarise(classify(raw, success))
    print(json.dumps({k: round(v, 4) for k, v in result.items()}))
    return result

