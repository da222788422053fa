"""The gait searches' shared CEM generation (recipes/expert_search/cem.py) against hand-computed values."""
from __future__ import annotations

import doctest
from pathlib import Path

import numpy as np

sys_path = str(Path(__file__).resolve().parents[1] / "recipes" / "expert_search")


def _cem(monkeypatch):
    monkeypatch.syspath_prepend(sys_path)  # as Python does for a script in that folder
    import cem
    return cem


def test_cem_generation_by_hand(monkeypatch) -> None:
    cem = _cem(monkeypatch)
    mean, std = np.array([1.0, 0.1]), np.array([0.5, 0.2])
    noise = np.random.default_rng(3).standard_normal((3, 2))
    g = cem.cem_generation(mean, std, lambda th: (-th[0] ** 2, 7.0), np.random.default_rng(3), population=3,
                           elites=2, frequency_index=1, std_keep=0.25, std_floor=0.02)
    pop = mean + std * noise
    pop[0] = mean
    pop[:, 1] = np.clip(pop[:, 1], 0.02, 0.45)
    np.testing.assert_array_equal(g.population, pop)
    fitness = -pop[:, 0] ** 2
    order = np.argsort(-fitness)
    np.testing.assert_array_equal(g.order, order)
    np.testing.assert_array_equal(g.scores[:, 1], [7.0, 7.0, 7.0])
    elite = pop[order[:2]]
    np.testing.assert_allclose(g.mean, elite.mean(axis=0))
    np.testing.assert_allclose(g.std, np.maximum(0.75 * elite.std(axis=0) + 0.25 * std, 0.02))


def test_cem_std_floor_and_frequency_clip(monkeypatch) -> None:
    cem = _cem(monkeypatch)
    g = cem.cem_generation(np.array([0.0, 0.9]), np.array([0.0, 0.0]), lambda th: (0.0,), np.random.default_rng(0),
                           population=4, elites=2, frequency_index=1)
    assert np.all(g.population[:, 1] == 0.45)  # clipped to FREQUENCY_RANGE
    np.testing.assert_array_equal(g.std, [0.02, 0.02])  # zero spread: the floor


def test_cem_doctest(monkeypatch) -> None:
    cem = _cem(monkeypatch)
    assert doctest.testmod(cem).failed == 0
