"""One generation of the cross-entropy method (CEM) with a diagonal Gaussian, as both gait searches use it.

The gait parameters of the hand and ant experts share a layout: ``3 * ACT_DIM`` offsets / amplitudes, then the
gait frequency (cycles per step), which stays in ``FREQUENCY_RANGE``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

FREQUENCY_RANGE = (0.02, 0.45)


@dataclass
class Generation:
    population: np.ndarray  # [P, n]; row 0 is the mean it was drawn around
    scores: np.ndarray  # [P, k]: column 0 the fitness, the rest whatever the score function reports
    order: np.ndarray  # indices of ``population``, best fitness first
    mean: np.ndarray  # the refit mean and std the next generation draws from
    std: np.ndarray


def cem_generation(mean: np.ndarray, std: np.ndarray, score: Callable[[np.ndarray], Sequence[float]],
                   rng: np.random.Generator, *, population: int, elites: int, frequency_index: int,
                   std_keep: float = 0.2, std_floor: float = 0.02) -> Generation:
    """Draw ``population`` parameter vectors from N(mean, diag(std²)) (the mean itself is row 0, the frequency
    entry clipped to :data:`FREQUENCY_RANGE`), score each, and refit to the ``elites`` best:
    ``mean = elite mean``, ``std = max((1 - std_keep) * elite std + std_keep * std, std_floor)``.

    >>> rng = np.random.default_rng(0)
    >>> g = cem_generation(np.zeros(2), np.ones(2), lambda th: (-abs(th[0] - 1.0),), rng, population=8, elites=2,
    ...                    frequency_index=1)
    >>> bool(g.scores[g.order[0], 0] >= g.scores[:, 0].max()), bool(np.all(g.std >= 0.02)), g.population.shape
    (True, True, (8, 2))
    """
    pop = mean + std * rng.standard_normal((population, mean.size))
    pop[0] = mean
    pop[:, frequency_index] = np.clip(pop[:, frequency_index], *FREQUENCY_RANGE)
    scores = np.array([score(theta) for theta in pop], dtype=np.float64)
    order = np.argsort(-scores[:, 0])
    elite = pop[order[:elites]]
    new_std = np.maximum((1.0 - std_keep) * elite.std(axis=0) + std_keep * std, std_floor)
    return Generation(pop, scores, order, elite.mean(axis=0), new_std)
