"""AntReach experts: CEM-optimised open-loop walking gaits, turned by the ant's symmetries, picked by simulation.

The goal lies 5 m away at ``theta ~ U(0, pi)``; success is the torso passing within 0.5 m of it at some step
(sticky; the episode always runs 50 steps of 0.1 s). An upright gait that walks straight at about 1.2 m/s
in the goal's direction therefore succeeds when its path passes through the goal.

Gait (25 parameters ``theta``): with step index ``t = 0, 1, ...`` of the episode,

    action_i(t) = clip(offset_i + c_i * cos(2 pi f t) + s_i * sin(2 pi f t), -1, 1)        i = 0 .. 7

``theta = [offset (8), c (8), s (8), f]`` (``f`` in cycles per step), the same form as the HandRotate gaits
(:mod:`edail_trl.experts.hand_gait`). A gait for heading ``phi`` is optimised by CEM to bring the torso
as close as possible to the point ``5 (cos phi, sin phi)`` while staying upright, from the env's initial
pose (:func:`optimise`).

Symmetry: the Ant-v5 body is invariant under the 8 plane isometries that map the square of its four legs
onto itself (rotations by multiples of 90 deg, and reflections). Each one maps a gait onto a gait for the
transformed heading by permuting the actuators and flipping some signs; :func:`symmetries` derives the
permutations from the model (joint anchors and axes), so the optimised headings only need to cover
``[0, 45]`` deg: with the shipped bases at 0, 9, ..., 45 deg the library holds a gait every 8 to 9.4 deg around the
circle.

Experts (``make_expert("antreach", kind)``):

* ``"planner"`` (default, the demos' expert), :class:`AntPlannerExpert`: the observation holds the ant's
  whole MuJoCo state, so it simulates, on a private copy of the model, the library gaits nearest to the
  goal's bearing and random perturbations of them, from the observed state, and executes the first predicted
  to reach the goal upright; the dynamics are chaotic, so it replans every 10 steps until the goal is
  reached: 0.985 success over 200 episodes. It needs simulator access (a private model), which is fine for
  an expert that only generates demonstrations;
* ``"gait"``, :class:`AntGaitExpert`: the library gait nearest to the goal's heading, open loop: 0.255.

Commands (deterministic by seed, one process, one thread), as run for the shipped asset::

    python recipes/expert_search/ant_gait.py --optimise --heading 0 --seed 0 --iterations 40 \
        --out outputs/ant_expert/gait_h00.npz
    python recipes/expert_search/ant_gait.py --optimise --heading 9 --init outputs/ant_expert/gait_h00.npz \
        --init-std 0.1 --seed 1 --iterations 15 --out outputs/ant_expert/gait_h09.npz
    # ... likewise 18, 27, 36, 45 deg with --seed 2 .. 5, each from the previous heading's gait
    python recipes/expert_search/ant_gait.py --pack outputs/ant_expert/gait_h{00,09,18,27,36,45}.npz
    python recipes/expert_search/ant_gait.py --evaluate 200 --planner --eval-seed 20000

The shipped parameters are ``assets/experts/ant_gait.npz`` (``bases``: the optimised gaits ``[n, 25]``;
``headings``: the heading (rad) each one actually walks, measured from its nominal roll-out).

Example:
    >>> from edail_trl.experts import make_expert
    >>> make_expert("antreach", "gait").act(np.zeros(132), first=True).shape
    (8,)
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from edail_trl.experts.gaits import perturbed_gaits, sinusoid_actions
from edail_trl.files import load_npz_file
from edail_trl.experts.scripted import ScriptedExpert

__all__ = [
    "GAIT_PATH", "N_PARAMS", "AntGaitExpert", "AntPlannerExpert", "AntSim", "evaluate_gait", "gait_actions",
    "gait_library", "gait_variants", "load_bases", "symmetries", "transform_gait",
]  # fmt: skip

ACT_DIM = 8
MAX_STEPS = 50
N_PARAMS = 3 * ACT_DIM + 1
GOAL_DISTANCE = 5.0
SUCCESS_RADIUS = 0.5
GAIT_PATH = Path(__file__).resolve().parent.parent / "assets" / "experts" / "ant_gait.npz"


def gait_actions(theta: np.ndarray, steps: int = MAX_STEPS) -> np.ndarray:
    """The gait's actions ``[steps, 8]`` for steps ``t = 0 .. steps-1`` (clipped to [-1, 1])."""
    p = np.asarray(theta, dtype=np.float64)
    if p.shape != (N_PARAMS,):
        raise ValueError(f"theta has shape {p.shape}, expected ({N_PARAMS},)")
    return sinusoid_actions(p, steps)


def _wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


