"""Tests for the HandRotate (easy) and AntReach task envs: spaces, goal ranges, success, time limits, noise."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from edail_trl.envs import ant_reach, hand_rotate


def _flag(info: dict) -> bool:
    """The project's ``info["success"]``: a bool array of shape (1,)."""
    flag = info["success"]
    assert isinstance(flag, np.ndarray) and flag.dtype == bool and flag.shape == (1,)
    return bool(flag[0])


# -- HandRotate ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def hand() -> gym.Env:
    env = hand_rotate.make_gym_env()
    yield env
    env.close()


def test_hand_spaces_and_step(hand: gym.Env) -> None:
    assert (hand_rotate.OBS_DIM, hand_rotate.ACT_DIM, hand_rotate.MAX_STEPS) == (68, 20, 50)
    assert hand.observation_space.shape == (68,) and hand.observation_space.dtype == np.float32
    assert isinstance(hand.action_space, gym.spaces.Box) and hand.action_space.shape == (20,)
    obs, info = hand.reset(seed=0)
    assert obs.shape == (68,) and obs.dtype == np.float32 and hand.observation_space.contains(obs)
    assert _flag(info) is False
    assert np.all(obs[-7:-4] == 0.0)  # easy mode: desired-goal position zeroed
    assert np.allclose(obs[54:61], hand.unwrapped._get_obs()["achieved_goal"], atol=1e-6)
    obs, reward, terminated, truncated, info = hand.step(hand.action_space.sample())
    assert obs.shape == (68,) and obs.dtype == np.float32 and isinstance(_flag(info), bool)
    assert isinstance(reward, float) and not truncated


def test_hand_goal_ranges(hand: gym.Env) -> None:
    for seed in range(20):
        obs, _ = hand.reset(seed=seed)
        env = hand.unwrapped
        assert -np.pi / 12 <= env.init_angle <= np.pi / 12
        assert np.pi / 4 <= env.target_angle <= 5 * np.pi / 12
        assert hand_rotate.z_angle(obs[64:68]) == pytest.approx(env.target_angle, abs=1e-5)
        assert np.allclose(obs[65:67], 0.0, atol=1e-6)  # the target is a pure z rotation


def test_hand_ends_on_success(hand: gym.Env) -> None:
    hand.reset(seed=3)
    env = hand.unwrapped
    qpos = env._utils.get_joint_qpos(env.model, env.data, "object:joint").copy()
    qpos[3:] = env.goal[3:]  # rotate the block onto the goal
    env._utils.set_joint_qpos(env.model, env.data, "object:joint", qpos)
    mujoco.mj_forward(env.model, env.data)
    _, _, terminated, truncated, info = hand.step(np.zeros(20))
    assert _flag(info) is True and info["rotation_error"] < 0.1
    assert terminated and not truncated


def test_hand_truncates_at_limit_and_delta_reward(hand: gym.Env) -> None:
    hand.reset(seed=1)
    rewards, errors = [], []
    for t in range(50):
        _, reward, terminated, truncated, info = hand.step(np.zeros(20))
        rewards.append(reward)
        errors.append(info["rotation_error"])
        assert not terminated and not _flag(info)  # a still hand does not rotate the block 30+ deg
        assert truncated == (t == 49)
    assert rewards[0] == 0.0  # the reference's delta reward is 0 on the first step
    assert rewards[1:] == pytest.approx(list(np.array(errors[:-1]) - np.array(errors[1:])))


def test_hand_init_noise_deterministic() -> None:
    noisy = [hand_rotate.make_gym_env(init_noise=0.05) for _ in range(2)]
    a, b = (env.reset(seed=7)[0] for env in noisy)
    clean, _ = hand_rotate.make_gym_env().reset(seed=7)
    assert np.array_equal(a, b)
    diff = np.abs(a - clean)
    assert 0.0 < diff[:24].max() <= 0.05 + 1e-6  # robot qpos only
    assert np.all(diff[24:] == 0.0)  # same seed -> same block pose and goal whatever the noise
    assert not np.allclose(a, noisy[0].reset(seed=8)[0])


def test_hand_registered_id() -> None:
    env = gym.make(hand_rotate.ENV_ID)
    assert env.spec.max_episode_steps == 50 and env.observation_space.shape == (68,)
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs, hand_rotate.make_gym_env().reset(seed=0)[0])
    env.close()


