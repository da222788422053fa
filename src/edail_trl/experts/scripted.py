"""Scripted experts on the flat observations of our envs (numpy in, numpy out).

- :class:`PhasedPushExpert`: behaviour port of goal_prox's open-loop FetchPush demo generator
  (``goal_prox/envs/fetch/fetch_push_dems.py``), the generator of the paper's FetchPush data.
- :class:`ClosedLoopPushExpert`: a smooth closed-loop FetchPush controller that also
  handles ``FetchPush-v4``'s goals in every direction.
- :class:`MazeExpert`: BFS waypoints through the maze grid + PD control (D4RL gains).

All experts are batched and stateful: ``expert.act(obs, first)`` takes ``obs`` ``[B, D]`` (or ``[D]``) and
``first`` ``[B]`` bool marking the envs whose episode starts at this observation (their internal state is
reset). Observation layouts: FetchPush ``[grip 0:3, object 3:6, object − grip 6:9, ..., goal −3:]``;
Maze ``[x, y, vx, vy, gx, gy]``.

Example:
    >>> from edail_trl.envs import make_gym_env
    >>> from edail_trl.experts.scripted import PhasedPushExpert
    >>> from edail_trl.experts import run_episode
    >>> ep = run_episode(make_gym_env("fetchpush"), PhasedPushExpert(), seed=0)
    >>> bool(ep["success"]), ep["action"].shape[1]
    (True, 3)
"""

from __future__ import annotations

from collections import deque

import numpy as np


class ScriptedExpert:
    """Base class: batches observations, keeps per-env state, resets it where ``first`` is True."""

    action_dim: int

    def __init__(self) -> None:
        self._state: list[dict] = []

    def reset(self) -> None:
        """Forget every env's episode state."""
        self._state = []

    def act(self, obs: np.ndarray, first: np.ndarray | bool | None = None) -> np.ndarray:
        """Actions for ``obs`` (``[B, D]`` or ``[D]``); ``first`` marks episode starts (default: none,
        except for envs never seen before)."""
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        obs2 = obs[None] if single else obs
        n = obs2.shape[0]
        first_arr = np.zeros(n, dtype=bool) if first is None else np.broadcast_to(np.asarray(first, bool), (n,))
        if len(self._state) != n:
            self._state = [{} for _ in range(n)]
            first_arr = np.ones(n, dtype=bool)
        out = np.empty((n, self.action_dim), dtype=np.float64)
        for i in range(n):
            if first_arr[i]:
                self._state[i] = self._init_state(obs2[i])
            out[i] = self._act_one(obs2[i], self._state[i])
        return out[0] if single else out

    __call__ = act

    def _init_state(self, obs: np.ndarray) -> dict:
        return {}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        raise NotImplementedError


class PhasedPushExpert(ScriptedExpert):
    """Port of goal_prox's ``goToGoal`` (the paper's FetchPush demos), step for step.

    Phases, each a proportional move with action = 6 · (target − gripper), **unclipped** (the env clips):
    rise to start + 0.08 m; go to 0.10 m behind the block on the goal→block line at +0.08 m;
    lower 0.08 m; push toward the goal (action = 6 · (goal − gripper), never stops). A phase ends
    once the previous step's offset was < 5 mm, which reproduces the original ``while`` loop's one-step lag.

    Args:
        action_dim: 3 for ``fetchpush``; 4 appends a gripper command of 0 (``fetchpush-v4``).
    """

    HEIGHT = 0.08
    GAIN = 6.0
    TOL = 0.005
    BEHIND = 0.1

    def __init__(self, action_dim: int = 3) -> None:
        super().__init__()
        self.action_dim = action_dim

    def _offset(self, obs: np.ndarray, state: dict) -> np.ndarray:
        grip, obj, rel, goal = obs[0:3], obs[3:6], obs[6:9], obs[-3:]
        phase = state["phase"]
        if phase == 1:  # compute_behind_pos: 3-d direction, as in the original
            to_goal = goal - obj
            to_goal = to_goal / np.linalg.norm(to_goal) * self.BEHIND
            offset = rel - to_goal
            offset[2] += self.HEIGHT
            return offset
        if phase == 3:  # compute_push_pos
            return goal - grip
        return state["target"] - grip  # phases 0 and 2: compute_target_pos

    def _init_state(self, obs: np.ndarray) -> dict:
        target = obs[0:3] + np.array([0.0, 0.0, self.HEIGHT])
        return {"phase": 0, "target": target, "last": target - obs[0:3]}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        while state["phase"] < 3 and np.linalg.norm(state["last"]) < self.TOL:
            state["phase"] += 1
            if state["phase"] == 2:
                state["target"] = obs[0:3] - np.array([0.0, 0.0, self.HEIGHT])
            state["last"] = self._offset(obs, state)
        offset = self._offset(obs, state)
        state["last"] = offset
        action = np.zeros(self.action_dim)
        action[:3] = self.GAIN * offset
        return action


