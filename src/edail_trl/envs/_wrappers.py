"""Gymnasium-level helpers shared by the task modules.

Everything here runs inside the gymnasium env (one Python call per step, no TorchRL transform), so a task's
flat observation, its ``info["success"]`` flag and its terminal signal cost almost nothing per step and are
identical in a single env, a gymnasium vector env, and a spawned worker.

``info["success"]`` is always a bool numpy array of shape ``(1,)``: a gymnasium vector env then stacks it to
``(num_envs, 1)``, which is exactly the ``[*B, 1]`` layout of ``("next", "success")`` in TorchRL.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np

_TRUE = np.ones(1, dtype=bool)
_FALSE = np.zeros(1, dtype=bool)


def success_info(flag: bool) -> dict[str, np.ndarray]:
    """The info dict every task returns: ``{"success": bool array of shape (1,)}`` (a fresh copy)."""
    return {"success": (_TRUE if flag else _FALSE).copy()}


def register_once(
    env_id: str,
    entry_point: str | Callable[..., gym.Env],
    max_episode_steps: int,
    kwargs: dict[str, Any] | None = None,
) -> None:
    """Register a gymnasium id unless it is already registered (module re-imports, spawned workers)."""
    if env_id in gym.registry:
        return
    gym.register(
        id=env_id,
        entry_point=entry_point,
        max_episode_steps=max_episode_steps,
        kwargs=dict(kwargs or {}),
        disable_env_checker=True,  # the checker re-validates every step: pure overhead for our own envs
    )


def register_robotics() -> None:
    """Register gymnasium-robotics' ids (a fresh spawned worker has none of them)."""
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)


def uniform_noise(rng: np.random.Generator, scale: float, size: Any) -> np.ndarray:
    """``U(-scale, scale)`` of the given size, or zeros without touching ``rng`` when ``scale == 0``.

    Not drawing at ``scale == 0`` keeps the noise-free env's random stream identical to the upstream env.
    """
    if scale == 0.0:
        return np.zeros(size)
    return rng.uniform(-scale, scale, size=size)


class StickySuccess(gym.Wrapper):
    """Flat float32 observation, sticky ``info["success"]`` and optional end-on-success for a wrapped env.

    Args:
        env: the env to wrap; its ``step`` info must hold the per-step success under ``success_key``.
        flatten: maps the wrapped env's raw observation to the flat float32 observation.
        obs_dim: length of the flat observation.
        success_key: the per-step success key of the wrapped env's info (``"is_success"``, ``"success"``).
        end_on_success: if True the step that first succeeds is ``terminated`` (a true terminal).
        action_fn: optional map from our action to the wrapped env's action (e.g. append a gripper command).
        action_space: our action space when ``action_fn`` changes it.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        flatten: Callable[[Any], np.ndarray],
        obs_dim: int,
        success_key: str,
        end_on_success: bool,
        action_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        action_space: gym.spaces.Box | None = None,
    ) -> None:
        super().__init__(env)
        self._flatten = flatten
        self._success_key = success_key
        self.end_on_success = bool(end_on_success)
        self._action_fn = action_fn
        self._success = False
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        if action_space is not None:
            self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, _ = self.env.reset(seed=seed, options=options)
        self._success = False
        return self._flatten(obs), success_info(False)

    def step(self, action):
        if self._action_fn is not None:
            action = self._action_fn(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        hit = bool(info[self._success_key])
        self._success = self._success or hit
        terminated = bool(terminated) or (self.end_on_success and hit)
        return self._flatten(obs), float(reward), terminated, bool(truncated), success_info(self._success)


class FiniteObservationGuard(gym.Wrapper):
    """Ends an episode whose simulation diverged instead of letting NaN/Inf leak into the learner.

    MuJoCo can go unstable (``Nan, Inf or huge value in QACC``); its next observation is then non-finite, and
    one such row poisons every statistic it touches (the shared observation normaliser first). On a
    non-finite observation or reward this wrapper returns the last finite observation, reward 0 and
    ``truncated=True`` (so the env is reset, and GAE bootstraps as at a time limit), with
    ``info["unstable"] = True``; ``self.unstable_episodes`` counts these.

    Examples:
        >>> import gymnasium as gym
        >>> env = FiniteObservationGuard(gym.make("Pendulum-v1"))
        >>> _ = env.reset(seed=0)
        >>> env.unstable_episodes
        0
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.unstable_episodes = 0
        self._last_obs: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last_obs = obs
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if np.all(np.isfinite(obs)) and np.isfinite(reward):
            self._last_obs = obs
            return obs, reward, terminated, truncated, info
        self.unstable_episodes += 1
        info = dict(info, unstable=True)
        return self._last_obs, 0.0, False, True, info
