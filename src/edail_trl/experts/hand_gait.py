"""HandRotate experts: CEM-optimised open-loop finger gaits, and a planner that picks one by simulation.

The block sits on the palm; the HandRotate episode ends at the first step whose rotation error is below
0.1 rad. A gait that turns the block steadily about +z while keeping it flat therefore succeeds when the
block's angle passes through the target (the initial angle is ``U(-pi/12, pi/12)``, the target
``U(pi/4, 5pi/12)``, so the block has to turn by about 0.5 to 1.6 rad within the 50 steps).

Gait (61 parameters ``theta``): with ``w = 2*pi*f`` and step index ``t = 0, 1, ...`` of the episode,

    action_i(t) = clip(offset_i + c_i * cos(w t) + s_i * sin(w t), -1, 1)        i = 0 .. 19

``theta = [offset (20), c (20), s (20), f]`` (``f`` in cycles per step). (A 122-value ``theta`` adds slopes
on the block's initial angle, :func:`gait_params`; the shipped gaits do not use them.) The actions depend on
the step index only, so a roll-out's block trajectory does not depend on the goal. The optimiser uses this:
one 50-step roll-out (``end_on_success=False``) scores a gait against a grid of 32 target angles at once, as
the fraction of targets whose rotation error falls below 0.1 rad at some step, minus 0.2 x the mean over
the grid of the smallest error reached (``score_gait`` in ``recipes/expert_search/hand_gait.py``).

Experts (``make_expert("handrotate", kind)``):

* ``"planner"`` (default, the demos' expert), :class:`HandPlannerExpert`: the observation holds the whole
  MuJoCo state, so at the first step it simulates 16 open-loop gaits (two CEM gaits and 7 perturbations of
  each) from the observed state and executes the first one predicted to reach the goal: 0.965 success over
  200 episodes;
* ``"gait"``, :class:`HandGaitExpert`: the first shipped gait alone, open loop: 0.755 over 200 episodes.

Commands (deterministic by seed, one process, one thread), as run for the shipped asset::

    python recipes/expert_search/hand_gait.py --optimise --seed 0 --iterations 40 --out outputs/hand_expert/gait_s0.npz
    python recipes/expert_search/hand_gait.py --optimise --a0-max 0.03 --seed 3 --iterations 25 \
        --out outputs/hand_expert/gait_s3neg.npz
    python recipes/expert_search/hand_gait.py --pack outputs/hand_expert/gait_s3neg.npz outputs/hand_expert/gait_s0.npz
    python recipes/expert_search/hand_gait.py --evaluate 200 --planner --eval-seed 20000

The shipped parameters are ``assets/experts/hand_gait.npz`` (``theta``: the open-loop gait; ``bases``: the
planner's base gaits), loaded by default.

Example:
    >>> from edail_trl.experts import make_expert
    >>> make_expert("handrotate", "gait").act(np.zeros(68), first=True).shape
    (20,)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edail_trl.experts.gaits import perturbed_gaits, sinusoid_actions
from edail_trl.files import load_npz_file
from edail_trl.experts.scripted import ScriptedExpert

__all__ = [
    "GAIT_PATH", "N_BASE", "N_PARAMS", "HandGaitExpert", "HandPlannerExpert", "block_angle", "evaluate_gait",
    "gait_actions", "gait_params", "gait_variants", "load_bases", "load_gait", 
]  # fmt: skip

ACT_DIM = 20
MAX_STEPS = 50
N_BASE = 3 * ACT_DIM + 1
N_PARAMS = 2 * N_BASE
A0_CENTRE, A0_SCALE = 0.08, 0.15  # typical block z-angle after the reset's settling, and its spread (rad)
GAIT_PATH = Path(__file__).resolve().parent.parent / "assets" / "experts" / "hand_gait.npz"
TARGET_LO, TARGET_HI = np.pi / 4, 5 * np.pi / 12
THRESHOLD = 0.1


def gait_params(theta: np.ndarray, a0: float = A0_CENTRE) -> np.ndarray:
    """The 61 base gait parameters for an episode whose block starts at z-angle ``a0`` (rad).

    ``theta`` is either the 61 base parameters (no conditioning) or ``[base (61), slope (61)]``, which gives
    ``base + u * slope`` with ``u = (a0 - A0_CENTRE) / A0_SCALE``.
    """
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape == (N_BASE,):
        return theta
    if theta.shape != (N_PARAMS,):
        raise ValueError(f"theta has shape {theta.shape}, expected ({N_BASE},) or ({N_PARAMS},)")
    return theta[:N_BASE] + (a0 - A0_CENTRE) / A0_SCALE * theta[N_BASE:]


def gait_actions(theta: np.ndarray, steps: int = MAX_STEPS, a0: float = A0_CENTRE) -> np.ndarray:
    """The gait's actions ``[steps, 20]`` for steps ``t = 0 .. steps-1`` (clipped to [-1, 1])."""
    return sinusoid_actions(gait_params(theta, a0), steps)


