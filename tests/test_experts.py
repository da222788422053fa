"""Scripted experts: success over seeded episodes, the phased port's signature, the TorchRL wrapper."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from edail_trl.envs import make_env, make_gym_env
from edail_trl.experts import MazeExpert, as_policy, make_expert, run_episode

torch.set_num_threads(1)
EPISODES = 50


def _evaluate(task: str, kind: str | None, episodes: int = EPISODES, **options):
    env = make_gym_env(task, **options)
    expert = make_expert(task, kind)
    eps = [run_episode(env, expert, seed=1000 + s) for s in range(episodes)]
    env.close()
    return eps


@pytest.mark.parametrize(
    ("task", "kind", "threshold"),
    [
        ("fetchpush", "phased", 0.96),
        ("fetchpush", "closed-loop", 0.98),
        ("fetchpush-v4", "closed-loop", 0.98),
        ("maze2d", "bfs", 0.98),
    ],
)
def test_expert_success(task, kind, threshold):
    # fetchpush-v4 never terminates; end_on_success=True only shortens the test episodes.
    options = {"end_on_success": True} if task == "fetchpush-v4" else {}
    eps = _evaluate(task, kind, **options)
    rate = np.mean([ep["success"] for ep in eps])
    assert rate >= threshold, f"{task}/{kind}: success {rate:.2f} < {threshold}"


def test_phased_port_signature():
    """The DRAIL generator's traits: unclipped 6·offset actions and a late first success."""
    eps = _evaluate("fetchpush", "phased", episodes=5)
    actions = np.concatenate([ep["action"] for ep in eps])
    assert np.abs(actions).max() > 1.0  # stored unclipped, as goal_prox's saver did
    first = np.array([ep["first_success"] for ep in eps])
    assert 45 <= first.mean() <= 60


def test_maze_geometry_matches_env():
    env = make_gym_env("maze2d")
    maze = env.unwrapped.maze
    expert = MazeExpert()
    for rc in [(1, 1), (3, 4), (6, 6)]:
        np.testing.assert_allclose(expert.centre(rc), maze.cell_rowcol_to_xy(np.array(rc)))
        assert expert.cell(expert.centre(rc)) == tuple(maze.cell_xy_to_rowcol(expert.centre(rc)))


def test_policy_wrapper_batched_resets():
    env = make_env("fetchpush", num_envs=2, seed=0)
    try:
        td = env.rollout(130, as_policy(make_expert("fetchpush")), break_when_any_done=False)
    finally:
        env.close()
    # two episodes per env: the expert's phase state must reset at step_count == 0
    per_env = td["next", "success"].squeeze(-1).sum(-1)
    assert (per_env >= 2).all(), per_env
