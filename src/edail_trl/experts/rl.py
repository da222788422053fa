"""PPO (RL) experts for the locomotion tasks: file format, loading, demo roll-outs.

An expert file is a plain ``torch.save`` dict that loads with ``torch.load(weights_only=True)``
(no pickled code):

* ``format``: ``"edail_trl.rl_expert/1"``;
* ``actor``: state_dict of :class:`edail_trl.policies.GaussianPolicyNet`;
* ``arch``: ``obs_dim``, ``act_dim``, ``hidden``, ``num_layers``, ``activation`` (``"tanh"``);
* ``obs_loc``, ``obs_scale`` (float32 tensors) and ``obs_clip`` (float): the frozen observation
  normaliser of training (``VecNormV2`` statistics), applied as ``clip((obs - loc) / scale, ±clip)``;
* ``action_low``, ``action_high``: the env's action bounds (the expert's action is clipped to them);
* ``metadata``: ``task``, ``env_id``, ``frames``, ``eval_return``, ``eval_return_std``, ``seed``,
  ``command`` …

:func:`load_rl_expert` returns a ``TensorDictModule`` mapping the **raw** ``"observation"`` to a
deterministic ``"action"`` (the Gaussian mean, clipped to the bounds, i.e. the action the env executes).

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from edail_trl.policies import GaussianPolicyNet
    >>> net = GaussianPolicyNet(11, 3)
    >>> state = expert_state(net, obs_loc=torch.zeros(11), obs_scale=torch.ones(11),
    ...                      action_low=-torch.ones(3), action_high=torch.ones(3), metadata={"task": "hopper"})
    >>> path = tempfile.mktemp(suffix=".pt"); torch.save(state, path)
    >>> expert = load_rl_expert(path)
    >>> expert(TensorDict(observation=torch.zeros(4, 11), batch_size=[4]))["action"].shape
    torch.Size([4, 3])
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

from edail_trl.errors import InputError, run_command
from edail_trl.files import load_torch_file
from edail_trl.policies import GaussianPolicyNet

__all__ = [
    "ENV_IDS",
    "EXPERT_DIR",
    "FORMAT",
    "NormalizedMeanPolicy",
    "expert_path",
    "expert_state",
    "load_rl_expert",
    "load_expert_state",
    "make_task_env",
    "make_rl_demos",
    "rollout_demos",
    "summarize_returns",
]

FORMAT = "edail_trl.rl_expert/1"
EXPERT_DIR = Path(__file__).resolve().parent.parent / "assets" / "experts"
#: gymnasium ids of the tasks with an RL expert.
ENV_IDS = {"hopper": "Hopper-v5", "walker": "Walker2d-v5"}
_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


class NormalizedMeanPolicy(nn.Module):
    """raw obs → clip(actor_mean(clip((obs - loc) / scale, ±obs_clip)), low, high)."""

    def __init__(
        self,
        net: GaussianPolicyNet,
        obs_loc: torch.Tensor,
        obs_scale: torch.Tensor,
        *,
        obs_clip: float | None = 10.0,
        action_low: torch.Tensor | None = None,
        action_high: torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("obs_loc", obs_loc.detach().float().clone())
        self.register_buffer("obs_scale", obs_scale.detach().float().clone())
        self.obs_clip = obs_clip
        self.register_buffer("action_low", None if action_low is None else action_low.detach().float().clone())
        self.register_buffer("action_high", None if action_high is None else action_high.detach().float().clone())

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs.float() - self.obs_loc) / self.obs_scale
        return x if self.obs_clip is None else x.clamp(-self.obs_clip, self.obs_clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        a = self.net.mean(self.net.body(self.normalize(obs)))
        if self.action_low is not None:
            a = torch.maximum(torch.minimum(a, self.action_high), self.action_low)
        return a


def expert_state(
    net: GaussianPolicyNet,
    *,
    obs_loc: torch.Tensor,
    obs_scale: torch.Tensor,
    obs_clip: float | None = 10.0,
    action_low: torch.Tensor | None = None,
    action_high: torch.Tensor | None = None,
    hidden: int = 64,
    num_layers: int = 2,
    activation: str = "tanh",
    metadata: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``weights_only``-safe dict saved as an expert file (see module docstring)."""
    return {
        "format": FORMAT,
        "actor": {k: v.detach().clone() for k, v in net.state_dict().items()},
        "arch": {
            "obs_dim": int(net.body[0].in_features),
            "act_dim": int(net.mean.out_features),
            "hidden": int(hidden),
            "num_layers": int(num_layers),
            "activation": activation,
        },
        "obs_loc": obs_loc.detach().float().clone(),
        "obs_scale": obs_scale.detach().float().clone(),
        "obs_clip": None if obs_clip is None else float(obs_clip),
        "action_low": None if action_low is None else action_low.detach().float().clone(),
        "action_high": None if action_high is None else action_high.detach().float().clone(),
        "metadata": dict(metadata or {}),
    }


