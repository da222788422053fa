"""Observation normalisation: torchrl's ``VecNormV2`` without its NaN on near-constant features.

``VecNormV2`` keeps running (EMA) estimates of E[x] and E[x²] and normalises with
``scale = sqrt(E[x²] - E[x]²)``. For a feature that stays constant, such as FetchPush's block height while the
block sits on the table or its blocked finger joints, the true variance is 0 and the float32 difference
``E[x²] - E[x]²`` is rounding noise that can come out *negative*; ``sqrt`` then returns NaN, which
``clamp_min(eps)`` keeps. One NaN scale turns that feature of every observation into NaN. In the env that means
NaN actions in every sub-env at the same step, and MuJoCo's ``QACC`` instability warnings follow. This is what
stopped the main FetchPush run at 1,966,080 frames: the policy had stopped touching the block, so the block
height's EMA variance decayed to the float32 rounding level (``docs/results.md``).

:class:`StableVecNorm` clamps the variance at 0 before the square root, so such a feature gets
``scale = eps`` (the normalised value is then ``(x - mean) / eps``, as VecNormV2 intends for zero variance).
Where ``E[x²] >= E[x]²`` it computes exactly what ``VecNormV2`` computes, bit for bit, and its state dict is
the same, so checkpoints are interchangeable.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> vn = StableVecNorm(in_keys=["observation"], reduce_batch_dims=True)
    >>> td = TensorDict(observation=torch.ones(3))
    >>> _ = vn._maybe_stateful_init(td)
    >>> vn._loc["observation"].fill_(0.425)
    tensor([0.4250, 0.4250, 0.4250])
    >>> vn._var["observation"].fill_(0.425 ** 2 - 1e-7)  # E[x²] a hair below E[x]²: rounding noise
    tensor([0.1806, 0.1806, 0.1806])
    >>> vn._count["observation"].fill_(10_000)
    tensor(10000)
    >>> bool(torch.isfinite(vn.scale["observation"]).all())
    True
"""
from __future__ import annotations

import math

from tensordict import TensorDictBase
from torchrl.envs import VecNormV2

__all__ = ["StableVecNorm"]


def _bias_correction(vecnorm: VecNormV2, count: TensorDictBase, like: TensorDictBase):
    """VecNormV2's EMA bias correction ``1 - decay ** count`` (1 for the count-based ``decay=1``)."""
    if vecnorm.decay == 1.0:
        return 1
    correction = 1 - (count * math.log(vecnorm.decay)).exp()
    return correction.apply(lambda c, ref: c.to(ref.dtype), like)


class StableVecNorm(VecNormV2):
    """``VecNormV2`` whose variance ``E[x²] - E[x]²`` is clamped at 0 (no NaN scale for constant features).

    Same constructor, statistics, state dict and outputs as ``VecNormV2`` wherever its variance is
    non-negative; see the module docstring for why the clamp is needed.
    """

    def _norm(self, data: TensorDictBase, loc: TensorDictBase, var: TensorDictBase,
              count: TensorDictBase) -> TensorDictBase:
        # VecNormV2._norm computes var - loc**2 itself: raising E[x²] to at least E[x]² makes that difference
        # exactly 0 where it would have been negative, and leaves it untouched elsewhere.
        var = var.apply(lambda v, m: v.maximum(m.pow(2)), loc)
        return super()._norm(data, loc, var, count)

    def _get_loc_scale(self, loc_only: bool = False) -> tuple:
        if loc_only or not self.stateful:
            return super()._get_loc_scale(loc_only=loc_only)
        loc, mean_sq, count = self._loc, self._var, self._count
        correction = _bias_correction(self, count, loc)
        var = (mean_sq - loc.pow(2)).clamp_min(0.0) / correction
        return loc / correction, var.sqrt().clamp_min(self.eps)
