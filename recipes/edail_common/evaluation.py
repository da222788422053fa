"""Evaluation on separate envs: the first episode of each env, with the training normaliser frozen."""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type


@torch.no_grad()
def evaluate(policy: TensorDictModuleBase, env: EnvBase, *, deterministic: bool = False,
             max_steps: int = 2000) -> dict[str, float]:
    """Run every env of the (batched) ``env`` to the end of its first episode.

    Returns ``success_rate`` (the ``("next","success")`` flag at the episode's last step), ``return`` (the env
    reward summed by ``RewardSum``) and ``episode_length``, each averaged over ``env.batch_size`` episodes.
    """
    n = max(1, env.batch_size.numel())
    finished = torch.zeros(n, dtype=torch.bool)
    success = torch.zeros(n)
    returns = torch.zeros(n)
    lengths = torch.zeros(n)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    td = env.reset()
    with set_exploration_type(mode):
        for _ in range(max_steps):
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            nxt = td["next"]
            done = nxt["done"].reshape(n)
            new = done & ~finished
            if new.any():
                success[new] = nxt["success"].reshape(n)[new].float()
                returns[new] = nxt["episode_reward"].reshape(n)[new]
                lengths[new] = nxt["step_count"].reshape(n)[new].float()
                finished |= new
            if finished.all():
                break
            td = td_next
    return {"success_rate": success.mean().item(), "return": returns.mean().item(),
            "episode_length": lengths.mean().item()}
