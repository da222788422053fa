"""Locomotion tasks (``hopper``, ``walker``): gymnasium ``Hopper-v5`` / ``Walker2d-v5``, 1000 steps.

Stand-ins for the paper's mujoco-py ``Hopper-v2`` / ``Walker2d-v2`` (same observation and action sizes:
11/3 and 17/6). ``terminated`` = the robot fell (gymnasium's health check), ``truncated`` = 1000 steps.
There is no goal: ``info["success"]`` is always False and the metric is the episode return. Actions are
clipped to [−1, 1] before the step (so the control cost is that of the executed action).
``init_noise`` adds U(±init_noise) to every initial ``qpos`` entry on top of gymnasium's own
``reset_noise_scale`` (5e-3).

Example:
    >>> from edail_trl.envs.locomotion import make_gym_env
    >>> env = make_gym_env(robot="walker")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, obs.dtype, env.action_space.shape
    ((17,), dtype('float32'), (6,))
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from edail_trl.envs._wrappers import register_once, success_info, uniform_noise

ROBOTS = {"hopper": "Hopper-v5", "walker": "Walker2d-v5"}
IDS = {"hopper": "edail/Hopper-v0", "walker": "edail/Walker2d-v0"}
MAX_STEPS = 1000


class Locomotion(gym.Wrapper):
    """float32 observation, ``info["success"] = [False]`` and optional uniform noise on the initial qpos."""

    def __init__(self, env: gym.Env, init_noise: float = 0.0) -> None:
        super().__init__(env)
        self.init_noise = float(init_noise)
        shape = env.observation_space.shape
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, _ = self.env.reset(seed=seed, options=options)
        if self.init_noise > 0.0:
            mj = self.env.unwrapped
            qpos = mj.data.qpos + uniform_noise(mj.np_random, self.init_noise, mj.model.nq)
            mj.set_state(qpos, mj.data.qvel.copy())
            obs = mj._get_obs()
        return obs.astype(np.float32), success_info(False)

    def step(self, action):
        # The contract: policies emit unclipped actions and the env clips. gymnasium's MuJoCo locomotion
        # envs do not (MuJoCo clamps ctrl, but the control cost would see the raw action).
        action = np.clip(action, self.action_space.low, self.action_space.high)
        obs, reward, terminated, truncated, _ = self.env.step(action)
        return obs.astype(np.float32), float(reward), bool(terminated), bool(truncated), success_info(False)


def _entry(*, robot: str, init_noise: float = 0.0, **kwargs) -> gym.Env:
    # max_episode_steps=None: our own registration adds the 1000-step TimeLimit outside this wrapper.
    return Locomotion(gym.make(ROBOTS[robot], max_episode_steps=None, **kwargs).unwrapped, init_noise)


for _robot, _id in IDS.items():
    register_once(_id, f"{__name__}:_entry", MAX_STEPS, kwargs={"robot": _robot})


def make_gym_env(*, robot: str = "hopper", init_noise: float = 0.0, **options) -> gym.Env:
    """``Hopper-v5`` (``robot="hopper"``) or ``Walker2d-v5`` (``robot="walker"``) as a gymnasium env.

    Args:
        robot: ``"hopper"`` or ``"walker"``.
        init_noise: uniform noise on every initial qpos entry.
        **options: ``max_episode_steps`` and any gymnasium MuJoCo kwarg (e.g. ``reset_noise_scale``).
    """
    if robot not in ROBOTS:
        raise ValueError(f"robot must be one of {sorted(ROBOTS)}, got {robot!r}")
    return gym.make(IDS[robot], init_noise=init_noise, **options)