class ClosedLoopPushExpert(ScriptedExpert):
    """Closed-loop FetchPush controller (docs/experts.md, "v4").

    Approach a pre-push point 6 cm behind the block on the goal→block line at a safe height (block + 12 cm),
    descend, push along the line with cross-track correction, slow down near the goal, hold (zero action)
    once the block is within 1.5 cm of the goal (hysteresis to 4 cm). Actions are clipped to [−1, 1].

    Args:
        action_dim: 3 for ``fetchpush``; 4 appends a gripper command of −1 (``fetchpush-v4``).
    """

    LIFT = 0.12
    PRE = 0.06
    GAIN = 10.0

    def __init__(self, action_dim: int = 3) -> None:
        super().__init__()
        self.action_dim = action_dim

    def _init_state(self, obs: np.ndarray) -> dict:
        return {"mode": "approach"}

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        g, b, goal = obs[0:3], obs[3:6], obs[-3:]
        to_goal = goal[:2] - b[:2]
        dist = float(np.linalg.norm(to_goal))
        d = to_goal / max(dist, 1e-6)
        n = np.array([-d[1], d[0]])
        rel = g[:2] - b[:2]
        along, cross = float(rel @ d), float(rel @ n)
        push_z = b[2] - 0.005
        mode = state["mode"]

        if mode == "hold" and dist > 0.04:
            mode = "approach"
        elif mode != "hold" and dist < 0.015:
            mode = "hold"
        if mode == "push" and (along > -0.015 or abs(cross) > 0.03 or along < -self.PRE - 0.04):
            mode = "approach"
        if mode == "approach" and along < -self.PRE + 0.02 and abs(cross) < 0.012 and abs(g[2] - push_z) < 0.01:
            mode = "push"
        state["mode"] = mode

        cmd = np.zeros(3)
        if mode == "approach":
            pre = b[:2] - self.PRE * d
            lift_z = b[2] + self.LIFT
            if np.linalg.norm(g[:2] - pre) > 0.02:
                near_block = np.linalg.norm(g[:2] - b[:2]) < 0.08 and g[2] < b[2] + 0.6 * self.LIFT
                target = np.array([g[0], g[1], lift_z]) if near_block else np.array([pre[0], pre[1], lift_z])
            else:
                target = np.array([pre[0], pre[1], push_z])
            cmd = np.clip(self.GAIN * (target - g), -1.0, 1.0)
        elif mode == "push":
            target_xy = b[:2] + 0.05 * d - 2.0 * cross * n
            cmd_xy = self.GAIN * (target_xy - g[:2])
            speed = float(np.clip(dist / 0.05, 0.3, 1.0))
            norm = float(np.linalg.norm(cmd_xy))
            if norm > speed:
                cmd_xy = cmd_xy * (speed / norm)
            cmd[:2] = cmd_xy
            cmd[2] = np.clip(self.GAIN * (push_z - g[2]), -1.0, 1.0)
        action = np.zeros(self.action_dim)
        action[:3] = cmd
        if self.action_dim == 4:
            action[3] = -1.0
        return action


