"""Evaluate a run's checkpoint on more episodes than the run's own evaluations.

    python recipes/evaluate.py runs/edail_fetchpush_0.01_s0/final.pt --episodes 200 [--deterministic]
    python recipes/evaluate.py runs/<run>/checkpoint_*.pt --episodes 200   # several checkpoints + their mean
    python recipes/evaluate.py docs/results/policies/<run>.pt --episodes 200  # a policy file (load_policy)

The run's policy acts in ``--episodes`` fresh evaluation envs of its task (the task's protocol, the run's
``init_noise``), with the observation normaliser frozen at the checkpoint's statistics, exactly as the run's
periodic evaluations do (``edail_common.evaluation.evaluate``: the first episode of each env, stochastic
actions unless ``--deterministic``). It prints one JSON line: ``success_rate`` with its binomial standard
error, ``return``, ``episode_length``, and the episodes and seed used. A run's own evaluations have 20
episodes (a standard error of up to 11 points); 200 bring it to 3.5. ``--save`` also writes each checkpoint's
line to a JSON file beside it (``final.pt`` on 200 episodes: ``final_eval_200.json``), which
``recipes/aggregate.py --final-episodes 200`` puts in its tables.

Given several checkpoints (e.g. the ``checkpoint_<frames>.pt`` that ``--keep-checkpoints true`` keeps), it
prints one line per checkpoint and then their summary: the mean success rate, its spread between checkpoints
and the standard error that the episodes alone give the mean (every checkpoint plays the same env seeds, so
where outcomes correlate across checkpoints this understates it). One checkpoint of an adversarial run samples a
policy whose success rate wanders from iteration to iteration (docs/experiments/bootstrap-success-positive.md);
the mean over the last few checkpoints is the steadier figure.

Two swaps separate what moved between two checkpoints of one run: ``--normaliser-from OTHER`` evaluates
with the other checkpoint's observation statistics, ``--action-std-from OTHER`` with its action std (the
policy's state-independent log-std), each with this checkpoint's weights otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

import torch

from edail_common.build import arm_joint_options
from edail_common.evaluation import evaluate
from edail_common.restore import frozen_policy_env
from edail_common.run_io import load_checkpoint
from run_logs import evaluation_file

from edail_trl import load_policy
from edail_trl.envs import make_env
from edail_trl.errors import InputError, run_command
from edail_trl.policy_io import POLICY_FORMAT

LOG_STD = "module.0.module.log_std"  # the actor's state-independent log-std in its state_dict


def evaluate_checkpoint(path: str | Path, episodes: int = 200, *, deterministic: bool = False,
                        seed: int = 20_000, normaliser_from: str | Path | None = None,
                        action_std_from: str | Path | None = None) -> dict[str, float]:
    """Success rate (± binomial standard error), return and length of ``episodes`` episodes of the
    checkpoint's policy, envs seeded ``seed + k`` and actions drawn from ``torch.manual_seed(seed)``.

    ``normaliser_from``: another checkpoint of the same task whose observation statistics replace this
    one's, to measure how much the policy's behaviour hangs on the statistics it was trained with.
    ``action_std_from``: another checkpoint of the same task whose action log-std replaces this one's (the
    action means stay this checkpoint's), to tell a change of the noise from a change of the means."""
    if episodes < 1:
        raise InputError(f"episodes must be >= 1, got {episodes}")
    state = load_checkpoint(path)
    if state.get("format") == POLICY_FORMAT:  # a policy file: it normalises the env's raw observations itself
        if normaliser_from is not None or action_std_from is not None:
            raise InputError(f"{path}: --normaliser-from / --action-std-from need a training checkpoint, "
                             "not a policy file")
        actor, meta = load_policy(path, deterministic=deterministic), state["metadata"]
        # the FetchPush arm's physics the policy was trained in (files from before the option: the default)
        physics = arm_joint_options(meta.get("arm_joint_limits", "limited"))
        env = make_env(meta["task"], num_envs=episodes, seed=seed, init_noise=meta["init_noise"], **physics)
        frames = meta["frames"]
    else:
        ckpt = _adversarial_checkpoint(path)
        stats = None if normaliser_from is None else _adversarial_checkpoint(normaliser_from)["vecnorm"]
        if action_std_from is not None:
            other = _adversarial_checkpoint(action_std_from)["actor"]
            ckpt = {**ckpt, "actor": {**ckpt["actor"], LOG_STD: other[LOG_STD]}}
        env, actor = frozen_policy_env(ckpt, episodes, seed, stats=stats)
        frames = ckpt["frames"]
    try:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            result = evaluate(actor, env, deterministic=deterministic)
    finally:
        env.close()
    p = result["success_rate"]
    return {**result, "success_se": math.sqrt(p * (1.0 - p) / episodes), "episodes": float(episodes),
            "frames": float(frames), "deterministic": float(deterministic), "seed": float(seed)}