# -- the private simulator ------------------------------------------------------------------------------------
class AntSim:
    """A private AntReach model for roll-outs of open-loop action sequences (no env wrappers, no goal pinning).

    The goal body has no contacts and gravity compensation, so it does not affect the ant; it is left at
    rest. ``load_obs`` sets the ant's state from a 132-d observation, which holds all of it: torso xy is
    ``goal - (goal - torso)`` (``obs[13:15] - obs[130:132]``), ``qpos[2:15] = obs[0:13]``,
    ``qvel[0:14] = obs[20:34]``.
    """

    def __init__(self) -> None:
        import mujoco

        from edail_trl.envs.ant_reach import AntReachEnv

        self._mj = mujoco
        self.env = AntReachEnv(qvel_noise=0.0)
        self.model, self.data = self.env.model, self.env.data
        self.frame_skip = int(self.env.frame_skip)
        self.torso = 1
        self.steps = 0  # simulated env steps, for cost accounting

    def load_init(self) -> None:
        """The env's initial pose (``init_qpos``, zero velocity), goal at the origin."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        d.qpos[:] = self.env.init_qpos
        mj.mj_forward(m, d)

    def load_obs(self, obs: np.ndarray) -> None:
        """The ant's state from an AntReach observation (see the class docstring)."""
        mj, m, d = self._mj, self.model, self.data
        o = np.asarray(obs, dtype=np.float64)
        mj.mj_resetData(m, d)
        d.qpos[:] = self.env.init_qpos
        d.qpos[0:2] = o[13:15] - o[130:132]
        d.qpos[2:15] = o[0:13]
        d.qpos[15:17] = o[13:15]
        d.qvel[0:14] = o[20:34]
        mj.mj_forward(m, d)

    def rollout(
        self, actions: np.ndarray, goal: np.ndarray | None = None, margin: float = 0.0
    ) -> tuple[np.ndarray, bool]:
        """Torso xy after each step ``[T, 2]`` and whether the torso stayed upright (up-axis z > 0.5, height
        in [0.2, 1]) throughout; stops early at the first step within ``margin`` of ``goal`` (if given)."""
        mj, m, d = self._mj, self.model, self.data
        xy = np.empty((len(actions), 2))
        upright = True
        for t, a in enumerate(actions):
            d.ctrl[:] = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
            mj.mj_step(m, d, nstep=self.frame_skip)
            self.steps += 1
            xy[t] = d.qpos[0:2]
            upright = upright and d.xmat[self.torso][8] > 0.5 and 0.2 <= d.qpos[2] <= 1.0
            if goal is not None and np.hypot(*(xy[t] - goal)) < margin:
                return xy[: t + 1], upright
        return xy, upright


# -- symmetries -------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def symmetries() -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
    """The ant's 8 symmetries as ``(src, sign, T)``: a plane isometry ``T`` (2x2) and the actuator map under
    which a gait ``a(t)`` becomes ``a'_k(t) = sign_k * a_{src_k}(t)``, whose roll-out is ``T`` applied to the
    original one. Order: rotations by 0, 90, 180, 270 deg, then the reflection ``y -> -y`` followed by each.

    Derived from the model at the initial pose: joint ``j`` maps to the joint ``k`` whose anchor is ``T``
    times ``j``'s; a hinge angle about axis ``a`` becomes ``det(T) * q`` about ``T a``, so the sign is
    ``det(T) * (a_k . T a_j)`` (motor torques transform the same way).
    """
    sim = AntSim()
    sim.load_init()
    m, d = sim.model, sim.data
    joints = m.actuator_trnid[:, 0]
    anchor = d.xanchor[joints] - d.xpos[sim.torso]
    axis = d.xaxis[joints]
    out = []
    for mirror in (False, True):
        for k in range(4):
            c, s = np.round(np.cos(k * np.pi / 2)), np.round(np.sin(k * np.pi / 2))
            t2 = np.array([[c, -s], [s, c]]) @ (np.diag([1.0, -1.0]) if mirror else np.eye(2))
            t3 = np.eye(3)
            t3[:2, :2] = t2
            det = float(np.linalg.det(t3))
            src, sign = np.empty(ACT_DIM, dtype=np.int64), np.empty(ACT_DIM)
            for i in range(ACT_DIM):
                dist = np.linalg.norm(anchor - t3 @ anchor[i], axis=1)
                k_act = int(np.argmin(dist))
                dot = float(axis[k_act] @ (t3 @ axis[i]))
                if dist[k_act] > 1e-6 or abs(abs(dot) - 1.0) > 1e-6:
                    raise RuntimeError("the ant model is not symmetric under the expected isometries")
                src[k_act], sign[k_act] = i, det * np.sign(dot)
            out.append((src, sign, t2))
    return tuple(out)


