"""Search for the AntReach experts' gaits (CEM), pack them into the shipped asset, evaluate them.

The experts themselves (and the shipped gaits they load) live in ``edail_trl.experts.ant_gait``; this script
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
from edail_trl.experts.ant_gait import (ACT_DIM, GAIT_PATH, GOAL_DISTANCE, MAX_STEPS, N_PARAMS, AntSim, evaluate_gait,
                                       gait_actions, load_bases)


# -- optimisation -------------------------------------------------------------------------------------------
def score_gait(sim: AntSim, theta: np.ndarray, goal: np.ndarray) -> tuple[float, float, float]:
    """(fitness, closest distance to ``goal``, heading of the closest point) of the gait's nominal roll-out
    from the initial pose. fitness = -closest distance, minus 10 if the torso does not stay upright."""
    sim.load_init()
    xy, upright = sim.rollout(gait_actions(theta, MAX_STEPS))
    dist = np.hypot(*(xy - goal).T)
    k = int(np.argmin(dist))
    return -float(dist[k]) - (0.0 if upright else 10.0), float(dist[k]), float(np.arctan2(xy[k, 1], xy[k, 0]))


def optimise(
    heading_deg: float,
    *,
    seed: int = 0,
    iterations: int = 40,
    population: int = 32,
    elites: int = 6,
    init: np.ndarray | None = None,
    init_std: float = 0.3,
    std_keep: float = 0.2,
    std_floor: float = 0.02,
    log=print,
) -> tuple[np.ndarray, float, list[dict]]:
    """CEM for a gait that walks to ``5 (cos phi, sin phi)``, ``phi = heading_deg``; deterministic given ``seed``.

    Returns (theta, measured heading in rad, history). Each iteration draws ``population`` gaits from a
    diagonal Gaussian (the mean itself is always one of them), scores them (:func:`score_gait`) and refits the
    mean / std to the ``elites`` best (:func:`cem.cem_generation`). The result is the best gait scored.

    Args:
        init: starting mean (25 values); default: offsets 0, cosine amplitudes 0.5, sine 0, f = 0.1 per step.
        init_std: initial std of the offsets / amplitudes (frequency: 0.02; 0.005 from ``init``).
    """
    sim = AntSim()
    rng = np.random.default_rng(seed)
    phi = np.radians(heading_deg)
    goal = GOAL_DISTANCE * np.array([np.cos(phi), np.sin(phi)])
    if init is None:
        mean = np.concatenate([np.zeros(ACT_DIM), np.full(ACT_DIM, 0.5), np.zeros(ACT_DIM), [0.1]])
    else:
        mean = np.asarray(init, dtype=np.float64).copy()
    std = np.full(N_PARAMS, init_std)
    std[3 * ACT_DIM] = 0.02 if init is None else 0.005
    history: list[dict] = []
    best, best_fit, best_head = mean.copy(), -np.inf, phi
    t0 = time.time()
    for it in range(iterations):
        gen = cem_generation(mean, std, lambda th: score_gait(sim, th, goal), rng, population=population,
                             elites=elites, frequency_index=3 * ACT_DIM, std_keep=std_keep, std_floor=std_floor)
        pop, scores, order, mean, std = gen.population, gen.scores, gen.order, gen.mean, gen.std
        if scores[order[0], 0] > best_fit:
            best, best_fit, best_head = pop[order[0]].copy(), float(scores[order[0], 0]), float(scores[order[0], 2])
        row = {
            "iter": it,
            "mean_dist": round(float(scores[0, 1]), 3),
            "top_dist": round(float(scores[order[0], 1]), 3),
            "elite_fit": round(float(scores[order[:elites], 0].mean()), 3),
            "best_fit": round(best_fit, 3),
            "std": round(float(std[: 3 * ACT_DIM].mean()), 4),
            "f": round(float(mean[3 * ACT_DIM]), 4),
            "sec": round(time.time() - t0, 1),
        }
        history.append(row)
        log(row)
    return best, best_head, history


def _main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="recipes/expert_search/ant_gait.py", description=__doc__.split("\n")[0])
    parser.add_argument("--optimise", action="store_true", help="run CEM for --heading and write --out")
    parser.add_argument("--heading", type=float, default=0.0, help="target heading (deg) for --optimise")
    parser.add_argument("--evaluate", type=int, default=0, help="evaluate on N real episodes")
    parser.add_argument("--pack", type=Path, nargs="+", default=None, metavar="GAIT",
                        help="write the shipped asset from these gait files (bases + headings)")
    parser.add_argument("--planner", action="store_true", help="evaluate the planning expert")
    parser.add_argument("--params", type=Path, default=None, help="gait .npz to evaluate (default: the shipped)")
    parser.add_argument("--init", type=Path, default=None, help="start CEM from this gait .npz")
    parser.add_argument("--init-std", type=float, default=0.3)
    parser.add_argument("--out", type=Path, default=Path("outputs/ant_expert/gait.npz"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--population", type=int, default=32)
    parser.add_argument("--elites", type=int, default=6)
    parser.add_argument("--eval-seed", type=int, default=10_000)
    parser.add_argument("--init-noise", type=float, default=0.0, help="env init_noise for --evaluate")
    parser.add_argument("--neighbours", type=int, default=3, help="planner: library gaits per plan")
    parser.add_argument("--count", type=int, default=6, help="planner: variants per gait")
    parser.add_argument("--margin", type=float, default=0.35, help="planner: predicted success distance (m)")
    parser.add_argument("--replan-every", type=int, default=10, help="planner: steps between plans")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.optimise:
        init = load_bases(args.init)[0][0] if args.init is not None else None
        theta, head, _ = optimise(
            args.heading, seed=args.seed, iterations=args.iterations, population=args.population,
            elites=args.elites, init=init, init_std=args.init_std, log=lambda r: print(r, flush=True),
        )  # fmt: skip
        args.out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.out, theta=theta, heading=head, target_deg=args.heading, seed=args.seed,
                 iterations=args.iterations)  # fmt: skip
        print(f"wrote {args.out}: heading {np.degrees(head):.2f} deg", flush=True)
        args.params = args.out
    if args.pack:
        pairs = [load_bases(p) for p in args.pack]
        bases = np.concatenate([b for b, _ in pairs])
        headings = np.concatenate([h for _, h in pairs])
        GAIT_PATH.parent.mkdir(parents=True, exist_ok=True)
        np.savez(GAIT_PATH, bases=bases, headings=headings, sources=" ".join(p.name for p in args.pack))
        print(f"wrote {GAIT_PATH}: headings {np.round(np.degrees(headings), 2).tolist()} deg", flush=True)
    if args.evaluate:
        t0 = time.time()
        bases, headings = (None, None) if args.params is None else load_bases(args.params)
        planner = {"neighbours": args.neighbours, "count": args.count, "margin": args.margin,
                   "replan_every": args.replan_every} if args.planner else {}  # fmt: skip
        stats = evaluate_gait(bases, headings, episodes=args.evaluate, seed=args.eval_seed, planner=args.planner,
                              init_noise=args.init_noise, **planner)  # fmt: skip
        print({**stats, "sec": round(time.time() - t0, 1)}, flush=True)


if __name__ == "__main__":
    run_command(_main)