def block_angle(obs: np.ndarray) -> float:
    """z-angle (rad) of the block in a flat HandRotate observation (quaternion ``obs[57:61]``)."""
    return float(2.0 * np.arctan2(obs[60], obs[57]))


def load_gait(path: str | Path | None = None) -> np.ndarray:
    """The gait parameters ``theta`` (61 or 122 floats) from ``path`` (default: the shipped ``hand_gait.npz``)."""
    theta = np.asarray(load_npz_file(GAIT_PATH if path is None else path, "gait file")["theta"], dtype=np.float64)
    if theta.shape not in ((N_BASE,), (N_PARAMS,)):
        raise ValueError(f"{path}: 'theta' has shape {theta.shape}, expected ({N_BASE},) or ({N_PARAMS},)")
    return theta


def load_bases(path: str | Path | None = None) -> np.ndarray:
    """The planner's base gaits ``[n, 61]`` (key ``bases``; default: the shipped ``hand_gait.npz``)."""
    f = load_npz_file(GAIT_PATH if path is None else path, "gait file")
    bases = np.asarray(f["bases"] if "bases" in f else f["theta"][None], dtype=np.float64)
    return np.stack([gait_params(b) for b in bases])


class HandGaitExpert(ScriptedExpert):
    """Open-loop CEM-optimised finger gait for ``handrotate`` (see the module docstring).

    Args:
        theta: gait parameters (61); default: the shipped ``assets/experts/hand_gait.npz``.
    """

    action_dim = ACT_DIM

    def __init__(self, theta: np.ndarray | None = None) -> None:
        super().__init__()
        self.theta = load_gait() if theta is None else np.asarray(theta, dtype=np.float64)
        gait_params(self.theta)  # shape check

    def _init_state(self, obs: np.ndarray) -> dict:
        return {"t": 0, "a0": block_angle(obs), "table": None}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        t = state["t"]
        state["t"] = t + 1
        if state["table"] is None or t >= len(state["table"]):
            state["table"] = gait_actions(self.theta, max(MAX_STEPS, 2 * (t + 1)), state["a0"])
        return state["table"][t].copy()


def gait_variants(theta: np.ndarray, count: int = 16, sigma: float = 0.1, seed: int = 0) -> np.ndarray:
    """``[count, 61]`` gaits: ``theta`` itself, then ``count - 1`` perturbations ``theta + sigma * N(0, 1)``
    (frequency: ``0.05 * sigma``) from ``numpy.random.default_rng(seed)``: deterministic."""
    return perturbed_gaits(gait_params(theta), count, sigma, seed)