def summarise(results: list[dict[str, float]]) -> dict[str, float]:
    """Mean success rate of several checkpoints' evaluations, the population standard deviation between
    them, and the standard error of the mean from the episodes alone (``sqrt(sum(se_i**2)) / n``).

    >>> s = summarise([{"success_rate": 0.5, "success_se": 0.03, "frames": 1.0},
    ...                {"success_rate": 0.7, "success_se": 0.04, "frames": 2.0}])
    >>> {k: round(v, 4) for k, v in s.items()}
    {'checkpoints': 2.0, 'success_rate_mean': 0.6, 'success_rate_std': 0.1, 'success_se_of_mean': 0.025, 'first_frames': 1.0, 'last_frames': 2.0}
    """
    if not results:
        raise InputError("summarise needs at least one evaluation")
    rates = [r["success_rate"] for r in results]
    n = len(rates)
    return {"checkpoints": float(n), "success_rate_mean": statistics.fmean(rates),
            "success_rate_std": statistics.pstdev(rates),
            "success_se_of_mean": math.sqrt(sum(r["success_se"] ** 2 for r in results)) / n,
            "first_frames": min(r["frames"] for r in results), "last_frames": max(r["frames"] for r in results)}


def _adversarial_checkpoint(path: str | Path) -> dict:
    ckpt = load_checkpoint(path)
    if not {"actor", "vecnorm"} <= set(ckpt):  # a BC final.pt has the actor and the demonstrations' normaliser
        raise InputError(f"{path}: needs an adversarial run's checkpoint ('actor' and 'vecnorm'); "
                         "a BC run evaluates itself at its end")
    return ckpt


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Prints and returns the one checkpoint's evaluation, or, given several, their :func:`summarise`."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", type=Path, nargs="+", metavar="checkpoint",
                   help="a run's checkpoint.pt / final.pt / policy.pt; several: each, then their mean")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--deterministic", action="store_true", help="the mean action instead of a sample")
    p.add_argument("--seed", type=int, default=20_000, help="env seeds seed + k; the action noise's seed")
    p.add_argument("--normaliser-from", type=Path, default=None,
                   help="use this checkpoint's observation statistics instead of the evaluated one's")
    p.add_argument("--action-std-from", type=Path, default=None,
                   help="use this checkpoint's action std (log-std) instead of the evaluated one's")
    p.add_argument("--save", action="store_true",
                   help="also write each checkpoint's line to <checkpoint>_eval_<episodes>.json beside it")
    args = p.parse_args(argv)
    if args.save and (args.normaliser_from or args.action_std_from):  # the file must hold the checkpoint's own score
        p.error("--save keeps a checkpoint's own evaluation: not with --normaliser-from or --action-std-from")
    torch.set_num_threads(1)
    results = []
    for path in args.checkpoints:
        result = evaluate_checkpoint(path, args.episodes, deterministic=args.deterministic, seed=args.seed,
                                     normaliser_from=args.normaliser_from, action_std_from=args.action_std_from)
        line = {k: round(v, 4) for k, v in result.items()}
        if args.save:
            evaluation_file(path, args.episodes, args.deterministic).write_text(json.dumps(line) + "\n")
        print(json.dumps(line if len(args.checkpoints) == 1 else {"checkpoint": str(path), **line}), flush=True)
        results.append(result)
    if len(results) == 1:
        return results[0]
    summary = summarise(results)
    print(json.dumps({"summary": {k: round(v, 4) for k, v in summary.items()}}))
    return summary


if __name__ == "__main__":
    run_command(main)
