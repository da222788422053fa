"""Evaluation on separate envs: the first episode of each env, with the training normaliser frozen."""
from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from edail_trl.normalization import StableVecNorm

from .build import EVAL_SEED_OFFSET
from .config import Config
from .devices import acting_policy


def first_episodes(policy: TensorDictModuleBase, env: EnvBase, *, deterministic: bool = False,
                   max_steps: int = 2000) -> Iterator[tuple[TensorDictBase, torch.Tensor]]:
    """Step every env of the (batched) ``env`` from a reset until each has ended its first episode.

    Yields, per step, the step's tensordict (the state acted in at its root, the outcome under ``"next"``) and
    a bool mask ``[n]`` of the envs whose first episode ends at this step. Envs that have already finished keep
    stepping (a batched env steps all its members) until the last one is done or ``max_steps`` is reached.
    Actions are the policy's samples, or its mean with ``deterministic``.
    """
    n = max(1, env.batch_size.numel())
    finished = torch.zeros(n, dtype=torch.bool)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    # no context is held across a yield: a caller that stops early is left in its own grad/exploration mode
    with torch.no_grad():
        td = env.reset()
    for _ in range(max_steps):
        with torch.no_grad(), set_exploration_type(mode):
            td, td_next = env.step_and_maybe_reset(policy(td))
        new = td["next", "done"].reshape(n) & ~finished
        yield td, new
        finished |= new
        if finished.all():
            return
        td = td_next


def evaluate(policy: TensorDictModuleBase, env: EnvBase, *, deterministic: bool = False,
             max_steps: int = 2000) -> dict[str, float]:
    """Run every env of the (batched) ``env`` to the end of its first episode (:func:`first_episodes`).

    Returns ``success_rate`` (the ``("next","success")`` flag at the episode's last step), ``return`` (the env
    reward summed by ``RewardSum``) and ``episode_length``, each averaged over ``env.batch_size`` episodes.
    """
    n = max(1, env.batch_size.numel())
    success, returns, lengths = torch.zeros(n), torch.zeros(n), torch.zeros(n)
    for td, new in first_episodes(policy, env, deterministic=deterministic, max_steps=max_steps):
        if new.any():
            nxt = td["next"]
            success[new] = nxt["success"].reshape(n)[new].float()
            returns[new] = nxt["episode_reward"].reshape(n)[new]
            lengths[new] = nxt["step_count"].reshape(n)[new].float()
    return {"success_rate": success.mean().item(), "return": returns.mean().item(),
            "episode_length": lengths.mean().item()}


def evaluate_now(cfg: Config, actor: Any, eval_env: TransformedEnv, eval_vecnorm: StableVecNorm,
                 vecnorm: StableVecNorm, frames: int) -> dict[str, float]:
    """``eval/success_rate``, ``eval/return``, ``eval/episode_length`` of ``actor`` at ``frames``, with a frozen
    snapshot of the training statistics. Depends only on (seed, frames, policy): it runs in a forked RNG, so
    it never shifts the training stream, and a resumed run evaluates exactly as the uninterrupted one."""
    eval_vecnorm.load_state_dict(copy.deepcopy(vecnorm.state_dict()))  # a snapshot: workers may be stepping
    eval_vecnorm.freeze()
    eval_env.set_seed(cfg.seed + EVAL_SEED_OFFSET + frames)
    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed + frames)
        result = evaluate(acting_policy(actor), eval_env, deterministic=cfg.run.eval_deterministic)
    return {f"eval/{k}": v for k, v in result.items()}