def expert_path(task_or_path: str | os.PathLike) -> Path:
    """``"hopper"`` → ``assets/experts/hopper.pt``; an existing path is returned as is."""
    p = Path(task_or_path)
    if p.suffix == ".pt" or p.exists():
        return p
    return EXPERT_DIR / f"{task_or_path}.pt"


def load_expert_state(task_or_path: str | os.PathLike) -> dict[str, Any]:
    """Load an expert file with ``torch.load(weights_only=True)`` (refuses pickled code)."""
    path = expert_path(task_or_path)
    if not path.exists():
        raise InputError(f"no RL expert at {path} (train one with recipes/train_expert.py)")
    state = load_torch_file(path, "expert file")
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(f"{path} is not an {FORMAT} file")
    return state


def build_policy(state: dict[str, Any]) -> NormalizedMeanPolicy:
    """Rebuild the deterministic normalised-mean policy (plain ``nn.Module``) from an expert dict."""
    arch = state["arch"]
    net = GaussianPolicyNet(
        arch["obs_dim"],
        arch["act_dim"],
        hidden=arch["hidden"],
        num_layers=arch["num_layers"],
        activation=_ACTIVATIONS[arch.get("activation", "tanh")],
    )
    net.load_state_dict(state["actor"])
    policy = NormalizedMeanPolicy(
        net,
        state["obs_loc"],
        state["obs_scale"],
        obs_clip=state.get("obs_clip"),
        action_low=state.get("action_low"),
        action_high=state.get("action_high"),
    )
    return policy.eval().requires_grad_(False)


