"""Task registry and ``make_env``: the EDAIL paper's tasks as TorchRL envs.

Every task is a gymnasium env (flat float32 observation, ``info["success"]``, time limit included) built
by ``make_gym_env`` of its module, wrapped by :func:`make_env` as a TorchRL env with the keys of
docs/CONTRACTS.md. Task modules are imported lazily, inside the factory, so one missing or broken task
module never breaks the others and spawned workers import only what they build.

Example:
    >>> import torch
    >>> from edail_trl.envs import TASKS, make_env
    >>> "fetchpush" in TASKS
    True
    >>> env = make_env("maze2d", num_envs=2, seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "success"].shape, td["observation"].dtype
    (torch.Size([2, 3, 1]), torch.float32)
    >>> env.close()
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import torch
from torchrl.envs import EnvBase


def _skip_gymnasium_robotics_notice() -> None:
    """gymnasium-robotics prints a notice on stderr at import about its Adroit envs' rewards, which no task here
    uses; drop that one entry of its notification table before any task module imports it."""
    try:
        import farama_notifications
    except ImportError:
        return
    farama_notifications.notifications.pop("gymnasium_robotics", None)


_skip_gymnasium_robotics_notice()

from edail_trl.envs._torchrl import picklable_factory, wrap_gym  # noqa: E402
from edail_trl.envs._wrappers import FiniteObservationGuard  # noqa: E402
from edail_trl.errors import InputError  # noqa: E402


@dataclass(frozen=True)
class TaskSpec:
    """How to build one task: ``module.make_gym_env(**kwargs, init_noise=..., **options)``.

    ``admissible`` names a function of ``module`` that maps raw observations ``[..., F]`` to a bool
    ``[...]``: the states an expert demonstration can be in (e.g. FetchPush: the block on the table). Empty:
    the task has no such rule. See :func:`admissible_rule`.
    """

    module: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    end_on_success: bool = True
    description: str = ""
    admissible: str = ""


_REGISTRY: dict[str, TaskSpec] = {
    "fetchpush": TaskSpec(
        "edail_trl.envs.fetch_push",
        {"variant": "drail"},
        True,
        "DRAIL FetchPush protocol: 16-d obs, 3-d action, 60 steps, ends at first success",
        admissible="block_on_table",
    ),
    "fetchpush-v4": TaskSpec(
        "edail_trl.envs.fetch_push",
        {"variant": "v4"},
        False,
        "gymnasium-robotics FetchPush-v4: 28-d obs, 4-d action, 50 steps, sticky success",
        admissible="block_on_table",
    ),
    "maze2d": TaskSpec(
        "edail_trl.envs.maze",
        {},
        True,
        "PointMaze_Medium-v3 episodic: 6-d obs, 2-d action, 400 steps, ends on success",
    ),
    "hopper": TaskSpec("edail_trl.envs.locomotion", {"robot": "hopper"}, False, "Hopper-v5, 1000 steps"),
    "walker": TaskSpec("edail_trl.envs.locomotion", {"robot": "walker"}, False, "Walker2d-v5, 1000 steps"),
    "handrotate": TaskSpec(
        "edail_trl.envs.hand_rotate", {}, True, "DRAIL HandRotate (block z-rotation), ends on success"
    ),
    "antreach": TaskSpec("edail_trl.envs.ant_reach", {}, False, "goal_prox AntGoal: reach 5 m, 50 steps"),
}

TASKS: tuple[str, ...] = tuple(_REGISTRY)


def task_spec(task: str) -> TaskSpec:
    """The :class:`TaskSpec` of ``task``; ``ValueError`` listing the valid names otherwise."""
    try:
        return _REGISTRY[task]
    except (KeyError, TypeError):
        raise InputError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}") from None


def admissible_rule(task: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The ``admissible`` rule of ``task`` (raw observations ``[..., F]`` -> bool ``[...]``).

    >>> import torch
    >>> rule = admissible_rule("fetchpush")
    >>> rule(torch.zeros(2, 16)).tolist()   # block height 0: fallen off the table
    [False, False]

    Raises:
        ValueError: the task has no such rule.
    """
    spec = task_spec(task)
    if not spec.admissible:
        with_rule = [name for name, s in _REGISTRY.items() if s.admissible]
        raise InputError(f"task {task!r} has no admissible-state rule; tasks with one: {', '.join(with_rule)}")
    return getattr(importlib.import_module(spec.module), spec.admissible)


def make_gym_env(task: str, *, init_noise: float = 0.0, **options) -> gym.Env:
    """The gymnasium env of ``task`` (flat float32 observation, ``info["success"]``, time limit).

    Module-level so that ``functools.partial(make_gym_env, task=...)`` pickles into vector-env workers.
    """
    spec = task_spec(task)
    module = importlib.import_module(spec.module)  # lazy: hand_rotate / ant_reach may not exist yet
    return FiniteObservationGuard(module.make_gym_env(init_noise=init_noise, **spec.kwargs, **options))


def make_env(
    task: str,
    *,
    num_envs: int = 1,
    seed: int | None = None,
    init_noise: float = 0.0,
    device: str | torch.device = "cpu",
    vectorization: str = "sync",
    **options,
) -> EnvBase:
    """``task`` as a TorchRL env with the keys of docs/CONTRACTS.md.

    Args:
        task: one of :data:`TASKS`.
        num_envs: 1 gives an unbatched env; ``N > 1`` a gymnasium vector env with batch ``[N]``.
        seed: seeds sub-env ``i`` with ``seed + i``; None leaves the envs unseeded.
        init_noise: uniform noise on the initial state (the paper's 0.01/0.03/0.05 ablation).
        device: device of the output tensordicts.
        vectorization: ``"sync"`` (all sub-envs in this process; fastest on few cores) or ``"async"``
            (one process per sub-env).
        **options: task options forwarded to the task's ``make_gym_env`` (e.g. ``noise_ratio``,
            ``max_episode_steps``, ``end_on_success``).

    Output keys: ``observation`` (float32), ``action``, ``step_count``, ``("next", "reward")``,
    ``("next", "success")`` (bool ``[*B, 1]``), ``("next", "episode_reward")``, ``("next", "terminated")``
    (success for end-on-success tasks, falling for locomotion), ``("next", "truncated")`` (time limit).
    """
    task_spec(task)
    factory = picklable_factory(make_gym_env, task=task, init_noise=init_noise, **options)
    return wrap_gym(factory, num_envs=num_envs, seed=seed, device=device, vectorization=vectorization)


__all__ = ["TASKS", "TaskSpec", "admissible_rule", "make_env", "make_gym_env", "task_spec"]
