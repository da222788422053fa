"""Experts for the EDAIL tasks: scripted controllers, a rollout helper and a TorchRL policy wrapper.

Example:
    >>> import torch
    >>> from edail_trl.envs import make_env
    >>> from edail_trl.experts import as_policy, make_expert
    >>> env = make_env("maze2d", num_envs=2, seed=0)
    >>> td = env.rollout(400, as_policy(make_expert("maze2d")), break_when_any_done=False)
    >>> bool(td["next", "success"].any(dim=1).all())
    True
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from edail_trl.experts.scripted import ClosedLoopPushExpert, MazeExpert, PhasedPushExpert, ScriptedExpert

#: scripted experts per task; the first one is the default (the one the shipped dataset uses).
SCRIPTED: dict[str, tuple[str, ...]] = {
    "fetchpush": ("phased", "closed-loop"),
    "fetchpush-v4": ("closed-loop", "phased"),
    "maze2d": ("bfs",),
    "handrotate": ("planner", "gait"),
    "antreach": ("planner", "gait"),
}


def make_expert(task: str, kind: str | None = None) -> ScriptedExpert:
    """The scripted expert ``kind`` for ``task`` (default: the first of :data:`SCRIPTED`\\[task])."""
    if task not in SCRIPTED:
        raise ValueError(f"no scripted expert for task {task!r}; scripted tasks: {', '.join(SCRIPTED)}")
    kind = SCRIPTED[task][0] if kind is None else kind
    if kind not in SCRIPTED[task]:
        raise ValueError(f"unknown expert {kind!r} for {task!r}; choose from {', '.join(SCRIPTED[task])}")
    action_dim = 4 if task == "fetchpush-v4" else 3
    if kind == "phased":
        return PhasedPushExpert(action_dim)
    if kind == "closed-loop":
        return ClosedLoopPushExpert(action_dim)
    if task == "antreach":
        from edail_trl.experts.ant_gait import AntGaitExpert, AntPlannerExpert

        return AntPlannerExpert() if kind == "planner" else AntGaitExpert()
    if kind in ("planner", "gait"):
        from edail_trl.experts.hand_gait import HandGaitExpert, HandPlannerExpert

        return HandPlannerExpert() if kind == "planner" else HandGaitExpert()
    return MazeExpert()


def __getattr__(name: str) -> Any:
    # lazy: the hand and ant modules (and their MuJoCo sims) load only when one of their experts is asked for
    if name in ("HandGaitExpert", "HandPlannerExpert"):
        from edail_trl.experts import hand_gait

        return getattr(hand_gait, name)
    if name in ("AntGaitExpert", "AntPlannerExpert"):
        from edail_trl.experts import ant_gait

        return getattr(ant_gait, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_episode(env: gym.Env, expert: ScriptedExpert, seed: int | None = None) -> dict[str, Any]:
    """Roll out one episode of ``expert`` in a (single) gymnasium env of ours.

    Returns ``observation [T, D]``, ``action [T, A]`` (as the expert emitted it, unclipped),
    ``next_observation [T, D]``, ``terminated [T]``, ``truncated [T]`` (numpy), ``success`` (bool: the
    last step's sticky ``info["success"]``) and ``first_success`` (1-based step of the first success or -1).
    """
    obs, _ = env.reset(seed=seed)
    rows: dict[str, list] = {k: [] for k in ("observation", "action", "next_observation", "terminated", "truncated")}
    first_success, step = -1, 0
    while True:
        action = expert.act(obs, first=step == 0)
        next_obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        step += 1
        success = bool(info["success"][0])
        if success and first_success < 0:
            first_success = step
        for key, val in zip(rows, (obs, action, next_obs, terminated, truncated)):
            rows[key].append(val)
        obs = next_obs
        if terminated or truncated:
            break
    out: dict[str, Any] = {k: np.asarray(v) for k, v in rows.items()}
    out.update(success=success, first_success=first_success)
    return out


def summarize_episodes(episodes: list[dict[str, Any]]) -> dict[str, float]:
    """``episodes``, ``success`` (rate), ``first_success`` (mean step of the first success, over the successful
    episodes) and ``length`` (mean) of a list of :func:`run_episode` results."""
    first = [ep["first_success"] for ep in episodes if ep["first_success"] > 0]
    return {
        "episodes": float(len(episodes)),
        "success": float(np.mean([ep["success"] for ep in episodes])),
        "first_success": float(np.mean(first)) if first else float("nan"),
        "length": float(np.mean([len(ep["action"]) for ep in episodes])),
    }


def evaluate_expert(
    task: str, kind: str | None = None, episodes: int = 200, *, seed: int = 0, **options
) -> dict[str, float]:
    """Success statistics of a scripted expert over ``episodes`` episodes reset with seeds ``seed + k``.

    ``success``: the episode's sticky ``success`` (= first success before the time limit);
    ``success_at_end``: FetchPush only, block within 5 cm of the goal at the last step;
    ``first_success``: mean 1-based step of the first success over successful episodes.

    Example:
        >>> from edail_trl.experts import evaluate_expert
        >>> evaluate_expert("maze2d", episodes=5)["success"]
        1.0
    """
    from edail_trl.envs import make_gym_env

    env = make_gym_env(task, **options)
    expert = make_expert(task, kind)
    eps = [run_episode(env, expert, seed=seed + k) for k in range(episodes)]
    env.close()
    stats = summarize_episodes(eps)
    if task.startswith("fetchpush"):
        ends = [np.linalg.norm(ep["next_observation"][-1][3:6] - ep["next_observation"][-1][-3:]) < 0.05 for ep in eps]
        stats["success_at_end"] = float(np.mean(ends))
    return stats


class ExpertPolicy(TensorDictModuleBase):
    """A scripted expert as a TorchRL policy: reads ``observation`` (and ``step_count``), writes ``action``.

    An env whose ``step_count`` is 0 starts an episode, so the expert's state for it is reset; without
    ``step_count`` in the input, ``is_init`` is used if present, otherwise only new batch sizes reset.
    """

    def __init__(self, expert: ScriptedExpert, action_key: str = "action") -> None:
        super().__init__()
        self.expert = expert
        self.in_keys = ["observation"]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict["observation"]
        batch = obs.shape[:-1]
        first = None
        for key in ("step_count", "is_init"):
            val = tensordict.get(key, None)
            if val is not None:
                first = (val == 0) if key == "step_count" else val.bool()
                first = first.reshape(-1).cpu().numpy()
                break
        flat = obs.reshape(-1, obs.shape[-1]).detach().cpu().numpy()
        action = self.expert.act(flat, first)
        action = torch.as_tensor(action, dtype=torch.float32, device=obs.device).reshape(*batch, -1)
        tensordict.set(self.out_keys[0], action)
        return tensordict


def as_policy(expert: ScriptedExpert) -> ExpertPolicy:
    """Wrap a scripted expert as a TorchRL policy module (``observation`` → ``action``)."""
    return ExpertPolicy(expert)


__all__ = [
    "SCRIPTED",
    "summarize_episodes",
    "AntGaitExpert",
    "AntPlannerExpert",
    "ClosedLoopPushExpert",
    "ExpertPolicy",
    "HandGaitExpert",
    "HandPlannerExpert",
    "MazeExpert",
    "PhasedPushExpert",
    "ScriptedExpert",
    "as_policy",
    "evaluate_expert",
    "make_expert",
    "run_episode",
]
