"""Maze2D task (``maze2d``): gymnasium-robotics ``PointMaze_Medium-v3`` as an episodic goal task.

Stand-in for DRAIL's ``maze2d-medium-v2`` (goal_prox-modified D4RL ``MazeEnv``): same ``MEDIUM_MAZE`` layout,
same point-mass dynamics, random start and goal cell every episode, 400 steps, ends on success.

- observation 6-d float32 ``[x, y, vx, vy, gx, gy]`` (DRAIL's layout: qpos, qvel, target);
- action 2-d force in [−1, 1];
- ``success`` / ``terminated``: ‖xy − goal‖ ≤ 0.45 (gymnasium-robotics' radius; D4RL used 0.5);
- reward: sparse, 1 on the success step (imitation learning ignores it);
- ``init_noise``: U(±init_noise) added to the initial ``qpos`` (x, y), on top of PointMaze's own ±0.25.

Example:
    >>> from edail_trl.envs.maze import make_gym_env
    >>> env = make_gym_env()
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space.shape, env.spec.max_episode_steps
    ((6,), (2,), 400)
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from edail_trl.envs._wrappers import StickySuccess, register_once, register_robotics, uniform_noise

MAZE_ID = "edail/PointMazeMedium-v0"
MAX_STEPS = 400
SUCCESS_RADIUS = 0.45


class _QposNoise(gym.Wrapper):
    """Adds U(±scale) to the point's initial qpos after every reset and rebuilds the observation."""

    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = float(scale)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self.scale > 0.0:
            maze_env = self.env.unwrapped
            point = maze_env.point_env
            qpos = point.data.qpos.copy()
            qpos[:2] += uniform_noise(maze_env.np_random, self.scale, 2)
            point.set_state(qpos, point.data.qvel.copy())
            obs = maze_env._get_obs(np.concatenate([point.data.qpos, point.data.qvel]).ravel())
        return obs, info


def _flat(obs: dict) -> np.ndarray:
    return np.concatenate([obs["observation"], obs["desired_goal"]]).astype(np.float32)


def _entry(
    *,
    init_noise: float = 0.0,
    maze_map: list[list[int]] | None = None,
    reward_type: str = "sparse",
    end_on_success: bool = True,
) -> gym.Env:
    from gymnasium_robotics.envs.maze import maps
    from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

    base = PointMazeEnv(
        maze_map=maps.MEDIUM_MAZE if maze_map is None else maze_map,
        reward_type=reward_type,
        continuing_task=False,  # episodic: PointMaze then terminates on success itself
        reset_target=False,
    )
    return StickySuccess(
        _QposNoise(base, init_noise),
        flatten=_flat,
        obs_dim=6,
        success_key="success",
        end_on_success=end_on_success,
    )


register_once(MAZE_ID, f"{__name__}:_entry", MAX_STEPS)


def make_gym_env(*, init_noise: float = 0.0, **options) -> gym.Env:
    """The Maze2D task as a gymnasium env (400-step limit included).

    Args:
        init_noise: uniform noise on the initial (x, y).
        **options: ``max_episode_steps``, ``maze_map`` (a gymnasium-robotics map), ``reward_type``.
    """
    register_robotics()
    return gym.make(MAZE_ID, init_noise=init_noise, **options)
