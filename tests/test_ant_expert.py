"""AntReach experts (CEM gaits turned by symmetry, replanned by simulation): registration, success, the demos."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from edail_trl.data import DEMO_DIR, load_demos, read_demos
from edail_trl.envs import make_env, make_gym_env
from edail_trl.experts import AntGaitExpert, AntPlannerExpert, make_expert, run_episode
from edail_trl.experts.ant_gait import (
    GAIT_PATH, N_PARAMS, AntSim, gait_actions, gait_library, load_bases, symmetries, transform_gait,
)  # fmt: skip

torch.set_num_threads(1)


def test_registered_and_deterministic():
    assert isinstance(make_expert("antreach"), AntPlannerExpert)  # the default (the demos' expert)
    expert = make_expert("antreach", "gait")
    assert isinstance(expert, AntGaitExpert)
    bases, headings = load_bases()
    assert GAIT_PATH.is_file() and bases.shape[1:] == (N_PARAMS,) and headings.shape == (len(bases),)
    gaits, heads = gait_library(bases, headings)
    gaps = np.diff(np.concatenate([heads, heads[:1] + 2 * np.pi]))
    assert len(gaits) == len(heads) and np.all(gaps > 0) and gaps.max() < np.radians(12)  # images cover the circle
    obs = np.zeros((2, 132))
    obs[:, 130] = 5.0  # goal straight ahead (+x)
    a = expert.act(obs, first=np.array([True, True]))
    b = expert.act(obs, first=np.array([False, True]))  # env 1 restarts, env 0 goes on
    k = int(np.argmin(np.abs(heads)))
    np.testing.assert_array_equal(a[0], gait_actions(gaits[k])[0])
    np.testing.assert_array_equal(b[0], gait_actions(gaits[k])[1])
    np.testing.assert_array_equal(b[1], a[1])
    assert a.shape == (2, 8) and np.abs(a).max() <= 1.0


def test_symmetries_map_rollouts():
    """Each of the 8 actuator maps turns a roll-out by its plane isometry (exact up to round-off)."""
    sim = AntSim()
    theta = load_bases()[0][0]
    sim.load_init()
    xy, _ = sim.rollout(gait_actions(theta, 10))
    for src, sign, t2 in symmetries():
        sim.load_init()
        xy2, _ = sim.rollout(gait_actions(transform_gait(theta, src, sign), 10))
        np.testing.assert_allclose(xy2, xy @ t2.T, atol=1e-6)


def test_planner_success():
    """Measured 0.99 over 200 episodes (docs/experts.md); 16 episodes here."""
    env = make_gym_env("antreach")
    expert = make_expert("antreach")
    eps = [run_episode(env, expert, seed=5000 + s) for s in range(16)]
    env.close()
    rate = np.mean([ep["success"] for ep in eps])
    assert rate >= 0.85, f"antreach planner: success {rate:.2f} < 0.85 over 16 episodes"
    assert all(len(ep["action"]) == 50 for ep in eps)  # never terminates early


@pytest.mark.skipif(not (DEMO_DIR / "antreach.npz").is_file(), reason="antreach demos not generated")
def test_demos_load_and_validate():
    raw = read_demos("antreach")
    assert str(raw["task"]) == "antreach" and str(raw["expert"]) == "planner"
    assert len(raw["observation"]) == 25_000
    env = make_env("antreach", num_envs=1, seed=0)
    try:
        td = load_demos("antreach", env=env)
    finally:
        env.close()
    assert td["observation"].shape == (25_000, 132) and td["action"].shape == (25_000, 8)
    assert td["action"].abs().max() <= 1.0
    episode = raw["episode"]
    assert (np.bincount(episode) == 50).all() and len(np.unique(episode)) == 500
    assert raw["done"].sum() == 500 and raw["done"][49::50].all()
    # every kept episode reaches the goal: the torso comes within 0.5 m at some step
    closest = np.hypot(*raw["next_observation"][:, 130:132].T).reshape(500, 50).min(axis=1)
    assert (closest < 0.5).all()
