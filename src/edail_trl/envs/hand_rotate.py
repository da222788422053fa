"""HandRotate: DRAIL's "easy" Shadow-hand block rotation about z (``CustomHandManipulateBlockRotateZ-v0``).

Built on gymnasium-robotics' ``MujocoHandBlockEnv`` (the env behind ``HandManipulateBlockRotateZ-v1``,
new ``mujoco`` bindings) with ``target_position="ignore"``, ``target_rotation="z"``, and the easy ranges of
goal_prox ``envs/hand/manipulate.py``:

* initial block z-angle ``U(-pi/12, pi/12)`` (stock: ``U(-pi, pi)``), applied on top of the XML pose;
* target z-angle ``U(pi/4, 5pi/12)`` (stock: ``U(-pi, pi)``), absolute; target position ignored;
* success: rotation error ``< 0.1`` rad -> ``terminated`` (the episode ends on success); 50-step TimeLimit.

Observation (68, float32)::

    [ 0:24] robot joint qpos      [24:48] robot joint qvel     [48:54] object qvel (free joint)
    [54:61] achieved goal = object pos(3) + quat(4)            [61:68] desired goal pos(3) + quat(4)

In easy mode (the reference default) the desired-goal *position* entries ``[61:64]`` (``obs[-7:-4]``) are
zeroed. ``info`` holds ``success`` (bool array of shape (1,), as every task) and ``rotation_error`` (rad).

Rewards (``reward_type``): ``"delta"`` (reference, default) = decrease of ``10*d_pos + d_rot`` since the last
step, 0 on the first step of an episode (``d_pos`` is always 0 here, so this is the decrease of ``d_rot``);
``"dense"`` = ``-(10*d_pos + d_rot)`` (gymnasium-robotics); ``"sparse"`` = ``success - 1``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.wrappers import TimeLimit

from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate import quat_from_angle_and_axis
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import MujocoHandBlockEnv
from gymnasium_robotics.utils import rotations

from edail_trl.envs._wrappers import register_once, register_robotics, success_info

__all__ = [
    "ENV_ID", "OBS_DIM", "ACT_DIM", "MAX_STEPS", "HandRotateEasyEnv", "FlatGoalObservation", "make_core_env",
    "make_gym_env",
]  # fmt: skip

ENV_ID = "edail/HandRotateEasy-v0"
OBS_DIM = 68
ACT_DIM = 20
MAX_STEPS = 50
INIT_ANGLE_RANGE = (-np.pi / 12, np.pi / 12)
TARGET_ANGLE_RANGE = (np.pi / 4, 5 * np.pi / 12)
_Z = np.array([0.0, 0.0, 1.0])


def z_angle(quat: np.ndarray) -> float:
    """Signed rotation angle about world z of a (near-)pure z rotation ``quat = (w, x, y, z)``."""
    return float(2.0 * np.arctan2(quat[3], quat[0]))


class HandRotateEasyEnv(MujocoHandBlockEnv):
    """Block rotation about z with DRAIL's easy initial/target ranges (dict observations, GoalEnv API).

    Args:
        reward_type: ``"delta"`` | ``"dense"`` | ``"sparse"`` (see module docstring).
        init_noise: scale of uniform noise ``U(-s, s)`` added to every robot joint qpos after the reset's
            settling steps (clipped to the joint ranges); 0 reproduces the reference.
        noise_ratio: the reference's ``noise_ratio``; scales the N(0, 0.005) initial block
            position noise (1.0 = reference/stock).
        end_on_success: set ``terminated`` when the goal is reached.
        easy: use the easy angle ranges (False = stock ``U(-pi, pi)`` for both).
        **kwargs: forwarded to ``MujocoHandBlockEnv`` (e.g. ``render_mode``).
    """

    def __init__(
        self,
        reward_type: str = "delta",
        init_noise: float = 0.0,
        noise_ratio: float = 1.0,
        end_on_success: bool = True,
        easy: bool = True,
        **kwargs: Any,
    ) -> None:
        if reward_type not in ("delta", "dense", "sparse"):
            raise ValueError(f"unknown reward_type {reward_type!r}")
        self.hand_reward_type = reward_type
        self.init_noise = float(init_noise)
        self.noise_ratio = float(noise_ratio)
        self.end_on_success = end_on_success
        self.easy = easy
        self._prev_dist: float | None = None
        self.init_angle = 0.0  # sampled initial z-angle offset of the block (before settling), rad
        self.target_angle = 0.0  # sampled target z-angle, rad
        base_reward = "sparse" if reward_type == "sparse" else "dense"
        super().__init__(target_position="ignore", target_rotation="z", reward_type=base_reward, **kwargs)
        gym.utils.EzPickle.__init__(
            self, reward_type, init_noise, noise_ratio, end_on_success, easy, **kwargs
        )
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(self.model.njnt)]
        robot = np.array([j for j, n in enumerate(names) if n.startswith("robot")])
        self._robot_qadr = self.model.jnt_qposadr[robot]
        limited = self.model.jnt_limited[robot].astype(bool)
        rng = self.model.jnt_range[robot]
        self._robot_lo = np.where(limited, rng[:, 0], -np.inf)
        self._robot_hi = np.where(limited, rng[:, 1], np.inf)

    # -- sampling ------------------------------------------------------------------------------------
    def _angle(self, lo_hi: tuple[float, float]) -> float:
        lo, hi = lo_hi if self.easy else (-np.pi, np.pi)
        return float(self.np_random.uniform(lo, hi))

    def _reset_sim(self) -> bool:
        """Reset to the XML state, rotate the block by the initial angle, settle, then add hand noise."""
        mujoco.mj_resetData(self.model, self.data)  # clears warm-start/ctrl: the reset depends on the seed only
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        mujoco.mj_forward(self.model, self.data)
        obj = self._utils.get_joint_qpos(self.model, self.data, "object:joint").copy()
        pos, quat = obj[:3], obj[3:]
        self.init_angle = self._angle(INIT_ANGLE_RANGE)
        quat = rotations.quat_mul(quat, quat_from_angle_and_axis(self.init_angle, _Z.copy()))
        pos = pos + self.np_random.normal(size=3, scale=0.005) * self.noise_ratio
        quat /= np.linalg.norm(quat)
        self._utils.set_joint_qpos(self.model, self.data, "object:joint", np.concatenate([pos, quat]))
        for _ in range(10):  # let the block settle on the palm, as the reference does
            self._set_action(np.zeros(ACT_DIM))
            try:
                mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
            except Exception:  # numerical blow-up: reset() retries
                return False
        # Always drawn, so a seed gives the same block angle and goal whatever the noise scale.
        noise = self.init_noise * self.np_random.uniform(-1.0, 1.0, size=self._robot_qadr.size)
        if self.init_noise > 0.0:
            q = self.data.qpos[self._robot_qadr] + noise
            self.data.qpos[self._robot_qadr] = np.clip(q, self._robot_lo, self._robot_hi)
        mujoco.mj_forward(self.model, self.data)
        centre = self.data.site_xpos[self._model_names.site_name2id["object:center"]]
        return bool(centre[2] > 0.04)  # block still on the palm

    def _sample_goal(self) -> np.ndarray:
        """Target position = current block position (ignored); target quat = pure z rotation."""
        target_pos = self._utils.get_joint_qpos(self.model, self.data, "object:joint")[:3].copy()
        self.target_angle = self._angle(TARGET_ANGLE_RANGE)
        target_quat = quat_from_angle_and_axis(self.target_angle, _Z.copy())
        return np.concatenate([target_pos, target_quat / np.linalg.norm(target_quat)])

    # -- gymnasium API ---------------------------------------------------------------------------------
    def _dist(self, achieved: np.ndarray) -> float:
        d_pos, d_rot = self._goal_distance(achieved, self.goal)
        return float(10.0 * d_pos + d_rot)

    def _info(self, achieved: np.ndarray) -> dict[str, Any]:
        """``success`` (bool array of shape (1,), the project convention) and the rotation error (rad)."""
        info = success_info(bool(self._is_success(achieved, self.goal)))
        info["rotation_error"] = self._dist(achieved)
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        obs, _ = super().reset(seed=seed, options=options)
        self._prev_dist = None
        return obs, self._info(obs["achieved_goal"])

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, terminated, truncated, _ = super().step(action)
        info = self._info(obs["achieved_goal"])
        dist = info["rotation_error"]
        if self.hand_reward_type == "delta":
            reward = 0.0 if self._prev_dist is None else self._prev_dist - dist
        self._prev_dist = dist
        terminated = bool(terminated or (self.end_on_success and info["success"][0]))
        return obs, float(reward), terminated, truncated, info


class FlatGoalObservation(gym.ObservationWrapper):
    """``observation (61) ++ desired_goal (7)`` as one float32 vector; easy mode zeroes ``obs[-7:-4]``."""

    def __init__(self, env: gym.Env, zero_goal_position: bool = True) -> None:
        super().__init__(env)
        self.zero_goal_position = zero_goal_position
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)

    def observation(self, observation: dict) -> np.ndarray:
        obs = np.concatenate([observation["observation"], observation["desired_goal"]]).astype(np.float32)
        if self.zero_goal_position:
            obs[-7:-4] = 0.0
        return obs


def make_core_env(
    *, init_noise: float = 0.0, reward_type: str = "delta", easy: bool = True, **options: Any
) -> gym.Env:
    """``FlatGoalObservation(HandRotateEasyEnv)`` without the time limit (the registered entry point)."""
    register_robotics()
    env = HandRotateEasyEnv(reward_type=reward_type, init_noise=init_noise, easy=easy, **options)
    return FlatGoalObservation(env, zero_goal_position=easy)


def make_gym_env(*, init_noise: float = 0.0, max_episode_steps: int = MAX_STEPS, **options: Any) -> gym.Env:
    """Build HandRotate: ``TimeLimit(FlatGoalObservation(HandRotateEasyEnv))`` (68-d obs, 20-d action).

    Args:
        init_noise: uniform noise scale on the initial hand qpos (see ``HandRotateEasyEnv``).
        max_episode_steps: time limit (``truncated``), 50 in the reference.
        **options: ``reward_type`` (``"delta"`` reference default, ``"dense"``, ``"sparse"``), ``easy``
            (DRAIL's easy ranges + goal-position zeroing, default True), and anything ``HandRotateEasyEnv``
            takes (``noise_ratio``, ``end_on_success``, ``render_mode``, ...).
    """
    return TimeLimit(make_core_env(init_noise=init_noise, **options), max_episode_steps=max_episode_steps)


# gym.make(ENV_ID) == make_gym_env(): gymnasium adds the TimeLimit.
register_once(ENV_ID, f"{__name__}:make_core_env", MAX_STEPS)
