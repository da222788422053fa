"""Discriminator training: the small loss functions of Eq. (1) / (5) and :class:`DiscriminatorLoss` (the
exploratory mask and threshold of Eq. (3)-(4) are :mod:`edail_trl.exploration`'s).

Logits everywhere (expert = 1): ``-log D = softplus(-logit)`` and ``-log(1 - D) = softplus(logit)`` are
computed by ``binary_cross_entropy_with_logits``, which is exact for saturated ``D``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.objectives import LossModule

from edail_trl.exploration import exploratory_mask

__all__ = ["bce_with_logits_positive", "bce_with_logits_negative", "gradient_penalty", "DiscriminatorLoss"]


def bce_with_logits_positive(logits: torch.Tensor) -> torch.Tensor:
    """Elementwise BCE with target 1 (expert / exploratory): ``-log D = softplus(-logit)``.

    Examples:
        >>> bce_with_logits_positive(torch.tensor([0.0]))  # -log(0.5)
        tensor([0.6931])
    """
    return F.binary_cross_entropy_with_logits(logits, torch.ones_like(logits), reduction="none")


def bce_with_logits_negative(logits: torch.Tensor) -> torch.Tensor:
    """Elementwise BCE with target 0 (negatives): ``-log(1 - D) = softplus(logit)``.

    Examples:
        >>> bce_with_logits_negative(torch.tensor([0.0]))
        tensor([0.6931])
    """
    return F.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits), reduction="none")


def gradient_penalty(
    discriminator: TensorDictModuleBase,
    expert: TensorDictBase,
    agent: TensorDictBase,
    *,
    target: float = 1.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """WGAN-GP penalty ``mean((||grad_x logit(x_mix)|| - target) ** 2)`` on interpolates.

    ``x_mix = alpha * x_expert + (1 - alpha) * x_agent`` with one ``alpha ~ U(0, 1)`` per pair, shared by all
    of the discriminator's ``in_keys``; the norm is over all input features together. The first
    ``min(n_expert, n_agent)`` rows of each (flattened) batch are paired. The gradient is taken of the
    *logit* (the reference applies it to ``D``); it is differentiable w.r.t. the discriminator parameters.

    Examples:
        >>> from tensordict import TensorDict
        >>> from edail_trl.discriminators import MLPLogitDiscriminator
        >>> disc = MLPLogitDiscriminator(1, 1, depth=0)         # logit = w . x + b
        >>> _ = disc.net[0].weight.data.copy_(torch.tensor([[3.0, 4.0]]))
        >>> td = TensorDict(observation=torch.randn(5, 1), action=torch.randn(5, 1), batch_size=[5])
        >>> gradient_penalty(disc, td, td.clone())               # (||w|| - 1) ** 2 = (5 - 1) ** 2
        tensor(16., grad_fn=<MeanBackward0>)
    """
    keys = list(discriminator.in_keys)
    expert, agent = expert.select(*keys), agent.select(*keys)
    expert, agent = expert.reshape(expert.batch_size.numel()), agent.reshape(agent.batch_size.numel())
    n = min(expert.shape[0], agent.shape[0])
    first = expert.get(keys[0])
    alpha = torch.rand(n, 1, generator=generator, device=first.device, dtype=first.dtype)
    mixed = {
        key: (alpha * expert.get(key)[:n] + (1 - alpha) * agent.get(key)[:n]).detach().requires_grad_(True)
        for key in keys
    }
    logit = discriminator(TensorDict(dict(mixed), batch_size=[n])).get(discriminator.out_keys[0])
    grads = torch.autograd.grad(logit.sum(), list(mixed.values()), create_graph=True)
    norm = torch.stack([g.reshape(n, -1).pow(2).sum(-1) for g in grads]).sum(0).sqrt()
    return (norm - target).pow(2).mean()


class DiscriminatorLoss(LossModule):
    """BCE-with-logits discriminator loss of EDAIL, paper Eq. (5).

    Positives = expert pairs plus exploratory pairs (when the ``"exploratory"`` sub-tensordict is present and
    non-empty); negatives = agent pairs with ``D < tau`` (``negatives="below_tau"``, the paper's ``pi_n``; the
    mask uses the detached ``D`` of the same forward pass) or all agent pairs (``negatives="all"``, the
    reference code and plain GAIL/DRAIL). If every agent pair is masked out the negative term is 0.

    Weighting: ``"pooled"`` (default, the reference) is one mean BCE over ``[expert; exploratory]`` plus one
    mean over the negatives, so each positive source weighs by its share of the positives (0.5 / 0.5 with
    equal batch sizes). ``"per_source"`` is Eq. (5) read literally: one mean per source, summed.

    All pairs go through the discriminator in one call. The total loss is the sum of the ``loss_*`` entries.

    Args:
        discriminator: a module writing a logit (e.g. :class:`~edail_trl.discriminators.DiffusionDiscriminator`).

    Keyword Args:
        negatives: ``"all"`` (default, the reference code: every current agent pair is labelled 0) or
            ``"below_tau"`` (the paper's pi_n: only pairs with ``D < tau``). With ``"below_tau"`` a region where
            ``D >= tau`` gets positive labels only (from the exploratory buffer), never a negative one, so D
            there can only rise; on FetchPush 1 % that locked D onto states with the block knocked off the table
            (docs/experiments/negatives-all-vs-below-tau.md).
        gradient_penalty_coeff: coefficient of :func:`gradient_penalty` (expert vs all agent pairs); 0 = off.
        weighting: ``"pooled"`` (default) or ``"per_source"``.

    Input: a TensorDict (any batch size, usually ``[]``) with sub-tensordicts ``"expert"``, ``"agent"`` and
    optionally ``"exploratory"`` (each holding the discriminator's ``in_keys``; they keep their own sizes),
    and a scalar ``"tau"`` (required with ``negatives="below_tau"``). Key names via :meth:`set_keys`.

    Output: ``loss_discriminator`` (+ ``loss_gradient_penalty``), and detached metrics ``d_expert``,
    ``d_exploratory``, ``d_agent``, ``d_negative`` (mean D; NaN for an empty set), ``accuracy_expert``
    (D > 0.5), ``accuracy_agent`` (D < 0.5 on all agent pairs), ``bce_positive``, ``bce_negative``,
    ``num_negatives``, ``num_exploratory``, ``tau`` (NaN if not given).

    Examples:
        >>> from tensordict import TensorDict
        >>> from edail_trl.discriminators import MLPLogitDiscriminator
        >>> disc = MLPLogitDiscriminator(3, 2, hidden=16)
        >>> pairs = lambda n: TensorDict(observation=torch.randn(n, 3), action=torch.randn(n, 2), batch_size=[n])
        >>> loss = DiscriminatorLoss(disc)
        >>> out = loss(TensorDict(expert=pairs(8), exploratory=pairs(8), agent=pairs(16), tau=torch.tensor(0.9)))
        >>> out["loss_discriminator"].backward()
        >>> int(out["num_exploratory"])
        8
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the input sub-tensordicts and of the threshold.

        Attributes:
            expert: sub-tensordict of expert pairs. Default ``"expert"``.
            agent: sub-tensordict of agent pairs (negative candidates). Default ``"agent"``.
            exploratory: optional sub-tensordict of exploratory pairs. Default ``"exploratory"``.
            tau: scalar threshold. Default ``"tau"``.
        """

        expert: NestedKey = "expert"
        agent: NestedKey = "agent"
        exploratory: NestedKey = "exploratory"
        tau: NestedKey = "tau"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    _metric_keys = [
        "d_expert", "d_exploratory", "d_agent", "d_negative", "accuracy_expert", "accuracy_agent",
        "bce_positive", "bce_negative", "num_negatives", "num_exploratory", "tau",
    ]

    def __init__(
        self,
        discriminator: TensorDictModuleBase,
        *,
        negatives: Literal["below_tau", "all"] = "all",
        gradient_penalty_coeff: float = 0.0,
        weighting: Literal["pooled", "per_source"] = "pooled",
    ) -> None:
        super().__init__()
        if negatives not in ("below_tau", "all"):
            raise ValueError(f"negatives must be 'below_tau' or 'all', got {negatives!r}.")
        if weighting not in ("pooled", "per_source"):
            raise ValueError(f"weighting must be 'pooled' or 'per_source', got {weighting!r}.")
        if gradient_penalty_coeff < 0:
            raise ValueError(f"gradient_penalty_coeff must be >= 0, got {gradient_penalty_coeff}.")
        self.discriminator = discriminator
        self.negatives, self.weighting = negatives, weighting
        self.gradient_penalty_coeff = gradient_penalty_coeff

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def out_keys(self) -> list[str]:
        gp = ["loss_gradient_penalty"] if self.gradient_penalty_coeff > 0 else []
        return ["loss_discriminator", *gp, *self._metric_keys]

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        pairs = [unravel_key((sub, k)) for sub in (keys.expert, keys.agent, keys.exploratory)
                 for k in self.discriminator.in_keys]
        return pairs + [keys.tau]

    def _pairs(self, tensordict: TensorDictBase, name: str, required: bool) -> TensorDictBase | None:
        key = getattr(self.tensor_keys, name)
        sub = tensordict.get(key, None)
        if sub is None:
            if required:
                raise KeyError(f"DiscriminatorLoss: the input has no {name!r} sub-tensordict (key {key!r}).")
            return None
        missing = [k for k in self.discriminator.in_keys if k not in sub.keys(True, True)]
        if missing:
            raise KeyError(f"DiscriminatorLoss: sub-tensordict {key!r} lacks the discriminator keys {missing}.")
        sub = sub.select(*self.discriminator.in_keys)
        n = sub.batch_size.numel()  # (TensorDict.numel() is 1 for an empty batch; reshape(-1) fails on it)
        sub = sub.reshape(n)
        if name == "expert" and not n:
            raise ValueError("DiscriminatorLoss: the expert batch is empty.")
        return sub if n or required else None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        expert = self._pairs(tensordict, "expert", True)
        agent = self._pairs(tensordict, "agent", True)
        explo = self._pairs(tensordict, "exploratory", False)
        tau = tensordict.get(self.tensor_keys.tau, None)
        if tau is None and self.negatives == "below_tau":
            raise KeyError(
                f"DiscriminatorLoss: negatives='below_tau' needs a scalar {self.tensor_keys.tau!r} entry "
                "(e.g. ExploratorySplit.tau); pass negatives='all' to use every agent pair."
            )
        parts = [expert, agent] if explo is None else [expert, explo, agent]
        logits = self.discriminator(torch.cat(parts)).get(self.discriminator.out_keys[0])
        chunks = logits.split([p.shape[0] for p in parts])
        logit_e, logit_a = chunks[0], chunks[-1]
        logit_x = logits[:0] if explo is None else chunks[1]

        if self.negatives == "below_tau":
            negative = ~exploratory_mask(logit_a.detach(), torch.as_tensor(tau).reshape(()))
        else:
            negative = torch.ones_like(logit_a, dtype=torch.bool)
        num_neg = negative.sum()
        bce_neg = torch.where(negative, bce_with_logits_negative(logit_a), torch.zeros_like(logit_a))
        neg_term = bce_neg.sum() / num_neg.clamp_min(1)
        if self.weighting == "pooled":
            pos_term = bce_with_logits_positive(torch.cat([logit_e, logit_x])).mean()
        else:
            pos_term = bce_with_logits_positive(logit_e).mean()
            if explo is not None:
                pos_term = pos_term + bce_with_logits_positive(logit_x).mean()

        out = TensorDict(loss_discriminator=pos_term + neg_term)
        if self.gradient_penalty_coeff > 0:
            out["loss_gradient_penalty"] = self.gradient_penalty_coeff * gradient_penalty(
                self.discriminator, expert, agent
            )
        d_e, d_x, d_a = (torch.sigmoid(x.detach()) for x in (logit_e, logit_x, logit_a))
        nan = torch.full((), float("nan"), device=logits.device)
        out.update({
            "d_expert": d_e.mean(),
            "d_exploratory": d_x.mean() if d_x.numel() else nan,
            "d_agent": d_a.mean(),
            "d_negative": d_a[negative].mean() if num_neg else nan,
            "accuracy_expert": (d_e > 0.5).float().mean(),
            "accuracy_agent": (d_a < 0.5).float().mean(),
            "bce_positive": pos_term.detach(),
            "bce_negative": neg_term.detach(),
            "num_negatives": num_neg,
            "num_exploratory": torch.tensor(d_x.shape[0], device=logits.device),
            "tau": torch.as_tensor(tau, dtype=logits.dtype, device=logits.device).reshape(()) if tau is not None
            else nan,
        })
        return out
