"""Discriminators: TensorDict modules that read a state-action pair and write its logit.

Every discriminator reads ``in_keys = [observation_key, action_key]`` (defaults ``"observation"``,
``"action"``; nested keys allowed), concatenates them in that order and writes ``"disc_logit"``
``[*B, 1]``. ``D = sigmoid(disc_logit)`` everywhere, with expert = 1.

* :class:`DiffusionDiscriminator` -- DRAIL / EDAIL: ``disc_logit = L_diff(c-) - L_diff(c+)`` (Eq. 6).
* :class:`DiffAILDiscriminator` -- DiffAIL: ``D = exp(-L_diff)``, unconditional.
* :class:`MLPLogitDiscriminator` -- GAIL: an MLP on ``concat(s, a)``.

Observation normalisation is shared with the policy, never done here:

* the recipe's ``VecNormV2(in_keys=["observation"])`` normalises ``observation`` in the env, so collected
  batches (agent pairs) hold normalised observations;
* expert batches are normalised with the same live statistics, without updating them, by
  :func:`~edail_trl.normalization.normalize_observation` ``(expert_td, vecnorm)`` each time they are sampled (the reference does the
  same with ``obsfilt(state, update=False)``);
* exploratory pairs are stored already normalised (with the statistics at collection time) and are not
  re-normalised later, as in the reference.

Actions are never normalised (the raw, unclipped Gaussian sample, as the reference).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torch import nn

from edail_trl.diffusion import cosine_alpha_bar, denoising_loss, linear_alpha_bar, q_sample, sample_timesteps
from edail_trl.nets import MLP, ConditionalDenoiser, UnconditionalDenoiser

__all__ = [
    "DiffusionDiscriminator", "DiffAILDiscriminator", "MLPLogitDiscriminator", "DrawAveragedLogit",
    "drail_logit", "diffail_logit", "ensure_logit",
]


def drail_logit(loss_expert: torch.Tensor, loss_agent: torch.Tensor) -> torch.Tensor:
    """Logit of DRAIL's discriminator, paper Eq. (6).

    ``D = exp(-L+) / (exp(-L+) + exp(-L-)) = sigmoid(L- - L+)``, so the logit is ``L- - L+``, where
    ``L+ = L_diff(s, a, c+)`` (expert label) and ``L- = L_diff(s, a, c-)`` (agent label).

    Examples:
        >>> drail_logit(torch.tensor([0.2]), torch.tensor([0.5]))
        tensor([0.3000])
    """
    return loss_agent - loss_expert


def diffail_logit(loss: torch.Tensor) -> torch.Tensor:
    """Logit of DiffAIL's ``D = exp(-L)`` (``L >= 0``), computed without forming ``D``.

    ``log D - log(1 - D) = -L - log(1 - exp(-L)) = -log(expm1(L))``. For ``L > 1`` we use
    ``log(expm1(L)) = L + log1p(-exp(-L))`` (no overflow); ``L`` is clamped below at the smallest normal
    float, so ``L -> 0`` gives a large finite logit (~87 in float32) instead of ``+inf``. Both branches get
    safe inputs so the gradient has no NaN.

    Examples:
        >>> diffail_logit(torch.tensor([0.0, 0.5, 100.0])).tolist()  # doctest: +ELLIPSIS
        [87.33..., 0.4327..., -100.0]
    """
    loss = loss.clamp_min(torch.finfo(loss.dtype).tiny)
    big = loss > 1.0
    small_in = torch.where(big, torch.ones_like(loss), loss)
    big_in = torch.where(big, loss, torch.ones_like(loss))
    log_expm1 = torch.where(big, big_in + torch.log1p(-torch.exp(-big_in)), torch.log(torch.expm1(small_in)))
    return -log_expm1


class _PairDiscriminator(TensorDictModuleBase):
    """Reads ``(observation, action)``, writes a logit. Subclasses implement :meth:`logit`."""

    def __init__(self, obs_dim: int, act_dim: int, observation_key: NestedKey, action_key: NestedKey,
                 out_key: NestedKey) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.in_keys = [observation_key, action_key]
        self.out_keys = [out_key]

    def pair(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Returns ``concat(observation, action)`` ``[*B, obs_dim + act_dim]`` from ``tensordict``."""
        parts = []
        for key in self.in_keys:
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(
                    f"{type(self).__name__}: key {key!r} not found in the tensordict "
                    f"(keys: {list(tensordict.keys(True, True))})."
                )
            parts.append(value)
        x = torch.cat(parts, dim=-1)
        if x.shape[-1] != self.obs_dim + self.act_dim:
            raise ValueError(
                f"{type(self).__name__}: expected obs_dim + act_dim = {self.obs_dim} + {self.act_dim} features, "
                f"got {x.shape[-1]} from keys {self.in_keys}."
            )
        return x.to(next(self.parameters()).dtype)

    def logit(self, x: torch.Tensor) -> torch.Tensor:
        """Logit ``[*B, 1]`` of concatenated pairs ``x`` ``[*B, obs_dim + act_dim]``."""
        raise NotImplementedError

    @dispatch(auto_batch_size=False)
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``out_keys[0]`` (the logit) into ``tensordict`` and returns it."""
        tensordict.set(self.out_keys[0], self.logit(self.pair(tensordict)))
        return tensordict


class DiffusionDiscriminator(_PairDiscriminator):
    """DRAIL / EDAIL conditional-diffusion discriminator.

    ``disc_logit = L_diff(s, a, c-) - L_diff(s, a, c+)`` (Eq. 6, :func:`drail_logit`), with cosine schedule
    ``T = 1000``. Each class branch is a separate call with its own ``(t, eps)`` draw, as in the reference, so
    ``D`` is a noisy estimate; ``num_samples = K`` averages each branch over ``K`` draws.

    Args:
        obs_dim: observation size.
        act_dim: action size.

    Keyword Args:
        hidden: hidden width of the denoiser. Default 1024.
        depth: hidden layers computed by the denoiser (Table I "5" -> 3, HandRotate "3" -> 1; see
            :class:`~edail_trl.nets.ConditionalDenoiser`). Default 3.
        label_dim: size of the label vector. Default 10.
        num_timesteps: diffusion steps ``T``. Default 1000.
        num_samples: ``(t, eps)`` draws averaged per branch. Default 1 (reference).
        antithetic: antithetic timesteps (DRAIL) instead of independent ones (EDAIL). Default False.
        common_noise: evaluate both branches on the same ``(t, eps)`` draws (common random numbers) in one
            batched call, instead of the reference's independent draws. Default False (reference).
        observation_key, action_key: input keys. Defaults ``"observation"``, ``"action"``.
        out_key: output key. Default ``"disc_logit"``.

    Attributes:
        denoiser: the :class:`~edail_trl.nets.ConditionalDenoiser` (a separate ``nn.Module``).
        generator: optional ``torch.Generator`` used for the ``(t, eps)`` draws (None = global RNG).

    Examples:
        >>> from tensordict import TensorDict
        >>> disc = DiffusionDiscriminator(3, 2, hidden=32, depth=2)
        >>> td = TensorDict(observation=torch.randn(8, 3), action=torch.randn(8, 2), batch_size=[8])
        >>> disc(td)["disc_logit"].shape
        torch.Size([8, 1])
        >>> disc(observation=torch.randn(4, 3), action=torch.randn(4, 2)).shape  # keyword call -> tensor
        torch.Size([4, 1])
    """

    def __init__(
        self, obs_dim: int, act_dim: int, *, hidden: int = 1024, depth: int = 3, label_dim: int = 10,
        num_timesteps: int = 1000, num_samples: int = 1, antithetic: bool = False,
        common_noise: bool = False,
        observation_key: NestedKey = "observation", action_key: NestedKey = "action",
        out_key: NestedKey = "disc_logit",
    ) -> None:
        super().__init__(obs_dim, act_dim, observation_key, action_key, out_key)
        self.common_noise = common_noise
        self.denoiser = ConditionalDenoiser(
            obs_dim + act_dim, hidden=hidden, depth=depth, label_dim=label_dim, num_timesteps=num_timesteps
        )
        self.register_buffer("alpha_bar", cosine_alpha_bar(num_timesteps), persistent=False)
        self.num_samples, self.antithetic = num_samples, antithetic
        self.generator: torch.Generator | None = None

    def diffusion_losses(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(L+, L-)``, each ``[*B, 1]``: the denoising losses with the expert and the agent label."""
        if self.common_noise:
            return self._common_noise_losses(x)
        kwargs = dict(num_samples=self.num_samples, antithetic=self.antithetic, generator=self.generator)
        loss_expert = denoising_loss(self.denoiser, x, 1.0, self.alpha_bar, **kwargs)
        loss_agent = denoising_loss(self.denoiser, x, 0.0, self.alpha_bar, **kwargs)
        return loss_expert, loss_agent

    def _common_noise_losses(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both branches on the same ``(t, eps)`` draws (common random numbers), in one batched call.

        ``E[L- - L+]`` is unchanged, but the draw-to-draw noise that the two branches share cancels in the
        logit instead of dominating it: the logit then only measures how the label changes the denoising.
        """
        batch_shape, dim = x.shape[:-1], x.shape[-1]
        n, k = math.prod(batch_shape), self.num_samples
        x = x.reshape(1, n, dim).expand(k, n, dim).reshape(k * n, dim)
        t = torch.cat([sample_timesteps(n, self.alpha_bar.shape[0], antithetic=self.antithetic,
                                        generator=self.generator, device=x.device) for _ in range(k)])
        noise = torch.randn(x.shape, generator=self.generator, device=x.device, dtype=x.dtype)
        x_t = q_sample(x, t, noise, self.alpha_bar)
        labels = torch.cat([torch.ones(k * n), torch.zeros(k * n)]).to(x)
        eps_hat = self.denoiser(torch.cat([x_t, x_t]), torch.cat([t, t]), labels)
        per_draw = (torch.cat([noise, noise]) - eps_hat).square().mean(-1).reshape(2, k, n).mean(1)
        loss_expert, loss_agent = (v.reshape(*batch_shape, 1) for v in per_draw)
        return loss_expert, loss_agent

    def logit(self, x: torch.Tensor) -> torch.Tensor:
        return drail_logit(*self.diffusion_losses(x))


class DiffAILDiscriminator(_PairDiscriminator):
    """DiffAIL unconditional-diffusion discriminator: ``D = exp(-L_diff(s, a))``.

    Linear schedule with ``T = 10`` (1e-4 to 0.02). The logit ``log D - log(1 - D)`` is computed from ``L`` by
    :func:`diffail_logit`. ``D`` at reward time is the same one-sample (or ``K``-sample) estimate as at
    training time; DiffAIL's code instead averages the per-element ``exp`` over all ``T`` steps for the reward.
    The input order is ``[observation, action]`` (DiffAIL concatenates ``[action, obs]``; for an MLP this is a
    permutation of the first layer).

    Args:
        obs_dim: observation size.
        act_dim: action size.

    Keyword Args:
        hidden: hidden width. Default 256.
        depth: hidden layers. Default 3.
        num_timesteps, beta_start, beta_end: linear schedule. Defaults 10, 1e-4, 0.02.
        num_samples: ``(t, eps)`` draws averaged. Default 1.
        antithetic: antithetic timesteps. Default False.
        observation_key, action_key, out_key: keys, as :class:`DiffusionDiscriminator`.

    Examples:
        >>> disc = DiffAILDiscriminator(3, 2, hidden=16)
        >>> disc(observation=torch.randn(4, 3), action=torch.randn(4, 2)).shape
        torch.Size([4, 1])
    """

    def __init__(
        self, obs_dim: int, act_dim: int, *, hidden: int = 256, depth: int = 3, num_timesteps: int = 10,
        beta_start: float = 1e-4, beta_end: float = 0.02, num_samples: int = 1, antithetic: bool = False,
        observation_key: NestedKey = "observation", action_key: NestedKey = "action",
        out_key: NestedKey = "disc_logit",
    ) -> None:
        super().__init__(obs_dim, act_dim, observation_key, action_key, out_key)
        self.denoiser = UnconditionalDenoiser(obs_dim + act_dim, hidden=hidden, depth=depth)
        self.register_buffer(
            "alpha_bar", linear_alpha_bar(num_timesteps, beta_start, beta_end), persistent=False
        )
        self.num_samples, self.antithetic = num_samples, antithetic
        self.generator: torch.Generator | None = None

    def logit(self, x: torch.Tensor) -> torch.Tensor:
        loss = denoising_loss(
            self.denoiser, x, None, self.alpha_bar,
            num_samples=self.num_samples, antithetic=self.antithetic, generator=self.generator,
        )
        return diffail_logit(loss)


class MLPLogitDiscriminator(_PairDiscriminator):
    """GAIL discriminator: ``disc_logit = MLP(concat(s, a))``.

    Args:
        obs_dim: observation size.
        act_dim: action size.

    Keyword Args:
        hidden: hidden width. Default 64.
        depth: hidden layers (0 = linear). Default 5: with the width, the GAIL discriminator of the DRAIL
            code, which the EDAIL code ships (rlf ``GailDiscrim``, ``--discrim-num-unit 64 --discrim-depth 4``:
            an injection layer and 4 tanh layers).
        activation: activation class. Default :class:`torch.nn.Tanh`.
        observation_key, action_key, out_key: keys, as :class:`DiffusionDiscriminator`.

    Examples:
        >>> disc = MLPLogitDiscriminator(3, 2, hidden=16)
        >>> disc(observation=torch.randn(4, 3), action=torch.randn(4, 2)).shape
        torch.Size([4, 1])
    """

    def __init__(
        self, obs_dim: int, act_dim: int, *, hidden: int = 64, depth: int = 5,
        activation: type[nn.Module] = nn.Tanh, observation_key: NestedKey = "observation",
        action_key: NestedKey = "action", out_key: NestedKey = "disc_logit",
    ) -> None:
        super().__init__(obs_dim, act_dim, observation_key, action_key, out_key)
        self.net = MLP(obs_dim + act_dim, 1, hidden=hidden, depth=depth, activation=activation)

    def logit(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class DrawAveragedLogit(TensorDictModuleBase):
    """Scores pairs with the mean logit of ``num_draws`` calls of a stochastic discriminator.

    A diffusion discriminator's logit is a one-draw Monte-Carlo estimate (one ``(t, eps)`` per pair). On
    FetchPush rollouts, 55-73 % of its variance across pairs was draw noise
    (docs/experiments/reward-draw-noise.md); averaging ``K`` calls divides that part by ``K``. Use it where D
    *scores* pairs (the recipes: for the reward), not inside the loss, which keeps the reference's single draw.
    Same keys as ``module``.

    Args:
        module: a discriminator writing ``out_keys[0]`` (e.g. :class:`DiffusionDiscriminator`).
        num_draws: calls averaged (``>= 1``; 1 is ``module`` itself).

    Examples:
        >>> from tensordict import TensorDict
        >>> disc = DiffusionDiscriminator(3, 2, hidden=16, depth=1)
        >>> td = TensorDict(observation=torch.randn(8, 3), action=torch.randn(8, 2), batch_size=[8])
        >>> _ = torch.manual_seed(0); a = DrawAveragedLogit(disc, 4)(td.clone())["disc_logit"]
        >>> _ = torch.manual_seed(0); draws = [disc(td.clone())["disc_logit"] for _ in range(4)]
        >>> torch.allclose(a, torch.stack(draws).mean(0))
        True
    """

    def __init__(self, module: TensorDictModuleBase, num_draws: int) -> None:
        super().__init__()
        if num_draws < 1:
            raise ValueError(f"DrawAveragedLogit: num_draws must be >= 1, got {num_draws}")
        self.module, self.num_draws = module, num_draws
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)

    @dispatch(auto_batch_size=False)
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.out_keys[0]
        inputs = tensordict.select(*self.in_keys)
        total = sum(self.module(inputs.copy()).get(key) for _ in range(self.num_draws))
        tensordict.set(key, total / self.num_draws)
        return tensordict


def ensure_logit(tensordict: TensorDictBase, key: NestedKey = "disc_logit",
                 discriminator: TensorDictModuleBase | None = None, owner: str = "ensure_logit") -> torch.Tensor:
    """The pairs' logit ``tensordict[key]``; computed by ``discriminator`` under ``no_grad`` and written there
    when absent, so that D is evaluated once per pair and shared by everything that reads it (the reward,
    the exploratory split). ``owner`` names the caller in the error raised without either.

    >>> from tensordict import TensorDict
    >>> td = TensorDict(disc_logit=torch.zeros(2, 1), batch_size=[2])
    >>> ensure_logit(td).shape
    torch.Size([2, 1])
    """
    logit = tensordict.get(key, None)
    if logit is None:
        if discriminator is None:
            raise KeyError(f"{owner}: no {key!r} entry in the tensordict and no discriminator to compute it.")
        with torch.no_grad():
            pairs = tensordict.select(*discriminator.in_keys, strict=False)
            logit = discriminator(pairs).get(discriminator.out_keys[0])
        tensordict.set(key, logit)
    return logit
