"""Actor / critic factory for the PPO learner (and the RL experts).

Follows the reference PPO networks (``rl-toolkit/rlf``, see
``lipengcheng-nudt/EDAIL``'s ``rl-toolkit/rlf/rl/model.py`` and ``distributions.py``):

* separate actor and critic MLPs, ``num_layers`` hidden layers of width ``hidden``, tanh;
* orthogonal init, gain √2 for hidden layers, bias 0;
* action-mean head gain 1, critic head gain √2;
* state-independent log-std parameter initialised to ``log_std_init`` (0 → std 1);
* a plain (untanh'd) diagonal Gaussian: the actor samples raw actions and the env clips.
  The raw sample is what is stored under ``"action"`` (the discriminator sees it too).

``ProbabilisticActor`` is built with ``safe=False`` (the default), so a sampled action
outside the action spec's bounds is *not* projected; TorchRL's ``GymEnv`` does not check
action bounds either and MuJoCo clamps ``ctrl`` to ``ctrlrange``.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> actor, critic = make_actor_critic(11, 3)
    >>> td = TensorDict(observation=torch.zeros(5, 11), batch_size=[5])
    >>> actor(td)["action"].shape, td["action_log_prob"].shape
    (torch.Size([5, 3]), torch.Size([5]))
    >>> critic(td)["state_value"].shape
    torch.Size([5, 1])
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

from edail_trl.nets import MLP

__all__ = ["GaussianPolicyNet", "make_actor_critic"]


def _ortho(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain=gain)
    nn.init.zeros_(layer.bias)
    return layer


def _trunk(in_dim: int, hidden: int | Sequence[int], num_layers: int, activation: type[nn.Module]) -> MLP:
    """The hidden trunk of the actor and critic: ``num_layers`` × (Linear → activation), orthogonal √2."""
    return MLP(in_dim, None, hidden=hidden, depth=num_layers, activation=activation,
               init=lambda layer: _ortho(layer, math.sqrt(2.0)))


class GaussianPolicyNet(nn.Module):
    """obs → (loc, scale) with a state-independent log-std parameter.

    >>> net = GaussianPolicyNet(4, 2, hidden=8)
    >>> loc, scale = net(torch.zeros(3, 4))
    >>> loc.shape, scale.shape, float(scale[0, 0].detach())
    (torch.Size([3, 2]), torch.Size([3, 2]), 1.0)
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        hidden: int | Sequence[int] = 64,
        num_layers: int = 2,
        activation: type[nn.Module] = nn.Tanh,
        log_std_init: float = 0.0,
        mean_gain: float = 1.0,
    ) -> None:
        super().__init__()
        self.body = _trunk(obs_dim, hidden, num_layers, activation)
        width = self.body[-2].out_features if len(self.body) else obs_dim
        self.mean = _ortho(nn.Linear(width, act_dim), mean_gain)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(self.body(obs))
        scale = self.log_std.exp().expand_as(loc)
        return loc, scale


class ValueNet(nn.Module):
    """obs → V(obs) of shape ``[*B, 1]`` (critic head gain √2 as the reference)."""

    def __init__(
        self,
        obs_dim: int,
        *,
        hidden: int | Sequence[int] = 64,
        num_layers: int = 2,
        activation: type[nn.Module] = nn.Tanh,
        value_gain: float = math.sqrt(2.0),
    ) -> None:
        super().__init__()
        self.body = _trunk(obs_dim, hidden, num_layers, activation)
        width = self.body[-2].out_features if len(self.body) else obs_dim
        self.head = _ortho(nn.Linear(width, 1), value_gain)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(obs))


def make_actor_critic(
    obs_dim: int,
    act_dim: int,
    *,
    hidden: int | Sequence[int] = 64,
    num_layers: int = 2,
    activation: type[nn.Module] = nn.Tanh,
    log_std_init: float = 0.0,
    mean_gain: float = 1.0,
    value_gain: float = math.sqrt(2.0),
    action_spec=None,
    observation_key: NestedKey = "observation",
    default_interaction_type: InteractionType = InteractionType.RANDOM,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Build the PPO actor (``ProbabilisticActor``, ``IndependentNormal``) and critic (``ValueOperator``).

    The actor reads ``observation_key`` and writes ``loc``, ``scale``, ``action`` and
    ``action_log_prob`` (summed over action dims, shape ``[*B]``). Its default interaction
    type is RANDOM (sampling); under ``set_exploration_type(ExplorationType.DETERMINISTIC)``
    it returns the mean (``default_interaction_type=InteractionType.DETERMINISTIC`` makes that its default
    outside any such context). The critic writes ``state_value`` ``[*B, 1]``.

    >>> actor, critic = make_actor_critic(3, 1, hidden=16)
    >>> actor.out_keys
    ['loc', 'scale', 'action', 'action_log_prob']
    """
    net = GaussianPolicyNet(
        obs_dim,
        act_dim,
        hidden=hidden,
        num_layers=num_layers,
        activation=activation,
        log_std_init=log_std_init,
        mean_gain=mean_gain,
    )
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=IndependentNormal,
        distribution_kwargs={"tanh_loc": False},
        return_log_prob=True,
        default_interaction_type=default_interaction_type,
        safe=False,
    )
    critic = ValueOperator(
        ValueNet(obs_dim, hidden=hidden, num_layers=num_layers, activation=activation, value_gain=value_gain),
        in_keys=[observation_key],
    )
    return actor, critic
