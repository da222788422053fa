"""The statistical learning guard (slow): EDAIL on Maze2D from 1 % of the demonstrations must clear a success bar
set relative to the expert and to BC trained on the same demonstrations, and the negative control (the same
run with a frozen discriminator) must not.

Maze2D pays nothing for surviving: the episode ends at the goal and a policy that wanders gets 0 % success, so
a run clears the bar only by imitating. Each run is scored by the mean success of its last
``LAST_EVALUATIONS`` evaluations (50 episodes each), which averages out most of one evaluation's noise. The
calibration and the margins are in ``docs/experiments/learning-guard-maze2d.md``.
"""
from __future__ import annotations

import statistics
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import pytest

SEEDS = (0, 1, 2)
FRAMES = 1_000_000
EVALUATION = {"eval_interval": 100_000, "eval_episodes": 50}
LAST_EVALUATIONS = 3
VARIANTS = {  # name -> overrides of the Maze2D recipe's defaults
    "edail": {},
    "frozen_d": {"disc_lr": 0.0},  # negative control: D keeps its random init, the reward carries no imitation
    "bc": {"method": "bc"},  # the same demonstrations, supervised only
}
BAR_OF_EXPERT = 0.25  # the bar is at least this share of the expert's success rate ...
BAR_OF_BC = 0.75  # ... and at least this share of BC's mean score on the same data


def late_success(rows: list[dict]) -> float:
    """Mean ``eval/success_rate`` of the last ``LAST_EVALUATIONS`` evaluation rows of a run.

    >>> late_success([{"eval/success_rate": s} for s in (0.0, 0.25, 0.5, 0.75)] + [{"frames": 5}])
    0.5
    """
    evaluations = [row["eval/success_rate"] for row in rows if "eval/success_rate" in row]
    if len(evaluations) < LAST_EVALUATIONS:
        raise ValueError(f"{len(evaluations)} evaluations logged, the score needs {LAST_EVALUATIONS}")
    return statistics.fmean(evaluations[-LAST_EVALUATIONS:])


def success_bar(expert_success: float, bc_scores: list[float]) -> float:
    """The guard's bar: ``max(BAR_OF_EXPERT * expert, BAR_OF_BC * mean(BC))``.

    >>> success_bar(1.0, [0.4, 0.5, 0.6])
    0.375
    """
    return max(BAR_OF_EXPERT * expert_success, BAR_OF_BC * statistics.fmean(bc_scores))


def train_and_score(job: tuple[str, int, str]) -> float:
    """Train one (variant, seed) run of the Maze2D recipe under ``output_dir`` and return its late success."""
    import edail_maze2d
    from edail_common import train
    from run_logs import read_rows

    variant, seed, output_dir = job
    cfg = edail_maze2d.CONFIG.replace(seed=seed, total_frames=FRAMES, output_dir=output_dir, logger="none",
                                      progress=False, threads=1, run_name=f"{variant}_s{seed}",
                                      **EVALUATION, **VARIANTS[variant])
    train(cfg)
    return late_success(read_rows(Path(output_dir) / cfg.name))


def test_late_success_needs_enough_evaluations() -> None:
    with pytest.raises(ValueError, match="2 evaluations logged, the score needs 3"):
        late_success([{"eval/success_rate": 1.0}, {"eval/success_rate": 0.5}])


def test_success_bar_takes_the_stricter_reference() -> None:
    assert success_bar(1.0, [0.1, 0.2, 0.3]) == 0.25  # the expert's share binds: 0.25 > 0.75 * 0.2
    assert success_bar(0.8, [0.4, 0.5, 0.6]) == pytest.approx(0.375)  # BC's share binds: 0.375 > 0.2


def test_committed_logs_give_the_documented_scores() -> None:
    """The learning guard's table in docs/experiments (and SMILING's row beside it) follows from the committed
    logs by ``late_success``: each run's score, then mean ± sample std over the seeds."""
    from run_logs import read_rows

    documented = {"edail": (42.7, 3.5), "frozen_d": (4.2, 1.0), "bc": (42.9, 3.7), "smiling": (54.0, 15.3)}
    root = Path(__file__).resolve().parents[1] / "docs/results/learning_guard"
    for variant, (mean, std) in documented.items():
        scores = [100 * late_success(read_rows(root / f"maze2d_{variant}_s{seed}")) for seed in SEEDS]
        assert (round(statistics.fmean(scores), 1), round(statistics.stdev(scores), 1)) == (mean, std), variant


@pytest.mark.slow
@pytest.mark.timeout(5400)
def test_maze2d_edail_clears_the_bar_and_a_frozen_discriminator_does_not(tmp_path: Path) -> None:
    from edail_trl.data import read_demos

    jobs = [(variant, seed, str(tmp_path)) for variant in VARIANTS for seed in SEEDS]
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as pool:  # one run per core
        scores = dict(zip(((variant, seed) for variant, seed, _ in jobs), pool.map(train_and_score, jobs)))
    by_variant = {v: [scores[(v, s)] for s in SEEDS] for v in VARIANTS}
    expert = float(read_demos("maze2d")["expert_success"])
    bar = success_bar(expert, by_variant["bc"])
    report = f"bar {bar:.3f} (expert {expert:.3f}); per seed {by_variant}"
    print(report)
    assert statistics.fmean(by_variant["edail"]) >= bar, report
    assert max(by_variant["frozen_d"]) < bar, report  # every control seed fails the bar EDAIL's mean clears
