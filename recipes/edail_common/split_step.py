"""Step 4's exploratory split (Eq. 3) as a run builds it: the split with the admission gates its config turns on
(:class:`GatedSplit`), or :class:`NoSplit` for a method without exploratory positives. The loop calls either the
same way, once per iteration, and logs what it returns; which options apply was decided when it was built.
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import VecNormV2

from edail_trl import denormalize_observation
from edail_trl.exploration import ExploratorySplit


def exploratory_extent(batch: TensorDictBase, expert: TensorDictBase, key: str = "observation",
                       mask_key: str = "exploratory") -> dict[str, float]:
    """How far this batch's exploratory pairs lie from the expert data, in normalised units.

    ``disc/exploratory_obs_absmax``: the mean, over the pairs the split selected in this batch (``mask_key``),
    of the pair's largest ``|normalised feature|`` of ``key`` (NaN when none was selected);
    ``disc/expert_obs_absmax``: the same for the expert set, which comes normalised with the same statistics
    (the iteration's expert batch). A gap of an order of magnitude means D admits pairs far outside the data it was trained on, where its score
    is an extrapolation: on FetchPush 1 % that was the block knocked off the table
    (docs/experiments/exploratory-buffer-fallen-blocks.md).

        >>> from tensordict import TensorDict
        >>> batch = TensorDict(observation=torch.tensor([[5.0], [-1.0]]), exploratory=torch.tensor([[True], [False]]),
        ...                    batch_size=[2])
        >>> expert = TensorDict(observation=torch.tensor([[-0.5], [2.0]]), batch_size=[2])
        >>> {k: round(v, 2) for k, v in exploratory_extent(batch, expert).items()}
        {'disc/exploratory_obs_absmax': 5.0, 'disc/expert_obs_absmax': 1.25}
    """
    selected = batch[mask_key].reshape(-1)
    absmax = lambda obs: obs.reshape(-1, obs.shape[-1]).abs().amax(-1)  # noqa: E731
    return {"disc/exploratory_obs_absmax": absmax(batch[key])[selected].mean().item(),
            "disc/expert_obs_absmax": absmax(expert[key]).mean().item()}


class GatedSplit:
    """The exploratory split of a D-scored batch with the gates it was built with.

    ``split(batch, expert, vecnorm)`` marks ``batch``'s exploratory pairs (``"exploratory"``) and pushes them
    to the split's FIFO buffer. Before that it sets what the split's own gates read: the support box of the
    ``expert`` pairs, in the batch's normalised units (when the split has a ``support_margin``; the units
    move with the normaliser, so the box is set again each iteration), and ``admit_key``, from ``admissible``
    (the task's rule, which reads raw observations: ``vecnorm`` maps the batch's back). Returns the metrics
    of the split: the fraction selected, their extent (:func:`exploratory_extent`) and, with a rule, the
    fraction the rule refused.

    Args:
        split: the run's :class:`~edail_trl.exploration.ExploratorySplit`.
        admissible: raw observations ``[..., F]`` -> bool ``[...]``; required iff ``split.admit_key`` is set.
    """

    def __init__(self, split: ExploratorySplit,
                 admissible: Callable[[torch.Tensor], torch.Tensor] | None = None) -> None:
        if (admissible is None) != (split.admit_key is None):
            raise ValueError("GatedSplit: give an admissible rule exactly when the split has an admit_key "
                             f"(admit_key={split.admit_key!r}, rule given: {admissible is not None}).")
        self.split, self.admissible = split, admissible

    def __call__(self, batch: TensorDictBase, expert: TensorDictBase, vecnorm: VecNormV2) -> dict[str, float]:
        key = self.split.support_key
        if self.split.support_margin is not None:
            self.split.update_support(expert[key])
        if self.admissible is not None:
            batch.set(self.split.admit_key, self.admissible(denormalize_observation(batch.select(key), vecnorm)[key]))
        self.split(batch)
        metrics = {"disc/exploratory_fraction": batch[self.split.mask_key].float().mean().item(),
                   **exploratory_extent(batch, expert, key, self.split.mask_key)}
        if self.admissible is not None:
            metrics["disc/inadmissible_fraction"] = 1.0 - batch[self.split.admit_key].float().mean().item()
        return metrics


class NoSplit:
    """The split of a method without exploratory positives (DRAIL, GAIL, ...): no pair is marked, its buffer stays
    empty, and it logs an exploratory fraction of 0."""

    def __call__(self, batch: TensorDictBase, expert: TensorDictBase, vecnorm: VecNormV2) -> dict[str, float]:
        return {"disc/exploratory_fraction": 0.0}
