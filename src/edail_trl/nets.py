"""Plain tensor-in / tensor-out networks used by the discriminators.

Nothing here knows about TensorDict or TorchRL: :mod:`edail_trl.discriminators` wraps these modules.

* :class:`ConditionalDenoiser`: DRAIL/EDAIL's class-conditional epsilon-predictor (the diffusion
  discriminator's network).
* :class:`UnconditionalDenoiser`: DiffAIL's epsilon-predictor (no class label).
* :class:`MLP`: a plain multi-layer perceptron (a GAIL logit discriminator).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import torch
from torch import nn

__all__ = ["ConditionalDenoiser", "UnconditionalDenoiser", "MLP", "sinusoidal_embedding"]


class ConditionalDenoiser(nn.Module):
    """Class-conditional MLP epsilon-predictor of DRAIL / EDAIL.

    ``eps_hat = f(x_t, c, t)``, where ``c`` is a vector of ``label_dim`` entries all equal to the class
    label (1.0 = expert, 0.0 = agent), concatenated to ``x_t`` at the input layer only. Each of the
    ``depth`` hidden layers is ``ReLU(Linear(h) + Embedding_i(t))``: a learned timestep table per hidden
    layer, added before the activation. The output layer is linear. No normalisation, no dropout, PyTorch
    default initialisation (as the reference).

    .. note:: Depth convention. ``depth`` is the number of hidden layers that are *computed*. The reference
        ``MLPConditionDiffusion(depth=D)`` builds ``D + 1`` Linear layers but its forward pass uses only
        ``D - 1`` hidden layers plus the output layer (one hidden layer is built and never used). The
        paper's Table I "D_phi Layer" column counts the layers built, so Table I's ``5``
        (``--discrim-depth 4``) is ``depth=3`` here and HandRotate's ``3`` (``--discrim-depth 2``) is
        ``depth=1``. The unused layer is not built.

    Args:
        data_dim: size of ``x`` (observation + action dims).

    Keyword Args:
        hidden: hidden width (Table I "D_phi Hidden Dim"). Default 1024.
        depth: number of hidden layers computed (>= 1). Default 3.
        label_dim: size of the label vector ``c``. Default 10 (the reference's ``--label-dim``).
        num_timesteps: size of the timestep tables, i.e. the diffusion ``T``. Default 1000.

    Examples:
        >>> net = ConditionalDenoiser(5, hidden=32, depth=2)
        >>> x_t, t = torch.randn(4, 5), torch.randint(0, 1000, (4,))
        >>> net(x_t, t, 1.0).shape
        torch.Size([4, 5])
        >>> net(x_t, t, torch.tensor([1.0, 0.0, 1.0, 0.0])).shape  # one label per sample
        torch.Size([4, 5])
    """

    def __init__(
        self, data_dim: int, *, hidden: int = 1024, depth: int = 3, label_dim: int = 10, num_timesteps: int = 1000
    ) -> None:
        super().__init__()
        if depth < 1:
            raise ValueError(f"depth must be >= 1 (number of hidden layers computed), got {depth}.")
        self.data_dim, self.label_dim, self.num_timesteps = data_dim, label_dim, num_timesteps
        widths = [data_dim + label_dim] + [hidden] * depth
        self.hidden_layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(widths[:-1], widths[1:]))
        self.time_embeddings = nn.ModuleList(nn.Embedding(num_timesteps, hidden) for _ in range(depth))
        self.output_layer = nn.Linear(hidden, data_dim)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, label: float | torch.Tensor) -> torch.Tensor:
        """Predicts the noise.

        Args:
            x_t: noised sample ``[*B, data_dim]``.
            t: integer timesteps ``[*B]`` in ``[0, num_timesteps)``.
            label: class label, a float or a tensor broadcastable to ``[*B]`` (or ``[*B, 1]``).

        Returns:
            The predicted noise ``[*B, data_dim]``.
        """
        label = torch.as_tensor(label, dtype=x_t.dtype, device=x_t.device)
        if label.ndim == x_t.ndim:  # [*B, 1] -> [*B]
            label = label.squeeze(-1)
        c = label.unsqueeze(-1).expand(*x_t.shape[:-1], self.label_dim)
        h = torch.cat([x_t, c], dim=-1)
        for layer, embedding in zip(self.hidden_layers, self.time_embeddings):
            h = torch.relu(layer(h) + embedding(t))
        return self.output_layer(h)


def sinusoidal_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer-style sinusoidal embedding of (integer or float) timesteps.

    Returns ``[*t.shape, dim]`` = ``cat(sin(t * w), cos(t * w))`` with ``dim // 2`` geometric frequencies
    ``w_k = 10000 ** (-k / (dim // 2 - 1))``.

    Examples:
        >>> sinusoidal_embedding(torch.tensor([0, 3]), 16).shape
        torch.Size([2, 16])
        >>> sinusoidal_embedding(torch.tensor([0]), 4)
        tensor([[0., 0., 1., 1.]])
    """
    half = dim // 2
    if half < 2:
        raise ValueError(f"dim must be >= 4, got {dim}.")
    freqs = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000.0) / (half - 1)))
    angles = t.to(torch.get_default_dtype()).unsqueeze(-1) * freqs
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class UnconditionalDenoiser(nn.Module):
    """DiffAIL's unconditional epsilon-predictor.

    Time embedding: sinusoidal (``time_dim`` = 16) -> Linear(16, 32) -> Mish -> Linear(32, 16),
    concatenated to ``x_t``; then ``depth`` hidden layers Linear + Mish and a linear output.

    Args:
        data_dim: size of ``x``.

    Keyword Args:
        hidden: hidden width. Default 256 (DiffAIL Hopper; Walker used 128).
        depth: number of hidden layers. Default 3 (DiffAIL).
        time_dim: size of the time embedding. Default 16.
        activation: the hidden layers' (and the time MLP's) activation. Default ``nn.Mish`` (DiffAIL); SMILING's
            score models use ``nn.LeakyReLU``.

    Examples:
        >>> net = UnconditionalDenoiser(5, hidden=32)
        >>> net(torch.randn(4, 5), torch.randint(0, 10, (4,))).shape
        torch.Size([4, 5])
    """

    def __init__(self, data_dim: int, *, hidden: int = 256, depth: int = 3, time_dim: int = 16,
                 activation: type[nn.Module] = nn.Mish) -> None:
        super().__init__()
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}.")
        self.time_dim = time_dim
        self.time_mlp = nn.Sequential(nn.Linear(time_dim, 2 * time_dim), activation(),
                                      nn.Linear(2 * time_dim, time_dim))
        layers: list[nn.Module] = []
        width = data_dim + time_dim
        for _ in range(depth):
            layers += [nn.Linear(width, hidden), activation()]
            width = hidden
        self.body = nn.Sequential(*layers)
        self.output_layer = nn.Linear(hidden, data_dim)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Predicts the noise ``[*B, data_dim]`` from ``x_t`` ``[*B, data_dim]`` and timesteps ``t`` ``[*B]``."""
        emb = self.time_mlp(sinusoidal_embedding(t, self.time_dim).to(x_t.dtype))
        return self.output_layer(self.body(torch.cat([x_t, emb], dim=-1)))


class MLP(nn.Sequential):
    """A plain MLP: hidden layers ``Linear + activation``, then a linear output (or none: a trunk).

    The one MLP builder of the library: the GAIL discriminator, and the PPO actor's and critic's trunks
    (:mod:`edail_trl.policies`, orthogonal ``init``).

    Args:
        in_dim: input size.
        out_dim: output size. Default 1 (a logit); None: no output layer (a trunk ending in an activation).

    Keyword Args:
        hidden: hidden width, or a list of widths (then ``depth`` is ignored). Default 256.
        depth: number of hidden layers (0 gives a single Linear). Default 2.
        activation: activation class. Default :class:`torch.nn.Tanh`.
        init: applied to each ``Linear`` as soon as it is built (e.g. an orthogonal init); None: PyTorch's.

    Examples:
        >>> MLP(5, hidden=8, depth=1)(torch.randn(3, 5)).shape
        torch.Size([3, 1])
        >>> MLP(4, None, hidden=[8, 6])(torch.zeros(2, 4)).shape
        torch.Size([2, 6])
    """

    def __init__(
        self, in_dim: int, out_dim: int | None = 1, *, hidden: int | Sequence[int] = 256, depth: int = 2,
        activation: type[nn.Module] = nn.Tanh, init: Callable[[nn.Linear], Any] | None = None,
    ) -> None:
        if depth < 0:
            raise ValueError(f"depth must be >= 0, got {depth}.")
        widths = [hidden] * depth if isinstance(hidden, int) else list(hidden)

        def linear(i: int, o: int) -> nn.Linear:
            layer = nn.Linear(i, o)
            if init is not None:
                init(layer)
            return layer

        layers: list[nn.Module] = []
        width = in_dim
        for w in widths:
            layers += [linear(width, w), activation()]
            width = w
        if out_dim is not None:
            layers.append(linear(width, out_dim))
        super().__init__(*layers)
