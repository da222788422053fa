"""Trained policies as small standalone files: the actor and its frozen observation normaliser.

A policy file is a plain dict of tensors, numbers and strings (``torch.load(path, weights_only=True)`` reads
it, and no code is unpickled): the actor's ``state_dict``, the observation statistics it was trained with,
its architecture and free-form metadata (task, frames, seed). :func:`load_policy` rebuilds it as one
``TensorDictModule`` that reads the env's *raw* ``"observation"`` and writes ``"action"``, so a user can
evaluate or deploy a policy without the training code.

Example:
    >>> import tempfile, torch
    >>> from pathlib import Path
    >>> from tensordict import TensorDict
    >>> from edail_trl.normalization import FrozenObservationNorm
    >>> from edail_trl.policies import make_actor_critic
    >>> actor, _ = make_actor_critic(4, 2, hidden=8)
    >>> norm = FrozenObservationNorm(torch.zeros(4, dtype=torch.float64), torch.ones(4), clip=10.0)
    >>> path = Path(tempfile.mkdtemp()) / "policy.pt"
    >>> save_policy(path, actor, norm, hidden=8, task="maze2d")
    >>> policy = load_policy(path, deterministic=True)
    >>> td = policy(TensorDict(observation=torch.zeros(3, 4), batch_size=[3]))
    >>> sorted(td.keys()), td["action"].shape
    (['action', 'observation'], torch.Size([3, 2]))
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import torch
from tensordict.nn import InteractionType, TensorDictModule, TensorDictSequential
from torch import nn

from edail_trl.errors import InputError
from edail_trl.files import load_torch_file
from edail_trl.normalization import FrozenObservationNorm
from edail_trl.policies import make_actor_critic

__all__ = ["POLICY_FORMAT", "load_policy", "policy_state", "save_policy"]

POLICY_FORMAT = "edail_trl.policy/1"
_NORMALISED = "normalized_observation"  # the actor's input inside the loaded module; not written out


def policy_state(actor: nn.Module | Mapping[str, torch.Tensor], normalizer: FrozenObservationNorm, *,
                 hidden: int, num_layers: int = 2, **metadata: Any) -> dict[str, Any]:
    """The content of a policy file: ``actor`` (a :func:`~edail_trl.policies.make_actor_critic` actor ``hidden``
    wide with ``num_layers`` hidden layers, or its ``state_dict``, e.g. a checkpoint's ``"actor"``) and the
    normaliser it reads observations through. ``metadata`` (numbers, strings, None) goes under ``"metadata"``."""
    weights = actor.state_dict() if isinstance(actor, nn.Module) else actor
    state = {k: v.detach().cpu().clone() for k, v in weights.items()}
    first = "body.0.weight" if num_layers else "mean.weight"  # the layer that reads the observation
    obs_dim = next(v for k, v in state.items() if k.endswith(first)).shape[1]
    act_dim = next(v for k, v in state.items() if k.endswith("mean.weight")).shape[0]
    return {"format": POLICY_FORMAT, "actor": state, "obs_dim": int(obs_dim), "act_dim": int(act_dim),
            "hidden": int(hidden), "num_layers": int(num_layers),
            "obs_loc": normalizer.loc.detach().cpu().clone(), "obs_scale": normalizer.scale.detach().cpu().clone(),
            "obs_clip": None if normalizer.clip is None else float(normalizer.clip), "metadata": dict(metadata)}


def save_policy(path: str | Path, actor: nn.Module | Mapping[str, torch.Tensor], normalizer: FrozenObservationNorm,
                *, hidden: int, num_layers: int = 2, **metadata: Any) -> None:
    """Write :func:`policy_state` to ``path`` (a few hundred kB for a 256-wide actor)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(policy_state(actor, normalizer, hidden=hidden, num_layers=num_layers, **metadata), path)


def load_policy(path: str | Path, deterministic: bool = False) -> TensorDictSequential:
    """The policy of a file written by :func:`save_policy`, as a module ``observation -> action`` that takes
    the env's raw observations (it normalises them itself).

    Args:
        path: the policy file.
        deterministic: act with the Gaussian's mean. Default False: sample, as the reference evaluates. An
            enclosing ``set_exploration_type`` context takes precedence, as for any TorchRL actor.

    Raises:
        ValueError: the file is not a policy file of this format.
    """
    state = load_torch_file(path, "policy file")
    if not isinstance(state, dict) or state.get("format") != POLICY_FORMAT:
        raise InputError(f"{path}: not an edail_trl policy file (format {POLICY_FORMAT!r}); a training "
                         "checkpoint is exported with recipes/export_policy.py")
    interaction = InteractionType.DETERMINISTIC if deterministic else InteractionType.RANDOM
    actor, _ = make_actor_critic(state["obs_dim"], state["act_dim"], hidden=state["hidden"],
                                 num_layers=state["num_layers"], observation_key=_NORMALISED,
                                 default_interaction_type=interaction)
    actor.load_state_dict(state["actor"])
    norm = FrozenObservationNorm(state["obs_loc"], state["obs_scale"], clip=state["obs_clip"])
    policy = TensorDictSequential(TensorDictModule(norm, in_keys=["observation"], out_keys=[_NORMALISED]), actor,
                                  selected_out_keys=["action"])
    policy.metadata = state["metadata"]
    return policy.eval()
