"""AntReach: goal_prox's ``AntGoalEnv`` (``AntGoal-v0``) rebuilt on gymnasium's Ant-v5 model.

Task: reach a goal ``goal_distance`` (5 m) away at angle ``theta ~ U(0, pi)`` (goal ``= d*(cos, sin)``) in 50
steps. Success when the torso is within ``success_radius`` (``0.1*goal_distance`` = 0.5 m) of the goal; it is
sticky (``info["success"]``, a bool array of shape (1,), stays True for the rest of the episode) and the episode never terminates early
(``notdone=True`` in the reference): only the 50-step ``TimeLimit`` ends it (``truncated``).

Model: gymnasium's ``ant.xml`` (the Ant-v5 model: timestep 0.01, gear 150) plus the reference's "goal"
flag body with a free joint (visual only here: no contacts, gravity-compensated, pinned in place), so that
the observation has the reference's 132 entries. The reference's ant.xml has timestep 0.02 and frame_skip 5,
i.e. 0.1 s per env step and 5 s per episode; on the Ant-v5 model (timestep 0.01) the same control period
is ``frame_skip=10`` (the default here). See ``docs/tasks_hand_ant.md`` for the reachability measurement.

Observation (132, float32)::

    [  0: 13] ant qpos[2:15]   (torso z, torso quat(4), 8 joint angles)
    [ 13: 20] goal-body qpos   (goal x, goal y, z, quat(4); z/quat constant)
    [ 20: 34] ant qvel         (torso lin vel(3), ang vel(3), 8 joint vels)
    [ 34: 40] goal-body qvel   (always 0)
    [ 40:130] clip(cfrc_ext, -1, 1) of the 15 bodies, 6 each, in body order: world (always 0), torso,
              12 leg bodies, goal (always 0)
    [130:132] goal_xy - torso_xy

Reward: ``1 - dist/goal_distance - 0.5e-2*|a|^2 - 0.5e-3*sum(clip(cfrc_ext, -1, 1)^2)`` (reference weights;
the action is clipped to [-1, 1] first).
"""

from __future__ import annotations

import os
import time
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils import EzPickle
from gymnasium.wrappers import TimeLimit

from edail_trl.envs._wrappers import register_once, success_info

__all__ = ["ENV_ID", "OBS_DIM", "ACT_DIM", "MAX_STEPS", "AntReachEnv", "make_core_env", "make_gym_env"]

ENV_ID = "edail/AntReach-v0"
OBS_DIM = 132
ACT_DIM = 8
MAX_STEPS = 50
ANT_XML = os.path.join(os.path.dirname(gym.envs.mujoco.__file__), "assets", "ant.xml")
_ANT_NQ, _ANT_NV = 15, 14  # ant's own qpos / qvel sizes; the goal body's free joint follows
_GOAL_REST = np.array([0.15, np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])  # goal body z + quat (pole upright)
_GOAL_BODY = """
    <body name="goal" pos="0 0 0.15" gravcomp="1">
      <joint name="goal_free" type="free" limited="false" damping="0" armature="0"/>
      <geom name="goal_pole" type="cylinder" size="0.08" fromto="0 -0.3 0 0 1.3 0" mass="0.2"
            contype="0" conaffinity="0" rgba="1 1 1 1"/>
      <geom name="goal_flag" type="box" pos="0.4 0.95 0" size="0.4 0.25 0.05" mass="0.2"
            contype="0" conaffinity="0" rgba="0 1 0 1"/>
    </body>
  </worldbody>"""


def ant_reach_xml() -> str:
    """Ant-v5's ``ant.xml`` (unchanged physics) with the goal body appended to the worldbody."""
    with open(ANT_XML) as f:
        xml = f.read()
    assert xml.count("</worldbody>") == 1 and 'name="init_qpos"' in xml
    return xml.replace("</worldbody>", _GOAL_BODY, 1)


