"""DDPM pieces for diffusion discriminators (pure tensor code).

A schedule is given as the vector ``alpha_bar`` (``[T]``, the cumulative product of ``1 - beta_t``);
``q_sample`` noises ``x0`` at step ``t`` and :func:`denoising_loss` is the per-sample epsilon-prediction
error ``L_diff(x, c)`` of DRAIL / EDAIL (paper Eq. 6 uses ``L_diff(s, a, c+)`` and ``L_diff(s, a, c-)``).
"""
from __future__ import annotations

import math
from typing import Callable

import torch

__all__ = ["cosine_alpha_bar", "linear_alpha_bar", "q_sample", "sample_timesteps", "denoising_loss"]


def cosine_alpha_bar(num_timesteps: int = 1000, s: float = 0.008) -> torch.Tensor:
    """Cosine schedule (Nichol & Dhariwal, 2021) as in the DRAIL/EDAIL discriminator.

    ``f(t) = cos(((t / T) + s) / (1 + s) * pi / 2) ** 2``, ``beta_t = 1 - f(t + 1) / f(t)`` clipped to
    ``[1e-4, 0.9999]`` (the reference clips the betas, not alpha_bar), ``alpha_bar_t = prod_{i<=t}(1 - beta_i)``.

    Examples:
        >>> ab = cosine_alpha_bar()
        >>> ab.shape
        torch.Size([1000])
        >>> [round(v, 2) for v in ab[[0, 250, 500, 750, 900, 999]].sqrt().tolist()]
        [1.0, 0.92, 0.7, 0.38, 0.15, 0.0]
    """
    x = torch.linspace(0, num_timesteps, num_timesteps + 1, dtype=torch.float64)
    f = torch.cos(((x / num_timesteps) + s) / (1 + s) * math.pi * 0.5) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(1e-4, 0.9999)
    return torch.cumprod(1 - betas, 0).to(torch.float32)


def linear_alpha_bar(num_timesteps: int = 10, beta_start: float = 1e-4, beta_end: float = 0.02) -> torch.Tensor:
    """Linear beta schedule (DDPM; DiffAIL uses T = 10, betas from 1e-4 to 0.02).

    Examples:
        >>> ab = linear_alpha_bar()
        >>> ab.shape, round(ab[0].item(), 4), round(ab[-1].item(), 4)
        (torch.Size([10]), 0.9999, 0.9037)
    """
    betas = torch.linspace(beta_start, beta_end, num_timesteps, dtype=torch.float64)
    return torch.cumprod(1 - betas, 0).to(torch.float32)


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, alpha_bar: torch.Tensor) -> torch.Tensor:
    """Forward diffusion ``x_t = sqrt(alpha_bar_t) * x0 + sqrt(1 - alpha_bar_t) * noise``.

    Args:
        x0: clean data ``[*B, D]``.
        t: integer timesteps ``[*B]``.
        noise: ``[*B, D]``.
        alpha_bar: schedule ``[T]``.

    Examples:
        >>> ab = torch.tensor([0.25, 0.0])
        >>> q_sample(torch.ones(2, 1), torch.tensor([0, 1]), torch.full((2, 1), 2.0), ab)
        tensor([[2.2321],
                [2.0000]])
    """
    ab = alpha_bar.to(x0.device)[t].unsqueeze(-1).to(x0.dtype)
    return ab.sqrt() * x0 + (1 - ab).sqrt() * noise


def sample_timesteps(
    batch: int,
    num_timesteps: int,
    *,
    antithetic: bool = False,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Draws ``batch`` timesteps uniformly in ``[0, num_timesteps)``.

    With ``antithetic=True`` (DRAIL) the second half of the batch is ``T - 1 - t`` of the first half
    (for an odd batch the middle element is unpaired). EDAIL's code draws independent ``t``.

    Examples:
        >>> t = sample_timesteps(6, 1000, antithetic=True, generator=torch.Generator().manual_seed(0))
        >>> bool((t[:3] + t[3:] == 999).all())
        True
    """
    if not antithetic:
        return torch.randint(0, num_timesteps, (batch,), generator=generator, device=device)
    first = torch.randint(0, num_timesteps, ((batch + 1) // 2,), generator=generator, device=device)
    return torch.cat([first, num_timesteps - 1 - first])[:batch]


def denoising_loss(
    denoiser: Callable[..., torch.Tensor],
    x0: torch.Tensor,
    label: float | torch.Tensor | None,
    alpha_bar: torch.Tensor,
    *,
    num_samples: int = 1,
    antithetic: bool = False,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Per-sample diffusion loss ``L_diff(x, c) = mean_dims (eps - eps_hat(x_t, t, c)) ** 2``.

    Each sample gets its own ``(t, eps)`` draw; with ``num_samples = K`` the loss is averaged over ``K``
    independent draws (``K = 1`` is the reference: a noisy one-sample estimate). The ``K`` draws are
    evaluated in one batched call of ``denoiser``.

    Args:
        denoiser: called as ``denoiser(x_t, t, label)``, or ``denoiser(x_t, t)`` when ``label`` is None.
        x0: clean data ``[*B, D]``.
        label: class label (float or tensor broadcastable to ``[*B]``), or None for unconditional models.
        alpha_bar: schedule ``[T]``.

    Keyword Args:
        num_samples: number ``K`` of ``(t, eps)`` draws averaged. Default 1.
        antithetic: pair ``t`` with ``T - 1 - t`` inside each draw (see :func:`sample_timesteps`).
        generator: optional random generator (on ``x0``'s device).

    Returns:
        ``[*B, 1]``.

    Examples:
        >>> zero_net = lambda x_t, t, c: torch.zeros_like(x_t)   # eps_hat = 0, so L = mean(eps ** 2)
        >>> denoising_loss(zero_net, torch.zeros(3, 4), 1.0, cosine_alpha_bar(), num_samples=2).shape
        torch.Size([3, 1])
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}.")
    batch_shape, dim = x0.shape[:-1], x0.shape[-1]
    n = math.prod(batch_shape)
    x = x0.reshape(1, n, dim).expand(num_samples, n, dim).reshape(num_samples * n, dim)
    t = torch.cat([
        sample_timesteps(n, alpha_bar.shape[0], antithetic=antithetic, generator=generator, device=x0.device)
        for _ in range(num_samples)
    ])
    noise = torch.randn(x.shape, generator=generator, device=x0.device, dtype=x0.dtype)
    x_t = q_sample(x, t, noise, alpha_bar)
    if label is None:
        eps_hat = denoiser(x_t, t)
    else:
        label = torch.as_tensor(label, dtype=x0.dtype, device=x0.device)
        if label.ndim == x0.ndim:  # [*B, 1] -> [*B]
            label = label.squeeze(-1)
        label = label.expand(batch_shape).reshape(1, n).expand(num_samples, n).reshape(-1)
        eps_hat = denoiser(x_t, t, label)
    per_draw = (noise - eps_hat).square().mean(-1).reshape(num_samples, n)
    return per_draw.mean(0).reshape(*batch_shape, 1)
