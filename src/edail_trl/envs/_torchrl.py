"""Wrapping a task's gymnasium env as a TorchRL env (single or vectorised).

Why not ``GymEnv(id, num_envs=N)``: in torchrl 0.14 it builds an ``AsyncVectorEnv`` with gymnasium 1.x's
default ``AutoresetMode.NEXT_STEP``. TorchRL's ``VecGymEnvTransform`` expects the old same-step
``final_obs`` protocol: with NEXT_STEP every terminal ``("next", "observation")`` comes out zero-filled
and the step after every done is a bogus transition (gymnasium ignores the action and resets; reward 0).
Measured with ``Hopper-v5``; see docs/tasks.md. We build the vector env ourselves with
``AutoresetMode.DISABLED``: TorchRL then resets finished sub-envs explicitly through
``options={"reset_mask": ...}``, exactly like its own batched envs, and the terminal observation, reward
and ``info["success"]`` of the last step are the real ones.

``info["success"]`` is read by a ``default_info_dict_reader`` with an explicit bool spec of shape
``[*B, 1]``: the task wrappers return it as a ``(1,)`` bool array, which the vector env stacks to ``(N, 1)``.
"""

from __future__ import annotations

from functools import partial
from typing import Callable

import gymnasium as gym
import torch
from torchrl.data import Categorical, Composite
from torchrl.envs import Compose, EnvBase, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.gym_like import default_info_dict_reader
from torchrl.envs.libs.gym import GymWrapper

VECTORIZATIONS = ("sync", "async")


def success_reader(batch_size: torch.Size) -> default_info_dict_reader:
    """Info reader writing ``info["success"]`` as a bool ``[*batch_size, 1]`` entry named ``success``."""
    spec = Composite(
        success=Categorical(2, shape=(*batch_size, 1), dtype=torch.bool),
        shape=batch_size,
    )
    return default_info_dict_reader(["success"], spec=spec)


def build_vector_env(factory: Callable[[], gym.Env], num_envs: int, vectorization: str) -> gym.vector.VectorEnv:
    """A gymnasium vector env of ``num_envs`` copies with auto-reset disabled (TorchRL resets sub-envs).

    ``factory`` must be picklable for ``"async"`` (a ``functools.partial`` of a module-level function):
    each worker process rebuilds the env from it, which also re-registers our gymnasium ids there.
    """
    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {VECTORIZATIONS}, got {vectorization!r}")
    cls = gym.vector.SyncVectorEnv if vectorization == "sync" else gym.vector.AsyncVectorEnv
    return cls([factory] * num_envs, autoreset_mode=gym.vector.AutoresetMode.DISABLED)


def wrap_gym(
    factory: Callable[[], gym.Env],
    *,
    num_envs: int = 1,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    vectorization: str = "sync",
) -> EnvBase:
    """TorchRL env over ``factory()``: keys ``observation``, ``action``, ``("next", "reward"/"success"/
    "terminated"/"truncated"/"done"/"episode_reward")`` and ``step_count``.

    ``num_envs == 1`` wraps the plain env (no batch dimension); ``num_envs > 1`` a vector env (batch
    ``[num_envs]``). ``seed`` seeds sub-env ``i`` with ``seed + i`` (gymnasium's vector-env convention).
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    gym_env = factory() if num_envs == 1 else build_vector_env(factory, num_envs, vectorization)
    base = GymWrapper(gym_env, device=device)
    base.set_info_dict_reader(success_reader(base.batch_size))
    env = TransformedEnv(base, Compose(StepCounter(), RewardSum()))
    if seed is not None:
        env.set_seed(seed)
    return env


def picklable_factory(fn: Callable[..., gym.Env], **kwargs) -> Callable[[], gym.Env]:
    """``functools.partial(fn, **kwargs)``: picklable when ``fn`` is a module-level function."""
    return partial(fn, **kwargs)