class AntReachEnv(MujocoEnv, EzPickle):
    """Goal-reaching Ant (goal_prox ``AntGoalEnv``) on the Ant-v5 model; see the module docstring.

    Args:
        goal_distance: distance of the goal from the origin (m), 5 in the reference.
        frame_skip: MuJoCo steps (0.01 s each) per env step; 10 = the reference's 0.1 s.
        angle_range: range of the goal angle theta (rad).
        success_radius: success distance (m); None = ``0.1*goal_distance`` (reference: ``dist/d < 0.1``).
        init_noise: scale of uniform noise ``U(-s, s)`` on the ant's initial qpos (paper ablation
            0.01/0.03/0.05); the root quaternion is renormalised.
        qvel_noise: scale of uniform noise on the ant's initial qvel (reference 0.005).
        ctrl_cost_weight, contact_cost_weight: reward weights (reference 0.5e-2, 0.5e-3).
        **kwargs: forwarded to ``MujocoEnv`` (``render_mode``, ``width``, ``height``, ...).
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}

    def __init__(
        self,
        goal_distance: float = 5.0,
        frame_skip: int = 10,
        angle_range: tuple[float, float] = (0.0, np.pi),
        success_radius: float | None = None,
        init_noise: float = 0.0,
        qvel_noise: float = 0.005,
        ctrl_cost_weight: float = 0.5e-2,
        contact_cost_weight: float = 0.5e-3,
        **kwargs: Any,
    ) -> None:
        EzPickle.__init__(
            self, goal_distance, frame_skip, angle_range, success_radius, init_noise, qvel_noise,
            ctrl_cost_weight, contact_cost_weight, **kwargs,
        )  # fmt: skip
        self.goal_distance = float(goal_distance)
        self.angle_range = (float(angle_range[0]), float(angle_range[1]))
        self.success_radius = 0.1 * self.goal_distance if success_radius is None else float(success_radius)
        self.init_noise = float(init_noise)
        self.qvel_noise = float(qvel_noise)
        self.ctrl_cost_weight = ctrl_cost_weight
        self.contact_cost_weight = contact_cost_weight
        self.goal = np.array([self.goal_distance, 0.0])
        self.found_goal = False
        obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)
        MujocoEnv.__init__(self, ANT_XML, frame_skip, observation_space=obs_space, **kwargs)
        self.metadata = dict(self.metadata, render_fps=int(np.round(1.0 / self.dt)))
        # The reference's initial pose: the ant's custom init_qpos (z 0.55, bent legs) + the goal body.
        self.init_qpos = np.concatenate([self.model.numeric_data[:_ANT_NQ], [0.0, 0.0], _GOAL_REST])
        assert self.model.nq == _ANT_NQ + 7 and self.model.nv == _ANT_NV + 6 and self.model.nbody == 15

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = mujoco.MjModel.from_xml_string(ant_reach_xml())
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # -- helpers ----------------------------------------------------------------------------------------
    def torso_xy(self) -> np.ndarray:
        """Current torso position in the plane (the root free joint sits at the torso origin)."""
        return self.data.qpos[:2].copy()

    def distance(self) -> float:
        """Planar distance from the torso to the goal (m)."""
        return float(np.linalg.norm(self.torso_xy() - self.goal))

    def _pin_goal(self) -> None:
        """Hold the goal body exactly at its pose (it only carries the goal in qpos, as in the reference)."""
        self.data.qpos[_ANT_NQ:] = np.concatenate([self.goal, _GOAL_REST])
        self.data.qvel[_ANT_NV:] = 0.0

    def _get_obs(self) -> np.ndarray:
        return np.concatenate(
            [
                self.data.qpos.flat[2:],
                self.data.qvel.flat,
                np.clip(self.data.cfrc_ext, -1.0, 1.0).flat,
                self.goal - self.torso_xy(),
            ]
        ).astype(np.float32)

    def sample_goal(self) -> np.ndarray:
        """Goal ``= goal_distance * (cos theta, sin theta)``, ``theta ~ U(angle_range)``."""
        theta = self.np_random.uniform(*self.angle_range)
        return self.goal_distance * np.array([np.cos(theta), np.sin(theta)])

    # -- MujocoEnv API ---------------------------------------------------------------------------------
    def reset_model(self) -> np.ndarray:
        qpos = self.init_qpos.copy()
        qvel = np.zeros(self.model.nv)
        qvel[:_ANT_NV] = self.np_random.uniform(-self.qvel_noise, self.qvel_noise, size=_ANT_NV)
        # Always drawn, so a seed gives the same goal whatever the noise scale.
        qpos[:_ANT_NQ] += self.init_noise * self.np_random.uniform(-1.0, 1.0, size=_ANT_NQ)
        qpos[3:7] /= np.linalg.norm(qpos[3:7])
        self.goal = self.sample_goal()
        self.found_goal = False
        self.set_state(qpos, qvel)
        self._pin_goal()
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_rnePostConstraint(self.model, self.data)  # cfrc_ext for the first observation
        return self._get_obs()

    def _info(self) -> dict[str, Any]:
        """``success`` (sticky; bool array of shape (1,), the project convention) and ``distance`` (m)."""
        dist = self.distance()
        self.found_goal = self.found_goal or dist < self.success_radius
        info = success_info(self.found_goal)
        info["distance"] = dist
        return info

    def _get_reset_info(self) -> dict[str, Any]:
        return self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.do_simulation(action, self.frame_skip)
        self._pin_goal()
        ctrl_cost = self.ctrl_cost_weight * float(np.square(action).sum())
        contact_cost = self.contact_cost_weight * float(np.square(np.clip(self.data.cfrc_ext, -1, 1)).sum())
        info = self._info()
        if self.render_mode == "human":
            self.render()
        reward = 1.0 - info["distance"] / self.goal_distance - ctrl_cost - contact_cost
        return self._get_obs(), reward, False, False, info


def make_core_env(*, init_noise: float = 0.0, **options: Any) -> AntReachEnv:
    """``AntReachEnv`` without the time limit (the registered entry point)."""
    return AntReachEnv(init_noise=init_noise, **options)


def make_gym_env(*, init_noise: float = 0.0, max_episode_steps: int = MAX_STEPS, **options: Any) -> gym.Env:
    """Build AntReach: ``TimeLimit(AntReachEnv)`` (132-d float32 obs, 8-d action in [-1, 1]).

    Args:
        init_noise: uniform qpos noise scale (paper ablation 0.01/0.03/0.05).
        max_episode_steps: time limit (``truncated``), 50 in the reference.
        **options: ``AntReachEnv`` arguments (``goal_distance``, ``frame_skip``, ``angle_range``,
            ``success_radius``, ``qvel_noise``, cost weights, ``render_mode``, ...).
    """
    return TimeLimit(make_core_env(init_noise=init_noise, **options), max_episode_steps=max_episode_steps)


def reachability_probe(
    frame_skip: int, iters: int = 30, steps: int = MAX_STEPS, upright: float = 0.5, seed: int = 0
) -> dict[str, float]:
    """How far the ant gets in ``steps`` env steps: random actions vs a CEM-optimised open-loop sine gait.

    The gait is ``a_j(t) = clip(A_j sin(2 pi f t dt + phi_j) + b_j, -1, 1)`` (25 parameters); CEM with 40
    samples / 8 elites per iteration maximises the planar distance travelled, counting only rollouts whose
    torso stays upright (z-axis up-component > ``upright``, height in [0.2, 1]) at every step.
    """
    env = AntReachEnv(frame_skip=frame_skip, qvel_noise=0.0)
    m, d, dt = env.model, env.data, env.dt
    rng = np.random.default_rng(seed)

    def rollout(act) -> tuple[float, bool, float]:
        mujoco.mj_resetData(m, d)
        d.qpos[:] = env.init_qpos
        mujoco.mj_forward(m, d)
        ok, vmax = True, 0.0
        for t in range(steps):
            d.ctrl[:] = act(t)
            mujoco.mj_step(m, d, nstep=frame_skip)
            vmax = max(vmax, float(np.linalg.norm(d.qvel[:2])))
            ok = ok and d.xmat[1][8] > upright and 0.2 <= d.qpos[2] <= 1.0
        return float(np.linalg.norm(d.qpos[:2])), ok, vmax

    def gait(p: np.ndarray):
        return lambda t: np.clip(p[1:9] * np.sin(2 * np.pi * p[0] * t * dt + p[9:17]) + p[17:25], -1, 1)

    rand = [rollout(lambda t: rng.uniform(-1, 1, ACT_DIM))[0] for _ in range(20)]
    mu = np.concatenate([[1.0], np.full(8, 0.5), np.zeros(16)])
    sd = np.concatenate([[1.0], np.full(8, 0.5), np.full(8, 2.0), np.full(8, 0.5)])
    best, best_p, t0 = -np.inf, mu, time.time()
    for _ in range(iters):
        pop = mu + sd * rng.standard_normal((40, 25))
        pop[:, 0] = np.clip(pop[:, 0], 0.1, 0.5 / dt)
        score = np.array([(lambda r: r[0] if r[1] else r[0] - 100.0)(rollout(gait(p))) for p in pop])
        elite = pop[np.argsort(score)[-8:]]
        mu, sd = elite.mean(0), elite.std(0) + 0.02
        if score.max() > best:
            best, best_p = float(score.max()), pop[np.argmax(score)].copy()
    dist, ok, vmax = rollout(gait(best_p))
    return {
        "frame_skip": frame_skip, "dt": dt, "horizon_s": steps * dt, "random_mean_m": float(np.mean(rand)),
        "random_max_m": float(np.max(rand)), "gait_m": dist, "gait_upright": float(ok),
        "gait_peak_speed": vmax, "gait_hz": float(best_p[0]), "seconds": time.time() - t0,
    }  # fmt: skip


# gym.make(ENV_ID) == make_gym_env(): gymnasium adds the TimeLimit.
register_once(ENV_ID, f"{__name__}:make_core_env", MAX_STEPS)

if __name__ == "__main__":  # python -m edail_trl.envs.ant_reach [frame_skip ...]  (reachability probe)
    import sys

    for fs in [int(a) for a in sys.argv[1:]] or [5, 10]:
        print({k: round(v, 3) for k, v in reachability_probe(fs, iters=60).items()}, flush=True)