# -- AntReach ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ant() -> gym.Env:
    env = ant_reach.make_gym_env()
    yield env
    env.close()


def _teleport(env: gym.Env, xy: np.ndarray) -> None:
    data = env.unwrapped.data
    data.qpos[:2] = xy
    mujoco.mj_forward(env.unwrapped.model, data)


def test_ant_spaces_and_layout(ant: gym.Env) -> None:
    assert (ant_reach.OBS_DIM, ant_reach.ACT_DIM, ant_reach.MAX_STEPS) == (132, 8, 50)
    assert ant.observation_space.shape == (132,) and ant.observation_space.dtype == np.float32
    assert ant.action_space.shape == (8,) and np.all(ant.action_space.high == 1.0)
    obs, info = ant.reset(seed=0)
    env = ant.unwrapped
    assert obs.dtype == np.float32 and ant.observation_space.contains(obs) and _flag(info) is False
    assert env.dt == pytest.approx(0.1)  # frame_skip 10 on the 0.01 s Ant-v5 model = reference's 0.1 s
    assert np.allclose(obs[13:15], env.goal) and np.allclose(obs[-2:], env.goal - env.data.qpos[:2], atol=1e-5)
    assert np.allclose(obs[:13], env.data.qpos[2:15], atol=1e-6)
    obs, reward, terminated, truncated, info = ant.step(np.full(8, 0.5))
    contact = 0.5e-3 * np.square(np.clip(env.data.cfrc_ext, -1, 1)).sum()
    expected = 1.0 - info["distance"] / 5.0 - 0.5e-2 * 8 * 0.25 - contact
    assert reward == pytest.approx(expected) and isinstance(_flag(info), bool)
    assert np.all(obs[34:40] == 0.0)  # the goal body never moves


def test_ant_goal_ranges(ant: gym.Env) -> None:
    for seed in range(100):
        ant.reset(seed=seed)
        goal = ant.unwrapped.goal
        assert np.linalg.norm(goal) == pytest.approx(5.0)
        assert 0.0 <= np.arctan2(goal[1], goal[0]) <= np.pi


def test_ant_success_sticky_never_terminates(ant: gym.Env) -> None:
    ant.reset(seed=1)
    for t in range(50):
        if t == 10:
            _teleport(ant, ant.unwrapped.goal)
        if t == 11:
            _teleport(ant, np.zeros(2))
        _, _, terminated, truncated, info = ant.step(np.zeros(8))
        assert not terminated and truncated == (t == 49)
        assert _flag(info) == (t >= 10)  # sticky after the goal is found
        assert (info["distance"] < 0.5) == (t == 10)


def test_ant_init_noise_and_options() -> None:
    a, b = (ant_reach.make_gym_env(init_noise=0.05).reset(seed=5)[0] for _ in range(2))
    clean = ant_reach.make_gym_env().reset(seed=5)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, clean)
    assert np.abs(a[:13] - clean[:13]).max() <= 0.06 and np.array_equal(a[13:20], clean[13:20])
    env = ant_reach.make_gym_env(goal_distance=3.0, frame_skip=5).unwrapped
    env.reset(seed=0)
    assert np.linalg.norm(env.goal) == pytest.approx(3.0) and env.success_radius == pytest.approx(0.3)
    assert env.dt == pytest.approx(0.05)


def test_ant_registered_id_and_vector() -> None:
    env = gym.make(ant_reach.ENV_ID)
    assert env.spec.max_episode_steps == 50
    assert np.array_equal(env.reset(seed=0)[0], ant_reach.make_gym_env().reset(seed=0)[0])
    env.close()
    venv = gym.make_vec(ant_reach.ENV_ID, num_envs=2, vectorization_mode="sync")
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 132) and obs.dtype == np.float32
    venv.close()


@pytest.mark.parametrize("module", [hand_rotate, ant_reach])
def test_torchrl_gymenv(module) -> None:
    torch = pytest.importorskip("torch")
    torchrl_gym = pytest.importorskip("torchrl.envs.libs.gym")
    env = torchrl_gym.GymEnv(module.ENV_ID)
    env.set_info_dict_reader(torchrl_gym.default_info_dict_reader(["success"]))
    td = env.rollout(3)
    assert td["observation"].shape == (3, module.OBS_DIM) and td["action"].shape == (3, module.ACT_DIM)
    assert td["next", "success"].shape == (3, 1) and td["next", "success"].dtype == torch.bool
    env.close()
