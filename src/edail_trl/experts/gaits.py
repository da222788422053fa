"""The periodic open-loop gait shared by the HandRotate and AntReach experts.

A gait for ``A`` actuators has ``3 A + 1`` parameters ``[offset (A), c (A), s (A), f]``; its action at step ``t``
is ``clip(offset + c cos(2 pi f t) + s sin(2 pi f t), -1, 1)``, with ``f`` in cycles per step.

Example:
    >>> import numpy as np
    >>> sinusoid_actions(np.r_[np.zeros(2), np.ones(2), np.zeros(2), 0.25], steps=3).round(6)
    array([[ 1.,  1.],
           [ 0.,  0.],
           [-1., -1.]])
"""
from __future__ import annotations

import numpy as np

__all__ = ["perturbed_gaits", "sinusoid_actions"]


def _act_dim(params: np.ndarray) -> int:
    if params.ndim != 1 or (params.size - 1) % 3:
        raise ValueError(f"gait parameters have shape {params.shape}, expected (3 * act_dim + 1,)")
    return (params.size - 1) // 3


def sinusoid_actions(params: np.ndarray, steps: int) -> np.ndarray:
    """The gait's actions ``[steps, A]`` for steps ``t = 0 .. steps-1`` (clipped to [-1, 1])."""
    p = np.asarray(params, dtype=np.float64)
    a = _act_dim(p)
    offset, c, s, f = p[:a], p[a : 2 * a], p[2 * a : 3 * a], p[3 * a]
    phase = 2.0 * np.pi * f * np.arange(steps)[:, None]
    return np.clip(offset + c * np.cos(phase) + s * np.sin(phase), -1.0, 1.0)


def perturbed_gaits(params: np.ndarray, count: int, sigma: float, seed: int) -> np.ndarray:
    """``[count, 3 A + 1]`` gaits: ``params`` itself, then ``count - 1`` perturbations ``params + sigma * N(0, 1)``
    (the frequency's: ``0.05 * sigma``) from ``numpy.random.default_rng(seed)``: deterministic."""
    base = np.asarray(params, dtype=np.float64)
    a = _act_dim(base)
    noise = np.random.default_rng(seed).standard_normal((count - 1, base.size)) * sigma
    noise[:, 3 * a] *= 0.05
    return np.concatenate([base[None], base + noise])
