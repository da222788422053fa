"""One discriminator update per iteration, as the reference schedules it: :class:`DiscriminatorTrainer`.

The trainer owns the discriminator's loss (and through it the discriminator), its optimiser and the
exploratory split, so tau (Eq. 4) never leaves it: each :meth:`DiscriminatorTrainer.update` reads the split's
tau for the negatives, draws the split's pairs as extra positives (Eq. 5) and sets the new tau from D on
the update's expert batches. It takes expert and agent pairs and returns a flat dict of metrics.
"""
from __future__ import annotations

from typing import Iterator, Literal

import torch
from tensordict import TensorDict, TensorDictBase

from edail_trl.exploration import ExploratorySplit
from edail_trl.objectives import DiscriminatorLoss

__all__ = ["DiscriminatorTrainer", "expert_batches"]


def expert_batches(num_pairs: int, batch_size: int) -> list[torch.Tensor]:
    """Index batches over the expert set for one epoch: shuffled, ``drop_last`` like the reference's loader.

    With fewer pairs than ``batch_size`` (HandRotate 1 %: 100 < 128, which crashes the reference) one
    batch is drawn with replacement instead.

    >>> [b.numel() for b in expert_batches(300, 128)]
    [128, 128]
    """
    if num_pairs < batch_size:
        return [torch.randint(num_pairs, (batch_size,))]
    perm = torch.randperm(num_pairs)
    return list(perm[: num_pairs // batch_size * batch_size].split(batch_size))


class DiscriminatorTrainer:
    """The discriminator update of one iteration: ``epochs`` passes of zip(expert batches, second positives,
    agent batches), the reference's schedule (``lipengcheng-nudt/EDAIL`` ``edail.py`` L400–459).

    Second positives: exploratory pairs from ``split`` once :meth:`gate_open`, else (with
    ``explore_gate="reference"``) a second, independently shuffled pass over the expert set, as the reference
    uses before its buffer is ``allowed``; none with ``exploratory=False`` (DRAIL, GAIL). Exploratory batches
    are one shuffled pass over the buffer per update (``explore_sampling="without_replacement"``, the update
    ends when they run out) or independent draws with replacement. An update takes at most one step per agent
    batch (the reference makes its agent sampler once per update), and at least ``min_steps`` (extra passes
    over a small expert set; 1: the reference).

    Args:
        loss: the :class:`~edail_trl.objectives.DiscriminatorLoss` (it holds the discriminator).
        optimizer: over the discriminator's parameters.
        split: the :class:`~edail_trl.exploration.ExploratorySplit` whose tau and buffer the update uses.

    Keyword Args:
        batch_size: expert, exploratory and agent minibatch size. Default 128.
        epochs: passes over the expert batches. Default 1.
        min_steps: at least this many steps. Default 1.
        exploratory: use exploratory pairs as positives (Eq. 5). Default True.
        explore_gate: ``"reference"`` (default) or ``"batch"`` (from one batch of pairs on, expert alone before).
        explore_sampling: ``"without_replacement"`` (default) or ``"with_replacement"``.

    :meth:`update` takes expert pairs already normalised as the agent's observations are
    (:func:`~edail_trl.normalization.normalize_observation`) and the agent pairs of the rollout, and returns
    the means of the loss's metrics over the steps (without the ``loss_`` entries), ``loss``, ``steps``,
    ``explore_gate_open`` and the new ``tau``.

    Examples:
        >>> from edail_trl.discriminators import MLPLogitDiscriminator
        >>> disc = MLPLogitDiscriminator(3, 2, hidden=8)
        >>> pairs = lambda n: TensorDict(observation=torch.randn(n, 3), action=torch.randn(n, 2), batch_size=[n])
        >>> trainer = DiscriminatorTrainer(DiscriminatorLoss(disc, negatives="all"),
        ...                                torch.optim.Adam(disc.parameters()), ExploratorySplit(), batch_size=16)
        >>> out = trainer.update(pairs(40), pairs(64))
        >>> out["steps"], out["explore_gate_open"], out["tau"]
        (2.0, 0.0, 0.9)
    """

    def __init__(
        self, loss: DiscriminatorLoss, optimizer: torch.optim.Optimizer, split: ExploratorySplit, *,
        batch_size: int = 128, epochs: int = 1, min_steps: int = 1, exploratory: bool = True,
        explore_gate: Literal["reference", "batch"] = "reference",
        explore_sampling: Literal["without_replacement", "with_replacement"] = "without_replacement",
    ) -> None:
        if explore_gate not in ("reference", "batch"):
            raise ValueError(f"explore_gate must be 'reference' or 'batch', got {explore_gate!r}.")
        if explore_sampling not in ("without_replacement", "with_replacement"):
            raise ValueError(f"explore_sampling must be 'without_replacement' or 'with_replacement', "
                             f"got {explore_sampling!r}.")
        for name, value in (("batch_size", batch_size), ("epochs", epochs), ("min_steps", min_steps)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}.")
        self.loss, self.optimizer, self.split = loss, optimizer, split
        self.batch_size, self.epochs, self.min_steps = batch_size, epochs, min_steps
        self.exploratory, self.explore_gate, self.explore_sampling = exploratory, explore_gate, explore_sampling

    @property
    def discriminator(self) -> torch.nn.Module:
        return self.loss.discriminator

    def gate_open(self, num_expert: int) -> bool:
        """Whether this update's positives include exploratory pairs. ``"reference"``: once the buffer holds
        more than ``floor(num_expert / batch_size)`` batches of pairs (at least one), as the reference's
        ``allowed`` flag; a FIFO never shrinks, so the gate stays open once open. ``"batch"``: once it holds
        one batch."""
        if not self.exploratory:
            return False
        bs = self.batch_size
        if self.explore_gate == "batch":
            return len(self.split) >= bs
        return len(self.split) > max(num_expert // bs, 1) * bs

    def exploratory_batches(self) -> Iterator[TensorDictBase]:
        """The exploratory positives of one update, one batch per step (see the class docstring)."""
        if self.explore_sampling == "without_replacement":
            return self.split.batches(self.batch_size)
        return iter(lambda: self.split.sample(self.batch_size), None)

    def expert_standin_batches(self, expert: TensorDictBase) -> Iterator[TensorDictBase]:
        """The reference's positives before its gate opens: a second shuffled pass over the expert set."""
        return (expert[idx] for idx in expert_batches(expert.numel(), self.batch_size))

    def update(self, expert: TensorDictBase, agent: TensorDictBase) -> dict[str, float]:
        """One discriminator update on normalised ``expert`` pairs and the rollout's ``agent`` pairs; sets tau."""
        bs, n_expert = self.batch_size, expert.numel()
        gate_open = self.gate_open(n_expert)
        standin = self.exploratory and not gate_open and self.explore_gate == "reference"
        explo = self.exploratory_batches() if gate_open else None
        per_epoch = min(max(n_expert // bs, 1), agent.numel() // bs)
        epochs = max(self.epochs, -(-self.min_steps // max(per_epoch, 1)))
        max_steps = agent.numel() // bs
        metrics: list[TensorDictBase] = []
        for _ in range(epochs):
            agent_perm = torch.randperm(agent.numel())
            second = self.expert_standin_batches(expert) if standin else explo
            for k, exp_idx in enumerate(expert_batches(n_expert, bs)):
                agent_idx = agent_perm[k * bs:(k + 1) * bs]
                if agent_idx.numel() < bs or len(metrics) == max_steps:
                    break
                extra = next(second, None) if second is not None else None
                if second is not None and extra is None:  # the buffer's batches ran out: the update ends
                    break
                pairs = {"expert": expert[exp_idx], "agent": agent[agent_idx]}
                if extra is not None:
                    pairs["exploratory"] = extra
                metrics.append(self._step(TensorDict(pairs, batch_size=[]), standin))
        if not metrics:
            raise RuntimeError(f"DiscriminatorTrainer: no step was taken ({agent.numel()} agent pairs, batch {bs})")
        stacked = torch.stack(metrics)
        result = {k: v.float().nanmean().item() for k, v in stacked.items()}
        result["steps"] = float(len(metrics))
        result["explore_gate_open"] = float(gate_open)
        result["tau"] = self.split.update_tau(stacked["d_expert"].float().mean())  # Eq. 4
        return result

    def _step(self, loss_in: TensorDictBase, standin: bool) -> TensorDictBase:
        loss_in["tau"] = torch.tensor(self.split.tau)
        out = self.loss(loss_in)
        loss = sum(v for k, v in out.items() if k.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        out = out.detach().exclude(*[k for k in out.keys() if k.startswith("loss_")]).set("loss", loss.detach())
        if standin:  # the second positive batch was expert data: no exploratory pair was scored
            out.set("d_exploratory", torch.full((), float("nan"))).set("num_exploratory", torch.zeros(()))
        return out