class HandPlannerExpert(ScriptedExpert):
    """Gait selection by simulation: the first of a fixed list of open-loop gaits that reaches the goal.

    The 68-d observation holds the whole MuJoCo state of HandRotate (hand qpos / qvel, block pose / velocity;
    the position actuators have no internal state), so a private copy of the env's model, set to the
    observed state, predicts a roll-out exactly (float32 rounding of the observation does not change the
    outcome in practice). At an episode's first step the expert simulates the open-loop gaits
    ``gait_variants(bases[i], count, sigma, seed + i)`` for each base gait ``i`` in order, each until its
    rotation error to the observed goal falls below ``margin``, and executes the first that does (or, if
    none does, the one with the smallest error). If the predicted success step passes without the episode
    ending, it replans from the current state with the remaining steps of every variant. Planning costs
    about 160 simulated steps per episode on average (at most ``16 x 50``).

    Args:
        bases: base gaits ``[n, 61]``; default: ``bases`` of the shipped ``assets/experts/hand_gait.npz``.
        count, sigma, seed: the variants of each base (see :func:`gait_variants`).
        margin: predicted rotation error (rad) that counts as a success (the task's threshold is 0.1).
    """

    action_dim = ACT_DIM

    def __init__(
        self, bases: np.ndarray | None = None, *, count: int = 8, sigma: float = 0.1, seed: int = 0,
        margin: float = 0.09,
    ) -> None:
        super().__init__()
        bases = load_bases() if bases is None else np.atleast_2d(np.asarray(bases, dtype=np.float64))
        self.bases = bases
        self.variants = np.concatenate([gait_variants(b, count, sigma, seed + i) for i, b in enumerate(bases)])
        self.tables = np.stack([gait_actions(v, MAX_STEPS).astype(np.float32) for v in self.variants])
        self.margin = float(margin)
        self._sim = None
        self.stats = {"plans": 0, "replans": 0, "sim_steps": 0, "no_plan": 0}

    # -- private simulator ------------------------------------------------------------------------------
    def _setup_sim(self) -> None:
        from edail_trl.envs.hand_rotate import HandRotateEasyEnv

        import mujoco

        env = HandRotateEasyEnv()
        env.reset(seed=0)
        m = env.model
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
        robot = [j for j, n in enumerate(names) if n.startswith("robot")]
        obj = names.index("object:joint")
        self._sim = env
        self._mj = mujoco
        self._qadr, self._vadr = m.jnt_qposadr[robot], m.jnt_dofadr[robot]
        self._oq, self._ov = int(m.jnt_qposadr[obj]), int(m.jnt_dofadr[obj])

    def _load_state(self, obs: np.ndarray) -> None:
        env, mj = self._sim, self._mj
        m, d = env.model, env.data
        mj.mj_resetData(m, d)
        d.qpos[:] = env.initial_qpos
        d.qvel[:] = 0.0
        d.qpos[self._qadr], d.qvel[self._vadr] = obs[0:24], obs[24:48]
        d.qpos[self._oq : self._oq + 7], d.qvel[self._ov : self._ov + 6] = obs[54:61], obs[48:54]
        mj.mj_forward(m, d)

    def _simulate(self, obs: np.ndarray, actions: np.ndarray, goal: np.ndarray) -> tuple[float, int]:
        """(smallest predicted rotation error, its 1-based step) of ``actions`` from the observed state;
        stops at the first step whose error is below ``margin``."""
        self._load_state(obs)
        env, mj = self._sim, self._mj
        best, best_t = np.inf, -1
        for t, a in enumerate(actions):
            env._set_action(np.clip(a, -1.0, 1.0))
            mj.mj_step(env.model, env.data, nstep=env.n_substeps)
            self.stats["sim_steps"] += 1
            q = env.data.qpos[self._oq + 3 : self._oq + 7]
            err = 2.0 * float(np.arccos(np.clip(q @ goal, -1.0, 1.0)))
            if err < best:
                best, best_t = err, t + 1
            if err < self.margin:
                break
        return best, best_t

    def _plan(self, obs: np.ndarray, state: dict) -> None:
        if self._sim is None:
            self._setup_sim()
        t0 = state["t"]
        goal = obs[64:68].astype(np.float64)
        if not np.linalg.norm(goal) > 0.0:  # no goal quaternion in this observation: the first gait
            state.update(variant=0, expect=None)
            return
        goal = goal / np.linalg.norm(goal)
        o = obs.astype(np.float32).astype(np.float64)  # what the learner sees
        results = []
        for k, table in enumerate(self.tables):
            if t0 >= len(table):
                break
            err, step = self._simulate(o, table[t0:], goal)
            results.append((err, k, step))
            if err < self.margin:
                break
        if not results:
            state.update(variant=0, expect=None)
            return
        err, k, step = results[-1] if results[-1][0] < self.margin else min(results)
        if err >= self.margin:
            self.stats["no_plan"] += 1
        state.update(variant=k, expect=t0 + step if err < self.margin else None)

    def _init_state(self, obs: np.ndarray) -> dict:
        return {"t": 0, "variant": None, "expect": None}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        t = state["t"]
        if state["variant"] is None:
            self.stats["plans"] += 1
            self._plan(obs, state)
        elif state["expect"] is not None and t >= state["expect"]:  # the predicted success did not happen
            self.stats["replans"] += 1
            self._plan(obs, state)
        state["t"] = t + 1
        table = self.tables[state["variant"]]
        if t < len(table):
            return table[t].astype(np.float64)
        return gait_actions(self.variants[state["variant"]], t + 1)[t]


def evaluate_gait(
    theta: np.ndarray | None = None, episodes: int = 200, *, seed: int = 10_000, planner: bool = False
) -> dict[str, float]:
    """Success over ``episodes`` real ``handrotate`` episodes (seeds ``seed + k``), as ``evaluate_expert``,
    of the open-loop gait or (``planner``) of :class:`HandPlannerExpert` built on it."""
    from edail_trl.envs import make_gym_env
    from edail_trl.experts import run_episode, summarize_episodes

    env = make_gym_env("handrotate")
    expert = HandPlannerExpert(None if theta is None else theta) if planner else HandGaitExpert(theta)
    eps = [run_episode(env, expert, seed=seed + k) for k in range(episodes)]
    env.close()
    out = summarize_episodes(eps)
    if planner:
        out.update({k: float(v) for k, v in expert.stats.items()})
    return out
