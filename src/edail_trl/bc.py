"""Behaviour cloning (the paper's BC baseline, Sec. IV-B) as a TorchRL ``LossModule``.

:class:`BCLoss` fits a stochastic actor (a ``ProbabilisticActor``, e.g. from
:func:`edail_trl.policies.make_actor_critic`) to expert ``(observation, action)`` pairs, by the negative
log-likelihood of the expert action (default) or the squared error of the distribution's mean. There is no
training loop here: the loop is five lines (below), and the env is only used to evaluate the result.

Observations: the actor reads whatever ``observation`` holds, so normalise the expert pairs exactly as the
evaluation env will. With a fixed normaliser built from the demonstrations (the reference's
``--bc-state-norm``), :func:`demo_observation_norm` gives an ``ObservationNorm`` usable both on the expert
TensorDict and appended to the evaluation env.

Example (the whole training loop):
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from edail_trl.policies import make_actor_critic
    >>> _ = torch.manual_seed(0)
    >>> obs = torch.randn(512, 3)
    >>> expert = TensorDict(observation=obs, action=obs[:, :2].tanh(), batch_size=[512])
    >>> actor, _ = make_actor_critic(3, 2, hidden=32)
    >>> loss_fn = BCLoss(actor)
    >>> optim = torch.optim.Adam(loss_fn.parameters(), lr=3e-3)
    >>> for step in range(300):
    ...     out = loss_fn(expert[torch.randint(512, (128,))])
    ...     optim.zero_grad()
    ...     out["loss_bc"].backward()
    ...     optim.step()
    >>> bool(loss_fn(expert)["mse"] < 0.01)
    True
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import ObservationNorm
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import LossModule

__all__ = ["BCLoss", "demo_observation_norm"]


class BCLoss(LossModule):
    """Behaviour-cloning loss for a Gaussian ``ProbabilisticActor``.

    ``loss_type="nll"`` (default): ``loss_bc = mean_batch(-log pi(a_expert | s))``, the log-probability summed
    over action dims; the state-independent std is learned with the mean. ``loss_type="mse"``:
    ``loss_bc = mean((mean(pi(. | s)) - a_expert) ** 2)`` over batch and action dims, what the reference's BC
    does with a deterministic policy (``rlf`` ``compute_ac_loss``); the std then keeps its initial value.

    The input TensorDict is not modified (the actor runs on a ``select`` of its ``in_keys``).

    Args:
        actor_network: a ``ProbabilisticActor`` whose ``get_dist`` gives the action distribution.

    Keyword Args:
        loss_type: ``"nll"`` or ``"mse"``. Default ``"nll"``.

    Input: a TensorDict with the actor's ``in_keys`` (default ``"observation"``) and the expert ``"action"``
    (key via :meth:`set_keys`).

    Output: ``loss_bc`` and detached metrics ``nll``, ``mse`` (both always computed) and ``policy_std`` (mean
    std of the distribution).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from edail_trl.policies import make_actor_critic
        >>> actor, _ = make_actor_critic(3, 2, hidden=8)
        >>> td = TensorDict(observation=torch.randn(4, 3), action=torch.zeros(4, 2), batch_size=[4])
        >>> out = BCLoss(actor)(td)
        >>> sorted(out.keys())
        ['loss_bc', 'mse', 'nll', 'policy_std']
        >>> out["loss_bc"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the input.

        Attributes:
            action: the expert action. Default ``"action"``.
        """

        action: NestedKey = "action"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network: ProbabilisticActor, *, loss_type: Literal["nll", "mse"] = "nll") -> None:
        super().__init__()
        if loss_type not in ("nll", "mse"):
            raise ValueError(f"loss_type must be 'nll' or 'mse', got {loss_type!r}.")
        if not hasattr(actor_network, "get_dist"):
            raise TypeError(f"BCLoss needs a ProbabilisticActor (with get_dist), got {type(actor_network).__name__}.")
        self.actor_network = actor_network
        self.loss_type = loss_type

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self) -> list[NestedKey]:
        return [*self.actor_network.in_keys, self.tensor_keys.action]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_bc", "nll", "mse", "policy_std"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.tensor_keys.action, None)
        if action is None:
            raise KeyError(f"BCLoss: the input has no expert action {self.tensor_keys.action!r}.")
        missing = [k for k in self.actor_network.in_keys if k not in tensordict.keys(True, True)]
        if missing:
            raise KeyError(f"BCLoss: the input lacks the actor's in_keys {missing}.")
        # a select is a new TensorDict: the actor's loc/scale outputs do not leak into the caller's data
        dist = self.actor_network.get_dist(tensordict.select(*self.actor_network.in_keys))
        log_prob = dist.log_prob(action)
        if log_prob.shape != action.shape[:-1]:  # a non-Independent distribution: sum over action dims
            log_prob = log_prob.sum(-1)
        nll = -log_prob.mean()
        mse = (dist.mean - action).pow(2).mean()
        return TensorDict(
            loss_bc=nll if self.loss_type == "nll" else mse,
            nll=nll.detach(), mse=mse.detach(), policy_std=dist.stddev.detach().mean(),
        )


def demo_observation_norm(
    demos: TensorDictBase, *, in_key: NestedKey = "observation", eps: float = 1e-8
) -> ObservationNorm:
    """A fixed ``ObservationNorm`` ``(x - mean) / std`` with the demonstrations' statistics.

    Normalises the expert TensorDict (``norm(demos)`` writes ``in_key`` in place) and, appended to a
    ``TransformedEnv``, the evaluation env, so BC's policy sees one convention in training and evaluation
    (``std`` is clamped at ``eps``: constant dimensions map to 0, not NaN).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> demos = TensorDict(observation=torch.tensor([[0.0, 5.0], [2.0, 5.0]]), batch_size=[2])
        >>> demo_observation_norm(demos)(demos.clone())["observation"]
        tensor([[-1.,  0.],
                [ 1.,  0.]])
    """
    obs = demos.get(in_key).reshape(-1, demos.get(in_key).shape[-1]).float()
    loc, scale = obs.mean(0), obs.std(0, unbiased=False).clamp_min(eps)
    return ObservationNorm(loc=loc, scale=scale, in_keys=[in_key], standard_normal=True)
