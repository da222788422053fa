"""Logit -> imitation reward maps (expert = 1, ``D = sigmoid(logit)``).

Each map is exact in logit space, so it stays finite when ``D`` saturates at 0 or 1 (the reference adds
``1e-20`` inside the logs instead, which caps the log-odds at about +-46).

Quick maths, with ``l`` the logit:
``log D = -softplus(-l)``, ``log(1 - D) = -softplus(l)``, ``log D - log(1 - D) = l``.

Decision boundary (Eq. 9-11): with ``l = L- - L+`` (Eq. 6), ``asymmetric_reward(l, b) > 0`` iff
``l + b > 0`` iff ``-L+ + b > -L-``: the bias ``b`` shifts the expert-side similarity ``-L+`` by ``b``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["asymmetric_reward", "airl_reward", "gail_reward", "log_d_reward"]


def asymmetric_reward(logit: torch.Tensor, bias: float | torch.Tensor = 0.0) -> torch.Tensor:
    """EDAIL's asymmetric surrogate reward, paper Eq. (8).

    ``R = log D - log(1 - D) + b = logit + b``. Positive iff ``-L+ + b > -L-`` (Eq. 9-11).

    Examples:
        >>> asymmetric_reward(torch.tensor([-1e4, 0.0, 1e4]), 0.4)
        tensor([-9.9996e+03,  4.0000e-01,  1.0000e+04])
    """
    return logit + bias


def airl_reward(logit: torch.Tensor) -> torch.Tensor:
    """AIRL / DRAIL log-odds reward, paper Eq. (2): ``R = log D - log(1 - D) = logit`` (Eq. 8 with ``b = 0``).

    Examples:
        >>> airl_reward(torch.tensor([2.0]))
        tensor([2.])
    """
    return asymmetric_reward(logit, 0.0)


def gail_reward(logit: torch.Tensor) -> torch.Tensor:
    """GAIL reward ``R = -log(1 - D) = softplus(logit)`` (always positive; Sec. III-A).

    Examples:
        >>> gail_reward(torch.tensor([0.0]))  # -log(1 - 0.5) = log 2
        tensor([0.6931])
    """
    return F.softplus(logit)


def log_d_reward(logit: torch.Tensor) -> torch.Tensor:
    """GAIL reward ``R = log D = -softplus(-logit)`` (always negative; Sec. III-A).

    Examples:
        >>> log_d_reward(torch.tensor([0.0]))  # log 0.5
        tensor([-0.6931])
    """
    return -F.softplus(-logit)
