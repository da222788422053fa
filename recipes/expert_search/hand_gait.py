"""Search for the HandRotate experts' finger gaits (CEM), pack them into the shipped asset, evaluate them.

The experts themselves (and the shipped gaits they load) live in ``edail_trl.experts.hand_gait``; this script
holds what only building them needs: the CEM optimiser, the scoring of candidate gaits and the command line
(see that module's docstring and docs/experts.md for the commands that made the shipped asset).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Sequence

import numpy as np
from cem import cem_generation

from edail_trl.errors import run_command
from edail_trl.experts.hand_gait import (ACT_DIM, GAIT_PATH, MAX_STEPS, N_BASE, N_PARAMS, TARGET_HI, TARGET_LO, THRESHOLD,
                                        block_angle, evaluate_gait, gait_actions, gait_params, load_bases, load_gait)


# -- optimisation -------------------------------------------------------------------------------------------
def _block_quats(env, theta: np.ndarray, seed: int) -> tuple[np.ndarray, float]:
    """(block quaternions ``[T, 4]`` after each step, initial block z-angle) of a gait roll-out."""
    obs, _ = env.reset(seed=int(seed))
    a0 = block_angle(obs)
    quats = []
    for a in gait_actions(theta, MAX_STEPS, a0):
        obs, _, terminated, truncated, _ = env.step(a.astype(np.float32))
        quats.append(obs[57:61].astype(np.float64))
        if terminated or truncated:
            break
    return np.asarray(quats), a0


def _grid_errors(quats: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Smallest rotation error (rad) over the roll-out for each target z-angle (the env's formula)."""
    half = targets / 2.0
    w = quats[:, :1] * np.cos(half)[None] + quats[:, 3:4] * np.sin(half)[None]  # w of q_a * conj(q_target)
    return (2.0 * np.arccos(np.clip(w, -1.0, 1.0))).min(axis=0)


#: relative targets of the "relative" objective: the turns (rad) the real task needs, from about
#: 5pi/12 - pi/12 - 0.1 to pi/4 + pi/12 + 0.1 and a margin.
RELATIVE_TURNS = (0.45, 1.55)


def score_gait(
    env, theta: np.ndarray, seeds: Sequence[int], n_targets: int = 32, relative: bool = False
) -> tuple[float, float]:
    """(fitness, success fraction) of a gait over reset ``seeds`` and a grid of ``n_targets`` target angles.

    The grid is the task's target range ``[pi/4, 5pi/12]`` (absolute), or with ``relative`` the block's
    initial angle plus :data:`RELATIVE_TURNS` (used with ``easy=False`` resets, whose initial angle is
    uniform over the circle, so that the gait must turn the block from any orientation).
    fitness = success fraction - 0.2 * mean over the grid of the smallest rotation error reached.
    """
    grid = np.linspace(*(RELATIVE_TURNS if relative else (TARGET_LO, TARGET_HI)), n_targets)
    succ, err = [], []
    for seed in seeds:
        quats, a0 = _block_quats(env, theta, seed)
        e = _grid_errors(quats, grid + a0 if relative else grid)
        succ.append(np.mean(e < THRESHOLD))
        err.append(np.mean(e))
    s = float(np.mean(succ))
    return s - 0.2 * float(np.mean(err)), s


