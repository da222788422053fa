"""Generate expert demonstrations with the scripted experts (deterministic by seed).

Usage::

    python -m edail_trl.make_demos --task fetchpush                 # phased DRAIL-port, 20,311 pairs
    python -m edail_trl.make_demos --task maze2d                    # BFS + PD, 18,525 pairs
    python -m edail_trl.make_demos --task fetchpush-v4              # closed-loop, 20,000 pairs
    python -m edail_trl.make_demos --task handrotate                # CEM gaits picked by simulation, 10,000
    python -m edail_trl.make_demos --task antreach                  # CEM gaits, replanned by simulation, 25,000
    python -m edail_trl.make_demos --task fetchpush --expert closed-loop --pairs 2000 --out /tmp/x.npz
    python -m edail_trl.make_demos --export-minari hopper             # the shipped demos as a Minari dataset

Episodes run in the task's own gymnasium env (the one ``make_env`` wraps), so the stored observations are
exactly what the learner sees. Only successful episodes are kept: for end-on-success tasks the episode ends
at its first success (what our env does, and what the reference's ``trim_episodes_trans`` makes of DRAIL's
60-step recordings); for tasks that do not terminate (``fetchpush-v4``, or ``--full-episodes``) an episode
is kept when the block is within 5 cm of the goal at its last step (DRAIL's ``GoalTrajSaver`` rule).
With ``--pairs N`` whole episodes are collected until at least N pairs exist and the last episode is cut so
that exactly N remain (its final pair then has ``done = False``); ``--episodes E`` keeps E whole episodes.
Episode ``k`` is reset with the k-th seed drawn from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

import numpy as np
from tqdm import tqdm

from edail_trl.data import DEMO_DIR, demo_source, read_demos, save_demos
from edail_trl.envs import make_gym_env, task_spec
from edail_trl.errors import InputError, run_command
from edail_trl.minari_io import MINARI_PREFIX, write_minari_dataset
from edail_trl.experts import SCRIPTED, make_expert, run_episode

#: the paper's full dataset sizes (Table II); fetchpush-v4 has no paper counterpart (400 × 50 steps);
#: handrotate: DRAIL's ``hand_10000.pt`` size; antreach: 500 successful 50-step episodes (the episode never ends
#: early, so every kept episode has 50 pairs).
PAPER_PAIRS = {"fetchpush": 20311, "maze2d": 18525, "fetchpush-v4": 20000, "handrotate": 10000, "antreach": 25000}
FETCH_THRESHOLD = 0.05


def _ends_in_goal(task: str, episode: dict) -> bool:
    """Success at the last step (not just at some step): object within 5 cm / agent within the radius."""
    if task.startswith("fetchpush"):
        last = episode["next_observation"][-1]
        return bool(np.linalg.norm(last[3:6] - last[-3:]) < FETCH_THRESHOLD)
    return bool(episode["success"])


def generate(
    task: str,
    *,
    expert: str | None = None,
    pairs: int | None = None,
    episodes: int | None = None,
    seed: int = 0,
    full_episodes: bool = False,
    progress: bool = True,
) -> tuple[dict[str, np.ndarray], dict]:
    """Collect successful expert episodes; returns (arrays for :func:`save_demos`, statistics).

    Exactly one of ``pairs`` / ``episodes`` may be given; neither means the paper's pair count.
    """
    if task not in SCRIPTED:
        raise ValueError(f"no scripted expert for task {task!r}; scripted tasks: {', '.join(SCRIPTED)}")
    if pairs is not None and episodes is not None:
        raise ValueError("give --pairs or --episodes, not both")
    if pairs is None and episodes is None:
        pairs = PAPER_PAIRS[task]
    kind = expert or SCRIPTED[task][0]
    env = make_gym_env(task, end_on_success=False) if full_episodes else make_gym_env(task)
    policy = make_expert(task, kind)
    check_last = full_episodes or not _end_on_success(task)
    rng = np.random.default_rng(seed)
    kept: list[dict] = []
    n_pairs = attempts = 0
    first_success: list[int] = []
    target = pairs if pairs is not None else episodes
    bar = tqdm(total=target, unit="pairs" if pairs is not None else "eps", disable=not progress, desc=task)
    while (n_pairs < pairs) if pairs is not None else (len(kept) < episodes):
        ep = run_episode(env, policy, seed=int(rng.integers(2**31 - 1)))
        attempts += 1
        ok = _ends_in_goal(task, ep) if check_last else ep["success"]
        if not ok:
            continue
        kept.append(ep)
        first_success.append(ep["first_success"])
        n_pairs += len(ep["action"])
        bar.update(min(len(ep["action"]), pairs - bar.n) if pairs is not None else 1)
    bar.close()
    env.close()

    cols = {k: np.concatenate([ep[k] for ep in kept]) for k in ("observation", "action", "next_observation")}
    done = np.concatenate([ep["terminated"] | ep["truncated"] for ep in kept])
    episode = np.concatenate([np.full(len(ep["action"]), i, dtype=np.int64) for i, ep in enumerate(kept)])
    if pairs is not None:  # cut the tail of the last episode so the count is exactly the requested one
        cols = {k: v[:pairs] for k, v in cols.items()}
        done, episode = done[:pairs], episode[:pairs]
    arrays = dict(cols, done=done, episode=episode)
    stats = {
        "task": task,
        "expert": kind,
        "seed": seed,
        "attempts": attempts,
        "episodes": len(kept),
        "pairs": len(done),
        "expert_success": len(kept) / attempts,
        "mean_first_success": float(np.mean(first_success)),
        "mode": "full-episodes" if full_episodes else "end-at-success" if _end_on_success(task) else "time-limit",
    }
    return arrays, stats


def _end_on_success(task: str) -> bool:
    from edail_trl.envs import task_spec

    return task_spec(task).end_on_success


def export_minari(task: str, demos: str | Path | None = None, dataset_id: str | None = None,
                  root: str | Path | None = None) -> str:
    """Write the demonstrations of ``task`` (its shipped file, or ``demos``) as the local Minari dataset
    ``dataset_id`` (default ``edail_trl/<task>/expert-v0``) with the env's own observation and action spaces and
    a description of how to make the env; returns the ``minari:<dataset_id>`` that ``--demos`` takes."""
    spec = task_spec(task)
    arrays = read_demos(demos or task)
    env = make_gym_env(task)
    try:
        time_limit = env.get_wrapper_attr("_max_episode_steps")
    except AttributeError:
        time_limit = None
    dataset_id = dataset_id or f"edail_trl/{task}/expert-v0"
    expert = str(arrays["expert"]) if "expert" in arrays else "unknown"
    write_minari_dataset(
        dataset_id, arrays, observation_space=env.observation_space, action_space=env.action_space,
        time_limit=time_limit, algorithm_name=f"edail_trl expert: {expert}",
        description=(f"edail_trl demonstrations of task {task!r} ({spec.description}) from "
                     f"{Path(demo_source(demos or task)).name}; the env is edail_trl.envs.make_gym_env({task!r}) "
                     f"(a TorchRL env: make_env({task!r})). Rewards are not recorded (0)."), root=root)
    env.close()
    return f"{MINARI_PREFIX}{dataset_id}"


def main(argv: Sequence[str] | None = None) -> Path | str:
    parser = argparse.ArgumentParser(prog="python -m edail_trl.make_demos", description=__doc__.split("\n")[0])
    parser.add_argument("--task", choices=sorted(SCRIPTED), help="generate this task's demonstrations")
    minari = parser.add_argument_group("Minari export (instead of generating)")
    minari.add_argument("--export-minari", metavar="TASK", default=None,
                        help="write TASK's demonstrations as a local Minari dataset")
    minari.add_argument("--demos", default=None, help="the .npz to export (default: TASK's shipped file)")
    minari.add_argument("--dataset-id", default=None, help="default: edail_trl/<TASK>/expert-v0")
    minari.add_argument("--minari-root", default=None,
                        help="default: MINARI_DATASETS_PATH, else ~/.minari/datasets")
    parser.add_argument(
        "--expert", default=None, help="phased | closed-loop | bfs | planner | gait (default: the task's first)"
    )
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--pairs", type=int, default=None, help="exact pair count (default: the paper's)")
    size.add_argument("--episodes", type=int, default=None, help="number of whole successful episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="default: assets/demos/<task>.npz")
    parser.add_argument(
        "--full-episodes",
        action="store_true",
        help="record whole time-limit episodes (push continues after success), as DRAIL's raw recording",
    )
    args = parser.parse_args(argv)
    if args.export_minari is not None:
        try:
            name = export_minari(args.export_minari, args.demos, args.dataset_id, args.minari_root)
        except (InputError, ValueError) as err:  # a bad task name, demo file or dataset id: one line
            parser.exit(2, f"{parser.prog}: error: {err}\n")
        print(f"wrote the Minari dataset {name[len(MINARI_PREFIX):]}; train from it with --demos {name}")
        return name
    if args.task is None:
        parser.error("--task (or --export-minari TASK) is required")
    arrays, stats = generate(
        args.task,
        expert=args.expert,
        pairs=args.pairs,
        episodes=args.episodes,
        seed=args.seed,
        full_episodes=args.full_episodes,
    )
    out = args.out or DEMO_DIR / f"{args.task}.npz"
    meta = {k: v for k, v in stats.items() if k != "task"}
    save_demos(out, task=args.task, **arrays, **meta)
    print(
        f"wrote {out}: {stats['pairs']} pairs, {stats['episodes']} episodes; expert success "
        f"{stats['episodes']}/{stats['attempts']} = {stats['expert_success']:.3f}; "
        f"mean first success step {stats['mean_first_success']:.1f}"
    )
    return out


if __name__ == "__main__":
    run_command(main, prog="python -m edail_trl.make_demos")
