"""HandRotate experts (CEM finger gaits, chosen by simulation): registration, success, the shipped demos."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from edail_trl.data import DEMO_DIR, load_demos, read_demos
from edail_trl.envs import make_env, make_gym_env
from edail_trl.experts import HandGaitExpert, HandPlannerExpert, make_expert, run_episode
from edail_trl.experts.hand_gait import GAIT_PATH, N_BASE, gait_actions, load_bases, load_gait

torch.set_num_threads(1)


def test_registered_and_deterministic():
    assert isinstance(make_expert("handrotate"), HandPlannerExpert)  # the default (the demos' expert)
    expert = make_expert("handrotate", "gait")
    assert isinstance(expert, HandGaitExpert)
    assert GAIT_PATH.is_file() and load_gait().shape == (N_BASE,) and load_bases().shape[1:] == (N_BASE,)
    a = expert.act(np.zeros((2, 68)), first=np.array([True, True]))
    b = expert.act(np.zeros((2, 68)), first=np.array([False, True]))  # env 1 restarts, env 0 goes on
    np.testing.assert_array_equal(a[0], gait_actions(expert.theta)[0])
    np.testing.assert_array_equal(b[0], gait_actions(expert.theta)[1])
    np.testing.assert_array_equal(b[1], a[1])
    assert a.shape == (2, 20) and np.abs(a).max() <= 1.0


def test_planner_success():
    """Measured 0.965 over 200 episodes (docs/experts.md); 20 episodes here."""
    env = make_gym_env("handrotate")
    expert = make_expert("handrotate")
    eps = [run_episode(env, expert, seed=5000 + s) for s in range(20)]
    env.close()
    rate = np.mean([ep["success"] for ep in eps])
    assert rate >= 0.85, f"handrotate planner: success {rate:.2f} < 0.85 over 20 episodes"
    for ep in eps:  # the episode ends at the first success
        if ep["success"]:
            assert ep["terminated"][-1] and ep["first_success"] == len(ep["action"])


@pytest.mark.skipif(not (DEMO_DIR / "handrotate.npz").is_file(), reason="handrotate demos not generated")
def test_demos_load_and_validate():
    raw = read_demos("handrotate")
    assert str(raw["task"]) == "handrotate" and str(raw["expert"]) == "planner"
    assert len(raw["observation"]) == 10_000
    env = make_env("handrotate", num_envs=1, seed=0)
    try:
        td = load_demos("handrotate", env=env)
    finally:
        env.close()
    assert td["observation"].shape == (10_000, 68) and td["action"].shape == (10_000, 20)
    assert td["action"].abs().max() <= 1.0
    episode = raw["episode"]
    ends = np.flatnonzero(np.diff(episode))  # last row of every episode but the (possibly cut) final one
    assert raw["done"][ends].all() and raw["done"].sum() >= len(ends)
    assert (np.bincount(episode) <= 50).all()