def transform_gait(theta: np.ndarray, src: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """The gait ``theta`` (25) under an actuator map from :func:`symmetries`."""
    p = np.asarray(theta, dtype=np.float64)
    out = p.copy()
    for block in range(3):
        sl = slice(block * ACT_DIM, (block + 1) * ACT_DIM)
        out[sl] = sign * p[sl][src]
    return out


def gait_library(bases: np.ndarray, headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All symmetric images of the base gaits: (gaits ``[M, 25]``, headings ``[M]`` in ``[-pi, pi)``), sorted by
    heading, images whose heading duplicates an earlier one (within 0.5 deg) dropped."""
    gaits, heads = [], []
    for theta, h in zip(np.atleast_2d(bases), np.atleast_1d(headings)):
        for src, sign, t2 in symmetries():
            v = t2 @ np.array([np.cos(h), np.sin(h)])
            hv = float(_wrap(np.arctan2(v[1], v[0])))
            if any(abs(_wrap(hv - x)) < np.radians(0.5) for x in heads):
                continue
            gaits.append(transform_gait(theta, src, sign))
            heads.append(hv)
    order = np.argsort(heads)
    return np.stack(gaits)[order], np.asarray(heads)[order]


def load_bases(path: str | Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(base gaits ``[n, 25]``, their headings ``[n]`` in rad) from ``path`` (default: the shipped asset)."""
    f = load_npz_file(GAIT_PATH if path is None else path, "gait file")
    bases = np.atleast_2d(np.asarray(f["bases"] if "bases" in f else f["theta"], dtype=np.float64))
    headings = np.atleast_1d(np.asarray(f["headings"] if "headings" in f else f["heading"], float))
    if bases.shape[1:] != (N_PARAMS,) or len(headings) != len(bases):
        raise ValueError(f"{path}: bases {bases.shape} / headings {headings.shape} do not match")
    return bases, headings


def gait_variants(theta: np.ndarray, count: int = 8, sigma: float = 0.05, seed: int = 0) -> np.ndarray:
    """``[count, 25]`` gaits: ``theta`` itself, then ``count - 1`` perturbations ``theta + sigma * N(0, 1)``
    (frequency: ``0.05 * sigma``) from ``numpy.random.default_rng(seed)``: deterministic."""
    return perturbed_gaits(theta, count, sigma, seed)


def _goal_heading(obs: np.ndarray) -> float:
    """Heading (rad) of the goal from the torso in an AntReach observation."""
    return float(np.arctan2(obs[131], obs[130]))


# -- experts ----------------------------------------------------------------------------------------------------
class AntGaitExpert(ScriptedExpert):
    """Open loop: the library gait whose heading is nearest to the goal's at the first step.

    Args:
        bases, headings: base gaits ``[n, 25]`` and their headings (rad); default: the shipped asset.
    """

    action_dim = ACT_DIM

    def __init__(self, bases: np.ndarray | None = None, headings: np.ndarray | None = None) -> None:
        super().__init__()
        if bases is None:
            bases, headings = load_bases()
        self.gaits, self.headings = gait_library(bases, headings)
        self.tables = np.stack([gait_actions(g, MAX_STEPS) for g in self.gaits])

    def _init_state(self, obs: np.ndarray) -> dict:
        k = int(np.argmin(np.abs(_wrap(self.headings - _goal_heading(obs)))))
        return {"t": 0, "gait": k}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        t = state["t"]
        state["t"] = t + 1
        if t < MAX_STEPS:
            return self.tables[state["gait"], t].copy()
        return gait_actions(self.gaits[state["gait"]], t + 1)[t]


class AntPlannerExpert(ScriptedExpert):
    """Gait selection by simulation, replanned every few steps: receding-horizon choice among open-loop gaits.

    The candidates are the ``neighbours`` library gaits (:func:`gait_library`) whose headings are nearest to
    the goal's bearing from the torso, and ``count - 1`` perturbations of each (:func:`gait_variants`,
    ``sigma``), in the order: nearest gait, second nearest, ..., then the first perturbation of each, and so
    on. A plan simulates candidates on a private model (:class:`AntSim`) from the observed state, each over
    the episode's remaining steps (its own actions for those steps: all gaits are functions of the step
    index) until its torso comes within ``margin`` of the goal, and executes the first that does with the
    torso upright all the way (up-axis z > 0.5, height in [0.2, 1]); if none does, the closest (tipping
    over counts as 10 m). The observation holds the ant's whole state, but the ant's contact dynamics are
    chaotic: the float32 rounding of the observation grows to centimetres after about 20 steps and to
    metres after 50. So the expert plans at the first step and again every ``replan_every`` steps until the
    observed distance falls below the success radius, each time trying the gait being executed first
    (kept when it is still predicted to succeed). About 1,000 simulated steps per episode.

    Args:
        bases, headings: base gaits and their headings (rad); default: the shipped asset.
        neighbours: library gaits tried per plan (by heading).
        count, sigma, seed: the variants of each gait (see :func:`gait_variants`).
        margin: predicted distance (m) to the goal that counts as a success (the task's radius is 0.5).
        replan_every: steps between plans (0: plan only at the first step).
    """

    action_dim = ACT_DIM

    def __init__(
        self, bases: np.ndarray | None = None, headings: np.ndarray | None = None, *, neighbours: int = 3,
        count: int = 6, sigma: float = 0.05, seed: int = 0, margin: float = 0.35, replan_every: int = 10,
    ) -> None:  # fmt: skip
        super().__init__()
        if bases is None:
            bases, headings = load_bases()
        self.gaits, self.headings = gait_library(bases, headings)
        self.variants = np.stack([gait_variants(g, count, sigma, seed + i) for i, g in enumerate(self.gaits)])
        # float32, as the env receives them (run_episode casts), so that the private roll-outs see the same
        tables = [[gait_actions(v, MAX_STEPS) for v in vs] for vs in self.variants]
        self.tables = np.asarray(tables, dtype=np.float32)
        self.neighbours, self.count, self.margin = int(neighbours), int(count), float(margin)
        self.replan_every = int(replan_every)
        self._sim: AntSim | None = None
        self.stats = {"plans": 0, "switches": 0, "sim_steps": 0, "no_plan": 0}

    def _candidates(self, obs: np.ndarray) -> list[tuple[int, int]]:
        near = np.argsort(np.abs(_wrap(self.headings - _goal_heading(obs))), kind="stable")[: self.neighbours]
        return [(int(g), v) for v in range(self.count) for g in near]

    def _plan(self, obs: np.ndarray, state: dict) -> None:
        if self._sim is None:
            self._sim = AntSim()
        sim, t0 = self._sim, state["t"]
        o = obs.astype(np.float32).astype(np.float64)  # what the learner sees
        goal = o[13:15]
        before = sim.steps
        current = state["choice"]
        cands = self._candidates(o)
        if current is not None:
            cands = [current] + [c for c in cands if c != current]
        best = (np.inf, cands[0])
        for g, v in cands:
            sim.load_obs(o)
            xy, upright = sim.rollout(self.tables[g, v, t0:], goal, self.margin)
            dist = float(np.hypot(*(xy - goal).T).min()) if len(xy) else np.inf
            dist += 0.0 if upright else 10.0  # a roll-out whose torso tips over (up-axis z < 0.5) fails
            if dist < best[0]:
                best = (dist, (g, v))
            if dist < self.margin:
                break
        self.stats["sim_steps"] += sim.steps - before
        self.stats["plans"] += 1
        self.stats["no_plan"] += int(best[0] >= self.margin)
        self.stats["switches"] += int(current is not None and best[1] != current)
        state["choice"] = best[1]

    def _init_state(self, obs: np.ndarray) -> dict:
        return {"t": 0, "choice": None, "reached": False}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        t = state["t"]
        state["reached"] = state["reached"] or float(np.hypot(obs[130], obs[131])) < SUCCESS_RADIUS
        if t < MAX_STEPS and (
            state["choice"] is None
            or (not state["reached"] and self.replan_every > 0 and t % self.replan_every == 0)
        ):
            self._plan(obs, state)
        state["t"] = t + 1
        g, v = state["choice"]
        if t < MAX_STEPS:
            return self.tables[g, v, t].astype(np.float64)
        return gait_actions(self.variants[g, v], t + 1)[t]


def evaluate_gait(
    bases: np.ndarray | None = None, headings: np.ndarray | None = None, episodes: int = 200, *,
    seed: int = 10_000, planner: bool = False, init_noise: float = 0.0, **planner_options,
) -> dict[str, float]:  # fmt: skip
    """Success over ``episodes`` real ``antreach`` episodes (seeds ``seed + k``), as ``evaluate_expert``, of the
    open-loop expert or (``planner``) of :class:`AntPlannerExpert` on the given (default: shipped) gaits."""
    from edail_trl.envs import make_gym_env
    from edail_trl.experts import run_episode, summarize_episodes

    env = make_gym_env("antreach", init_noise=init_noise)
    expert = AntPlannerExpert(bases, headings, **planner_options) if planner else AntGaitExpert(bases, headings)
    eps = [run_episode(env, expert, seed=seed + k) for k in range(episodes)]
    env.close()
    closest = [float(np.hypot(*ep["next_observation"][:, 130:132].T).min()) for ep in eps]
    quat = [ep["next_observation"][:, 1:5] for ep in eps]  # torso quaternion: up-axis z = 1 - 2 (qx^2 + qy^2)
    upright = [bool((1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2) > 0.5).all()) for q in quat]
    out = {**summarize_episodes(eps), "closest_mean": float(np.mean(closest)), "upright": float(np.mean(upright))}
    if planner:
        out.update({k: float(v) for k, v in expert.stats.items()})
    return out
