"""Time of SMILING's reward (``ScoreMatchingScorer``) on one iteration's states, for several ``pass_rows``.

    python benchmarks/score_matching.py --json benchmarks/results/score_matching.json

The reward of a state is the mean of two score models' denoising errors over a 500-timestep grid, so one
4,096-frame Maze2D iteration evaluates 2 x 2,048,000 (state, timestep) rows of a 256-wide MLP. On a CPU this is
bound by memory traffic: a pass's activations that fit in the cache run several times faster per row than ones
that do not. Each setting is timed ``--repeats`` times, interleaved with the others so that a change in the
machine's load hits all alike; reported: the minimum and median seconds per call, one thread.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

from edail_trl.errors import run_command
from edail_trl.score_matching import ScoreMatchingScorer


def time_reward(scorer: ScoreMatchingScorer, states: torch.Tensor) -> float:
    start = time.perf_counter()
    with torch.no_grad():
        scorer(states)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--states", type=int, default=4096, help="states per call (Maze2D: one 4,096-frame batch)")
    p.add_argument("--dim", type=int, default=6, help="state size (Maze2D: 6)")
    p.add_argument("--grid", type=int, default=500, help="timesteps of the reward's grid (the authors': 500)")
    p.add_argument("--pass-rows", type=int, nargs="+", default=[102_400, 32_768, 8192, 2048])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    states = torch.randn(args.states, args.dim)
    scorers = {rows: ScoreMatchingScorer(args.dim, grid=args.grid, pass_rows=rows) for rows in args.pass_rows}
    for scorer in scorers.values():  # warm-up: first-call allocations
        time_reward(scorer, states[:64])
    seconds: dict[int, list[float]] = {rows: [] for rows in scorers}
    for _ in range(args.repeats):
        for rows, scorer in scorers.items():
            seconds[rows].append(time_reward(scorer, states))
            print(f"pass_rows {rows:7d}: {seconds[rows][-1]:.2f} s", flush=True)
    out = {"states": args.states, "dim": args.dim, "grid": args.grid, "repeats": args.repeats,
           "loadavg": list(os.getloadavg()), "cpus": os.cpu_count(), "torch": torch.__version__,
           "seconds": {str(rows): {"min": min(v), "median": statistics.median(v), "all": v}
                       for rows, v in seconds.items()}}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    run_command(main)