def optimise(
    *,
    seed: int = 0,
    iterations: int = 40,
    population: int = 32,
    elites: int = 6,
    seeds_per_iter: int = 2,
    init: np.ndarray | None = None,
    init_std: float = 0.3,
    conditioned: bool = False,
    slope_std: float = 0.3,
    std_keep: float = 0.2,
    std_floor: float = 0.02,
    relative: bool = False,
    a0_max: float | None = None,
    log=print,
) -> tuple[np.ndarray, list[dict]]:
    """CEM over the gait parameters; deterministic given ``seed``. Returns (theta, history).

    Each iteration draws ``population`` gaits from a diagonal Gaussian (the mean itself is always one of
    them), scores them (:func:`score_gait`) on the same ``seeds_per_iter`` fresh reset seeds, and refits the
    mean / std to the ``elites`` best (:func:`cem.cem_generation`).
    The result is the mean that scored best on its own iteration's seeds.

    Args:
        init: starting mean (61 or 122 values); default: all zeros with frequency 0.1 cycles per step.
        init_std: initial std of the base parameters (frequency: 0.03 from scratch, 0.01 from ``init``).
        conditioned: optimise the 122 parameters ``[base, slope]`` (the gait depends on the block's initial
            angle); a 61-value ``init`` gets zero slopes, whose std starts at ``slope_std``.
        a0_max: only score on reset seeds whose block starts below this z-angle (rad), e.g. to make a gait
            for the initial angles another gait fails on.
        relative: score on ``easy=False`` resets against turns relative to the initial angle (see
            :func:`score_gait`) instead of the task's absolute targets.
    """
    from edail_trl.envs.hand_rotate import make_gym_env

    env = make_gym_env(end_on_success=False, easy=not relative)
    rng = np.random.default_rng(seed)
    n = N_PARAMS if conditioned else N_BASE
    mean = np.zeros(n)
    if init is None:
        mean[3 * ACT_DIM] = 0.1
    else:
        init = np.asarray(init, dtype=np.float64)
        mean[: min(n, init.size)] = init[:n]
    std = np.full(n, init_std)
    std[3 * ACT_DIM] = 0.03 if init is None else 0.01
    if conditioned:
        std[N_BASE:] = slope_std
        std[-1] = 0.01
    history: list[dict] = []
    best, best_fit = mean.copy(), -np.inf
    t0 = time.time()
    for it in range(iterations):
        seeds = list(rng.integers(2**31 - 1, size=seeds_per_iter))
        while a0_max is not None:
            seeds = [sd for sd in seeds if block_angle(env.reset(seed=int(sd))[0]) < a0_max]
            if len(seeds) == seeds_per_iter:
                break
            seeds += list(rng.integers(2**31 - 1, size=seeds_per_iter - len(seeds)))
        gen = cem_generation(mean, std, lambda th: score_gait(env, th, seeds, relative=relative), rng,
                             population=population, elites=elites, frequency_index=3 * ACT_DIM, std_keep=std_keep,
                             std_floor=std_floor)
        scores, order = gen.scores, gen.order
        if scores[0, 0] >= best_fit:
            best, best_fit = mean.copy(), scores[0, 0]
        mean, std = gen.mean, gen.std
        row = {
            "iter": it,
            "mean_fit": round(float(scores[0, 0]), 4),
            "mean_succ": round(float(scores[0, 1]), 4),
            "top_succ": round(float(scores[order[0], 1]), 4),
            "elite_succ": round(float(scores[order[:elites], 1].mean()), 4),
            "std": round(float(std[:N_BASE - 1].mean()), 4),
            "f": round(float(mean[3 * ACT_DIM]), 4),
            "sec": round(time.time() - t0, 1),
        }
        history.append(row)
        log(row)
    env.close()
    return best, history


def _main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="recipes/expert_search/hand_gait.py", description=__doc__.split("\n")[0])
    parser.add_argument("--optimise", action="store_true", help="run CEM and write --out")
    parser.add_argument("--evaluate", type=int, default=0, help="evaluate --params on N real episodes")
    parser.add_argument("--pack", type=Path, nargs="+", default=None, metavar="GAIT",
                        help="write the shipped asset: theta = the first gait, bases = all of them in order")
    parser.add_argument("--planner", action="store_true", help="evaluate the planning expert on the gait")
    parser.add_argument("--params", type=Path, default=None, help="gait .npz (default: the shipped one)")
    parser.add_argument("--init", type=Path, default=None, help="start CEM from this gait .npz")
    parser.add_argument("--init-std", type=float, default=0.3)
    parser.add_argument("--conditioned", action="store_true", help="also optimise slopes on the initial angle")
    parser.add_argument("--slope-std", type=float, default=0.3)
    parser.add_argument("--std-keep", type=float, default=0.2)
    parser.add_argument("--std-floor", type=float, default=0.02)
    parser.add_argument("--relative", action="store_true", help="score turns from any initial angle")
    parser.add_argument("--a0-max", type=float, default=None, help="score only on initial angles below this")
    parser.add_argument("--out", type=Path, default=Path("outputs/hand_expert/gait.npz"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--population", type=int, default=32)
    parser.add_argument("--elites", type=int, default=6)
    parser.add_argument("--seeds-per-iter", type=int, default=2)
    parser.add_argument("--eval-seed", type=int, default=10_000)
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.optimise:
        init = load_gait(args.init) if args.init is not None else None
        theta, hist = optimise(
            seed=args.seed,
            iterations=args.iterations,
            population=args.population,
            elites=args.elites,
            seeds_per_iter=args.seeds_per_iter,
            init=init,
            init_std=args.init_std,
            conditioned=args.conditioned,
            slope_std=args.slope_std,
            std_keep=args.std_keep,
            std_floor=args.std_floor,
            relative=args.relative,
            a0_max=args.a0_max,
            log=lambda r: print(r, flush=True),
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.out, theta=theta, seed=args.seed, iterations=args.iterations)
        print(f"wrote {args.out}", flush=True)
        args.params = args.out
    if args.pack:
        gaits = [gait_params(load_gait(p)) for p in args.pack]
        GAIT_PATH.parent.mkdir(parents=True, exist_ok=True)
        np.savez(GAIT_PATH, theta=gaits[0], bases=np.stack(gaits), sources=" ".join(p.name for p in args.pack))
        print(f"wrote {GAIT_PATH}", flush=True)
    if args.evaluate:
        t0 = time.time()
        if args.planner:
            theta = None if args.params is None else load_bases(args.params)
        else:
            theta = None if args.params is None else load_gait(args.params)
        stats = evaluate_gait(theta, episodes=args.evaluate, seed=args.eval_seed, planner=args.planner)
        print({**stats, "sec": round(time.time() - t0, 1)}, flush=True)

if __name__ == "__main__":
    run_command(_main)