def load_rl_expert(
    task_or_path: str | os.PathLike,
    *,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDictModule:
    """Deterministic expert ``TensorDictModule``: raw ``observation`` → ``action`` (clipped mean).

    ``task_or_path`` is a task name (``"hopper"``, ``"walker"``: the shipped weights) or a file path.
    The module has the file's ``metadata`` dict attached as ``.metadata``.
    """
    state = load_expert_state(task_or_path)
    module = TensorDictModule(build_policy(state), in_keys=[observation_key], out_keys=[action_key])
    module.metadata = state.get("metadata", {})
    return module


def make_task_env(task: str, *, seed: int | None = None):
    """TorchRL env of a locomotion task with raw float32 observations and ``RewardSum``.

    Uses ``edail_trl.envs.make_env`` when that module provides it, else ``GymEnv(<id>)``.
    """
    try:
        from edail_trl.envs import make_env  # type: ignore[attr-defined]
    except ImportError:
        make_env = None
    if make_env is not None:
        try:
            return make_env(task, seed=seed)
        except (KeyError, ValueError):
            pass
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, TransformedEnv

    env = TransformedEnv(GymEnv(ENV_IDS[task]), Compose(DoubleToFloat(), RewardSum()))
    if seed is not None:
        env.set_seed(seed)
    return env


@torch.no_grad()
def rollout_demos(
    expert: TensorDictModule,
    env,
    num_pairs: int,
    seed: int | None = 0,
    *,
    max_episode_steps: int = 1000,
) -> tuple[TensorDictBase, list[float]]:
    """Roll out whole episodes of ``expert`` in ``env`` until ``num_pairs`` transitions exist.

    Returns ``(td, episode_returns)``: ``td`` is a flat TensorDict ``[num_pairs]`` with
    ``observation``, ``action``, ``("next","observation")``, ``("next","done")``,
    ``("next","terminated")``, ``("next","truncated")``, ``("next","reward")``, ``episode``;
    the last episode is cut to reach exactly ``num_pairs`` (its return is then not counted).
    ``episode_returns`` are the true env returns of the *complete* episodes.
    """
    if seed is not None:
        env.set_seed(seed)
    chunks: list[TensorDictBase] = []
    returns: list[float] = []
    total, ep = 0, 0
    keys = ["observation", "action", ("next", "observation"), ("next", "done"), ("next", "terminated"),
            ("next", "truncated"), ("next", "reward")]
    while total < num_pairs:
        td = env.rollout(max_episode_steps, expert, break_when_any_done=True)
        td = td.select(*keys, strict=False).reshape(-1)
        td.set("episode", torch.full((td.shape[0],), ep, dtype=torch.int64))
        n = td.shape[0]
        if total + n <= num_pairs:
            returns.append(float(td["next", "reward"].sum()))
        else:
            td = td[: num_pairs - total]
        chunks.append(td)
        total += td.shape[0]
        ep += 1
    return torch.cat(chunks, 0), returns


def summarize_returns(returns: list[float]) -> dict[str, float]:
    n = len(returns)
    mean = sum(returns) / max(n, 1)
    std = math.sqrt(sum((r - mean) ** 2 for r in returns) / max(n, 1))
    return {"episodes": n, "return_mean": mean, "return_std": std, "return_min": min(returns, default=0.0)}



def make_rl_demos(
    task: str,
    *,
    expert: str | os.PathLike | None = None,
    num_pairs: int = 40_000,
    seed: int = 0,
    out: str | os.PathLike | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Roll out the RL expert of ``task`` in ``make_env(task)`` and save ``num_pairs`` pairs (``edail_trl.data``).

    The stored ``action`` is the expert's clipped mean (what the env executes); ``done`` = terminated or
    truncated. Returns ``(path, stats)`` with the episode return mean ± std of the complete episodes.
    """
    from edail_trl.data import DEMO_DIR, save_demos

    module = load_rl_expert(expert if expert is not None else task)
    env = make_task_env(task, seed=seed)
    try:
        td, returns = rollout_demos(module, env, num_pairs, seed)
    finally:
        env.close()
    stats = summarize_returns(returns)
    done = td["next", "terminated"] | td["next", "truncated"]
    path = Path(out) if out is not None else DEMO_DIR / f"{task}.npz"
    meta = module.metadata
    save_demos(
        path,
        observation=td["observation"].numpy(),
        action=td["action"].numpy(),
        next_observation=td["next", "observation"].numpy(),
        done=done.reshape(-1).numpy(),
        episode=td["episode"].numpy(),
        task=task,
        expert="ppo",
        seed=seed,
        expert_eval_return=float(meta.get("eval_return", float("nan"))),
        expert_frames=int(meta.get("frames", -1)),
        return_mean=stats["return_mean"],
        return_std=stats["return_std"],
        return_episodes=stats["episodes"],
    )
    stats.update(pairs=int(td.shape[0]), path=str(path), terminated=int(td["next", "terminated"].sum()))
    return path, stats


def main(argv: list[str] | None = None) -> Path:
    """CLI: ``python -m edail_trl.experts.rl --task hopper [--pairs 40000] [--seed 0] [--expert PATH] [--out PATH]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m edail_trl.experts.rl", description="RL-expert demonstrations")
    p.add_argument("--task", required=True, choices=sorted(ENV_IDS))
    p.add_argument("--pairs", type=int, default=40_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--expert", default=None, help="expert file (default: the shipped assets/experts/<task>.pt)")
    p.add_argument("--out", default=None, help="default: assets/demos/<task>.npz")
    a = p.parse_args(argv)
    path, st = make_rl_demos(a.task, expert=a.expert, num_pairs=a.pairs, seed=a.seed, out=a.out)
    print(f"wrote {path}: {st['pairs']} pairs; {st['episodes']} complete episodes, return "
          f"{st['return_mean']:.1f} ± {st['return_std']:.1f} (min {st['return_min']:.1f}); "
          f"{st['terminated']} early terminations")
    return path


if __name__ == "__main__":
    run_command(main, prog="python -m edail_trl.experts.rl")
