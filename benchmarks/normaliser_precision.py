"""How far a count-based normaliser's variance drifts in float32 and in float64 over a FetchPush-length run.

    python benchmarks/normaliser_precision.py [--steps 600000] [--out benchmarks/results/normaliser_precision.json]

The feature is FetchPush's goal x: 1.3632 + U(-0.05, 0.05) m, drawn per episode and constant for its 60 steps,
8 envs a step (``--steps`` env steps = 8 x steps frames). The statistics are updated as ``VecNormV2`` does with
``decay=1`` and ``reduce_batch_dims=True``: ``E[x] += n/count (mean(x) - E[x])``, the same for E[x²], in the
dtype of the statistics. Every 100k steps it prints the variance ``E[x²] - E[x]²`` of each dtype against the
float64 variance of the values seen so far (the true variance is 0.1² / 12 = 8.33e-4).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def simulate(steps: int, num_envs: int = 8, episode_length: int = 60, seed: int = 0) -> list[dict[str, float]]:
    """The variance each dtype's running statistics give, every 100k steps (and at the end)."""
    gen = torch.Generator().manual_seed(seed)
    goals = 1.3632 + 0.05 * (2 * torch.rand(steps // episode_length + 1, num_envs, generator=gen,
                                            dtype=torch.float64) - 1)
    stats = {dtype: [torch.zeros((), dtype=dtype), torch.zeros((), dtype=dtype)]
             for dtype in (torch.float32, torch.float64)}
    total, total_sq, count, rows = 0.0, 0.0, 0, []
    for step in range(steps):
        x = goals[step // episode_length]
        count += num_envs
        weight = num_envs / count
        for dtype, (loc, mean_sq) in stats.items():
            xd = x.to(dtype)
            loc.lerp_(xd.mean(), weight)
            mean_sq.lerp_(xd.pow(2).mean(), weight)
        total += x.sum().item()
        total_sq += x.pow(2).sum().item()
        if (step + 1) % 100_000 == 0 or step + 1 == steps:
            mean = total / count
            rows.append({"frames": count, "seen_var": total_sq / count - mean ** 2,
                         **{f"var_{str(d).removeprefix('torch.')}": (ms.double() - loc.double() ** 2).item()
                            for d, (loc, ms) in stats.items()}})
            print(json.dumps({k: (f"{v:.3e}" if k != "frames" else v) for k, v in rows[-1].items()}), flush=True)
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=600_000)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = simulate(args.steps)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main()
