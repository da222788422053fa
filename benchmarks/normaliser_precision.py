"""How far a count-based normaliser's variance drifts in float32 and in float64 over a FetchPush-length run.

    python benchmarks/normaliser_precision.py [--steps 600000] [--cost-steps 5000] [--out benchmarks/results/normaliser_precision.json]

The feature is FetchPush's goal x: 1.3632 + U(-0.05, 0.05) m, drawn per episode and constant for its 60 steps,
8 envs a step (``--steps`` env steps = 8 x steps frames). Two ``StableVecNorm(decay=1, reduce_batch_dims=True)``
update their statistics with them, one with ``stats_dtype=torch.float32`` (``VecNormV2`` bit for bit) and one
with float64: ``E[x] += n/count (mean(x) - E[x])``, the same for E[x²]. Every 100k steps it prints the variance
``E[x²] - E[x]²`` of each against the float64 variance of the values seen so far (the true variance is
0.1² / 12 = 8.33e-4).

It then times one env step of the transform (update + normalise of a FetchPush batch, 8 x 16 observations) in
each dtype: ``--cost-steps`` steps, three alternating repeats, the fastest repeat per dtype.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from edail_trl.normalization import StableVecNorm


def simulate(steps: int, num_envs: int = 8, episode_length: int = 60, seed: int = 0) -> list[dict[str, float]]:
    """The variance each dtype's running statistics give, every 100k steps (and at the end)."""
    gen = torch.Generator().manual_seed(seed)
    goals = 1.3632 + 0.05 * (2 * torch.rand(steps // episode_length + 1, num_envs, 1, generator=gen,
                                            dtype=torch.float64) - 1)
    norms = {}
    for dtype in (torch.float32, torch.float64):
        norms[dtype] = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True, stats_dtype=dtype)
        norms[dtype]._maybe_stateful_init(TensorDict(observation=torch.zeros(num_envs, 1), batch_size=[num_envs]))
    total, total_sq, count, rows = 0.0, 0.0, 0, []
    for step in range(steps):
        x = goals[step // episode_length].float()  # what the env returns: float32
        batch = TensorDict(observation=x, batch_size=[num_envs])
        for norm in norms.values():
            norm._stateful_update(batch)
        count += num_envs
        seen = x.double()
        total += seen.sum().item()
        total_sq += seen.pow(2).sum().item()
        if (step + 1) % 100_000 == 0 or step + 1 == steps:
            mean = total / count
            rows.append({"frames": count, "seen_var": total_sq / count - mean ** 2,
                         **{f"var_{str(d).removeprefix('torch.')}": n.scale["observation"].double().pow(2).item()
                            for d, n in norms.items()}})
            print(json.dumps({k: (f"{v:.3e}" if k != "frames" else v) for k, v in rows[-1].items()}), flush=True)
    return rows


def step_cost_us(steps: int, num_envs: int = 8, obs_dim: int = 16) -> dict[str, float]:
    """Microseconds per ``StableVecNorm._step`` (the env-step path: update, then normalise) for each dtype."""
    best: dict[str, float] = {}
    obs = TensorDict(observation=torch.randn(num_envs, obs_dim), batch_size=[num_envs])
    for _ in range(3):
        for dtype in (torch.float32, torch.float64):
            norm = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True, stats_dtype=dtype)
            norm._step(TensorDict(batch_size=[num_envs]), obs.clone())  # creates the statistics
            start = time.perf_counter()
            for _ in range(steps):
                norm._step(TensorDict(batch_size=[num_envs]), obs.clone())
            key = f"step_us_{str(dtype).removeprefix('torch.')}"
            best[key] = min(best.get(key, float("inf")), (time.perf_counter() - start) / steps * 1e6)
    print(json.dumps({k: round(v, 1) for k, v in best.items()}), flush=True)
    return best


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=600_000)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--cost-steps", type=int, default=5000)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    result = {"drift": simulate(args.steps), "cost": step_cost_us(args.cost_steps)}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