class MazeExpert(ScriptedExpert):
    """BFS over the maze's free cells + PD to the next waypoint: a = clip(10·(wp − pos) − 1·vel, −1, 1).

    Waypoints are the centres of the path's corner cells (straight runs collapsed), then the exact goal;
    a waypoint is dropped once within 0.35 of the agent; the path is replanned when the agent's or the goal's
    cell changes.

    Args:
        maze_map: gymnasium-robotics map (rows of 1 = wall); default ``MEDIUM_MAZE``.
        scaling: the maze's ``maze_size_scaling`` (1.0 for PointMaze).
    """

    action_dim = 2
    KP, KD, DROP = 10.0, 1.0, 0.35

    def __init__(self, maze_map: list[list] | None = None, scaling: float = 1.0) -> None:
        super().__init__()
        if maze_map is None:
            from gymnasium_robotics.envs.maze.maps import MEDIUM_MAZE

            maze_map = MEDIUM_MAZE
        self.free = np.array([[cell != 1 for cell in row] for row in maze_map], dtype=bool)
        self.scaling = float(scaling)
        rows, cols = self.free.shape
        self.x_center = cols / 2 * self.scaling
        self.y_center = rows / 2 * self.scaling

    def cell(self, xy: np.ndarray) -> tuple[int, int]:
        """(row, col) of a point (gymnasium-robotics ``cell_xy_to_rowcol``)."""
        return (
            int(np.floor((self.y_center - xy[1]) / self.scaling)),
            int(np.floor((xy[0] + self.x_center) / self.scaling)),
        )

    def centre(self, rc: tuple[int, int]) -> np.ndarray:
        """Centre of cell (row, col) (gymnasium-robotics ``cell_rowcol_to_xy``)."""
        return np.array(
            [(rc[1] + 0.5) * self.scaling - self.x_center, self.y_center - (rc[0] + 0.5) * self.scaling]
        )

    def bfs(self, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
        """Shortest 4-connected path of free cells from ``start`` to ``goal`` (both included)."""
        prev: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
        queue = deque([start])
        while queue:
            cur = queue.popleft()
            if cur == goal:
                break
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                nxt = (cur[0] + dr, cur[1] + dc)
                if (
                    0 <= nxt[0] < self.free.shape[0]
                    and 0 <= nxt[1] < self.free.shape[1]
                    and self.free[nxt]
                    and nxt not in prev
                ):
                    prev[nxt] = cur
                    queue.append(nxt)
        if goal not in prev:
            return [start, goal]  # unreachable (should not happen): head straight for the goal
        path = [goal]
        while prev[path[-1]] is not None:
            path.append(prev[path[-1]])
        return path[::-1]

    def _plan(self, pos: np.ndarray, goal: np.ndarray, state: dict) -> None:
        start, end = self.cell(pos), self.cell(goal)
        path = self.bfs(start, end)
        waypoints = []
        for i in range(1, len(path) - 1):
            before = (path[i][0] - path[i - 1][0], path[i][1] - path[i - 1][1])
            after = (path[i + 1][0] - path[i][0], path[i + 1][1] - path[i][1])
            if before != after:
                waypoints.append(self.centre(path[i]))
        waypoints.append(goal.copy())
        state.update(cells=(start, end), waypoints=waypoints)

    def _act_one(self, obs: np.ndarray, state: dict) -> np.ndarray:
        pos, vel, goal = obs[0:2], obs[2:4], obs[4:6]
        if state.get("cells") != (self.cell(pos), self.cell(goal)):
            self._plan(pos, goal, state)
        wps = state["waypoints"]
        while len(wps) > 1 and np.linalg.norm(wps[0] - pos) < self.DROP:
            wps.pop(0)
        return np.clip(self.KP * (wps[0] - pos) - self.KD * vel, -1.0, 1.0)
