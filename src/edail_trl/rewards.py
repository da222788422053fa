"""Logit -> imitation reward maps (expert = 1, ``D = sigmoid(logit)``), and the reward's return normaliser.

Each map is exact in logit space, so it stays finite when ``D`` saturates at 0 or 1 (the reference adds
``1e-20`` inside the logs instead, which caps the log-odds at about +-46).

Quick maths, with ``l`` the logit:
``log D = -softplus(-l)``, ``log(1 - D) = -softplus(l)``, ``log D - log(1 - D) = l``.

Decision boundary (Eq. 9-11): with ``l = L- - L+`` (Eq. 6), ``asymmetric_reward(l, b) > 0`` iff
``l + b > 0`` iff ``-L+ + b > -L-``: the bias ``b`` shifts the expert-side similarity ``-L+`` by ``b``.
"""
from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F
from torch import nn
from torchrl.envs.transforms import RunningMeanStd

__all__ = ["DiscountedReturnNormalizer", "asymmetric_reward", "airl_reward", "gail_reward", "log_d_reward",
           "standardized_reward"]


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


def standardized_reward(score: torch.Tensor, target_std: float = 0.1) -> torch.Tensor:
    """SMILING's per-batch reward normalisation: ``(score - mean) / (std + 1e-6) * target_std`` over the whole
    batch (``algorithm/diffusion.py`` L350–351 of the authors' code; ``target_std`` 0.1 there).

    Examples:
        >>> standardized_reward(torch.tensor([1.0, 3.0]))  # mean 2, std sqrt(2)
        tensor([-0.0707,  0.0707])
    """
    return (score - score.mean()) / (score.std() + 1e-6) * target_std


RETURN_STARTS = ("zero", "first_reward")  # DiscountedReturnNormalizer(start=...)


class DiscountedReturnNormalizer(nn.Module):
    """Divides rewards by the running std of their discounted return: ``r / sqrt(Var[R] + eps)``, the
    reference's ``--drail-reward-norm`` (and SB3's ``VecNormalize(norm_reward=True)`` with ``clip``).

    ``R <- R * gamma * (1 - done_prev) + r`` is kept per env; after every time step its value feeds a running
    mean/variance (torchrl's ``RunningMeanStd``, parallel update over the envs). No mean is subtracted, so the
    reward keeps its sign. ``R`` starts at 0 (``start="zero"``); ``start="first_reward"`` is the reference's
    (``edail/edail.py`` L491-495: its running return is initialised to the first reward and then updated with it,
    so its first value is ``(1 + gamma) r_0``). The statistics
    and ``R`` are buffers (``R`` is sized on first use and restored by ``load_state_dict``); :attr:`frozen`
    stops their updates.

    Args:
        gamma: discount of the running return. Default 0.99.
        eps: added to the variance. Default 1e-8.
        clip: clip the normalised reward to ``[-clip, clip]``; None (default, the reference): no clip.
        start: the running return before the first step: ``"zero"`` (default) or ``"first_reward"`` (the
            reference's).

    Call: ``normalizer(reward, done, time_dim)`` with ``reward`` and ``done`` of the same shape; ``time_dim``
    is the dim of time steps (a collector batch ``[n_envs, T, 1]``: 1), or None for a single step
    ``[*n_envs, 1]`` (an env's ``_step``).

    Examples:
        >>> norm = DiscountedReturnNormalizer(gamma=0.5)
        >>> out = norm(torch.ones(1, 3, 1), torch.zeros(1, 3, 1, dtype=torch.bool), time_dim=1)
        >>> out.shape, norm.running_return.flatten().tolist()   # R = 1, 1.5, 1.75
        (torch.Size([1, 3, 1]), [1.75])
        >>> norm = DiscountedReturnNormalizer(gamma=0.5, start="first_reward")
        >>> _ = norm(torch.ones(1, 3, 1), torch.zeros(1, 3, 1, dtype=torch.bool), time_dim=1)
        >>> norm.running_return.flatten().tolist()   # R = 1.5, 1.75, 1.875
        [1.875]
    """

    def __init__(self, gamma: float = 0.99, eps: float = 1e-8, clip: float | None = None,
                 start: str = "zero") -> None:
        super().__init__()
        if start not in RETURN_STARTS:
            raise ValueError(f"start must be one of {', '.join(RETURN_STARTS)}, got {start!r}")
        self.gamma, self.eps, self.clip, self.frozen, self.start = gamma, eps, clip, False, start
        self.return_rms = RunningMeanStd(shape=())
        self.register_buffer("running_return", torch.zeros(0))

    def step(self, r: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """One time step ``r``, ``done`` ``[*n_envs, 1]``."""
        if self.running_return.shape != r.shape:
            if self.running_return.numel():
                warnings.warn(f"DiscountedReturnNormalizer: batch of envs changed from "
                              f"{tuple(self.running_return.shape)} to {tuple(r.shape)}; the running return "
                              "restarts at 0.")
            first = not self.running_return.numel()
            self.running_return = r.clone() if first and self.start == "first_reward" else torch.zeros_like(r)
        ret = self.running_return * self.gamma + r
        if not self.frozen:
            self.return_rms.update(ret)
            self.running_return = ret * (~done.reshape(r.shape).bool())
        out = r / torch.sqrt(self.return_rms.var + self.eps)
        return out if self.clip is None else out.clamp(-self.clip, self.clip)

    def forward(self, reward: torch.Tensor, done: torch.Tensor, time_dim: int | None = None) -> torch.Tensor:
        if time_dim is None:
            return self.step(reward, done)
        return torch.stack([self.step(r_t, d_t) for r_t, d_t in zip(reward.unbind(time_dim), done.unbind(time_dim))],
                           time_dim)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "running_return"
        if key in state_dict:  # lazily sized buffer: adopt the saved shape
            self.running_return = torch.zeros_like(state_dict[key], device=self.running_return.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
