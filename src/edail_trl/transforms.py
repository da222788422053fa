"""EDAIL's reward transform :class:`AsymmetricReward` (Eq. 8); its companion, the split :class:`ExploratorySplit`
(Eq. 3-4), is in :mod:`edail_trl.exploration`.

Both read the pair's ``"disc_logit"`` when present (so D is evaluated once per pair per iteration and shared
by the reward and the split) and otherwise run their ``discriminator`` under ``no_grad`` and write it. Three
ways to use them:

(a) appended to a ``TransformedEnv``: ``_step`` reads ``(s_t, a_t)`` from the root tensordict. Their outputs
    (``("next","reward")``, ``("next","env_reward")``, ``("next","exploratory")``) are declared in the *reward*
    spec: they belong to the transition and must not be carried to the next root by ``step_mdp``. Hence
    ``env.reward_key`` raises (several reward keys; ``env.reward_keys`` is sorted, so ``reward_keys[0]`` is
    ``"env_reward"``): name the key explicitly. Put ``RewardSum`` *before* them so that ``episode_reward``
    sums the env reward. Inside one ``Compose`` the logit computed by the first is reused by the second.
    D is the one from before this iteration's update (collection time).
(b) on a collector batch (``transform(batch)`` or ``Collector(postproc=...)``): ``forward``. This is the
    reference's order (collect, update D, then reward and split with the updated D).
(c) as a replay-buffer transform: ``forward`` on each sample.
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Unbounded
from torchrl.envs import Transform

from edail_trl.discriminators import ensure_logit
from edail_trl.rewards import (DiscountedReturnNormalizer, airl_reward, asymmetric_reward, gail_reward, log_d_reward,
                               standardized_reward)

__all__ = ["AsymmetricReward", "REWARD_MAPS"]

# Name -> logit-to-reward map of edail_trl.rewards (the formulas live there only). "asymmetric" is the only map
# that takes the bias b; the others are parameter-free.
REWARD_MAPS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "airl": airl_reward,      # log D - log(1 - D) = logit (Eq. 2; "asymmetric" with b = 0)
    "gail": gail_reward,      # -log(1 - D) = softplus(logit) (GAIL, DiffAIL)
    "log_d": log_d_reward,    # log D = -softplus(-logit)
    "standardized": standardized_reward,  # SMILING: its score z-scored over the batch, x 0.1
}


def _under_next(key: NestedKey, name: str) -> NestedKey:
    """The part of ``("next", *rest)`` relative to the ``"next"`` sub-tensordict."""
    key = unravel_key(key)
    if isinstance(key, str) or key[0] != "next":
        raise ValueError(f"{name} must be a key under 'next' (e.g. ('next', 'reward')), got {key!r}.")
    return unravel_key(key[1:])


class AsymmetricReward(Transform):
    """Writes EDAIL's reward ``r = disc_logit + b`` (Eq. 8), or another logit map, to ``("next", "reward")``.

    ``reward_map`` picks the map of :mod:`edail_trl.rewards`: ``"asymmetric"`` (default, ``logit + b``: EDAIL,
    and DRAIL / AIRL with ``b = 0``), ``"gail"`` (``-log(1 - D) = softplus(logit)``: GAIL and DiffAIL),
    ``"airl"`` (``logit``), ``"log_d"`` (``log D``) or any callable ``logit -> reward``. Only ``"asymmetric"``
    takes the bias; the others require ``bias=0``. Everything else (env-reward copy, return normalisation,
    the three modes) is the same for every map.

    The env's reward is first copied to ``("next", "env_reward")`` (only if that entry is absent, so applying
    the transform twice keeps the true env reward). Stock ``GAE`` / ``ClipPPOLoss`` read ``("next", "reward")``,
    so they need no ``set_keys``.

    Return normalisation (``normalize_returns=True``, the reference's ``--drail-reward-norm``):
    :class:`~edail_trl.rewards.DiscountedReturnNormalizer` (submodule ``return_normalizer``) divides the
    reward, ``b`` included, by the running std of its per-env discounted return, without subtracting a mean.
    Time is the *last* batch dim (``[n_envs, T]`` from a collector; a 1-D batch is one env's trajectory ``[T]``;
    in an env every ``_step`` is one time step), so shuffled replay-buffer samples should not be normalised.
    Its statistics update on every call unless :meth:`freeze` was called (not tied to ``train()`` /
    ``eval()``: TorchRL switches a transform to eval mode when it joins an env or a ``Compose``).

    Args:
        bias: the shift ``b`` (Table I: 0.4 or 3). Default 0 (the AIRL / DRAIL reward, Eq. 2).

    Keyword Args:
        reward_map: ``"asymmetric"``, ``"gail"``, ``"airl"``, ``"log_d"``, ``"standardized"`` (SMILING: over the
            whole batch, so for collector batches, not step by step) or a callable. Default ``"asymmetric"``.
        discriminator: used when the input has no ``logit_key`` entry. Default None.
        logit_key: Default ``"disc_logit"``.
        reward_key: where the IL reward goes, under ``"next"``. Default ``("next", "reward")``.
        env_reward_key: where the env reward is kept, or None to not keep it. Default ``("next", "env_reward")``.
        done_key: read by the return normalisation. Default ``("next", "done")``.
        normalize_returns: Default False.
        gamma: discount of the running return. Default 0.99.
        eps: Default 1e-8.
        return_start: where the running return starts, ``"first_reward"`` (default, the reference's: its first
            value is ``(1 + gamma) r_0``) or ``"zero"`` (the recipes' ``--reward-norm-start`` default;
            :class:`~edail_trl.rewards.DiscountedReturnNormalizer`).

    Examples:
        >>> from tensordict import TensorDict
        >>> batch = TensorDict(disc_logit=torch.tensor([[-1.0], [2.0]]),
        ...                    next=TensorDict(reward=torch.zeros(2, 1), batch_size=[2]), batch_size=[2])
        >>> AsymmetricReward(0.4)(batch)["next", "reward"]
        tensor([[-0.6000],
                [ 2.4000]])
        >>> AsymmetricReward(reward_map="gail")(batch.exclude(("next", "env_reward")))["next", "reward"]
        tensor([[0.3133],
                [2.1269]])
    """

    def __init__(
        self, bias: float = 0.0, *, reward_map: str | Callable[[torch.Tensor], torch.Tensor] = "asymmetric",
        discriminator: TensorDictModuleBase | None = None,
        logit_key: NestedKey = "disc_logit", reward_key: NestedKey = ("next", "reward"),
        env_reward_key: NestedKey | None = ("next", "env_reward"), done_key: NestedKey = ("next", "done"),
        normalize_returns: bool = False, gamma: float = 0.99, eps: float = 1e-8,
        return_start: str = "first_reward",
    ) -> None:
        if isinstance(reward_map, str):
            if reward_map != "asymmetric" and reward_map not in REWARD_MAPS:
                raise ValueError(f"unknown reward_map {reward_map!r}; valid: asymmetric, {', '.join(REWARD_MAPS)} "
                                 "or a callable logit -> reward.")
        elif not callable(reward_map):
            raise TypeError(f"reward_map must be a name or a callable, got {type(reward_map).__name__}.")
        if reward_map != "asymmetric" and float(bias) != 0.0:
            raise ValueError(f"bias={bias} is only used by reward_map='asymmetric' (logit + b); "
                             f"reward_map={reward_map!r} takes no bias.")
        self.reward_map = reward_map
        self._reward_rel = _under_next(reward_key, "reward_key")
        self._env_reward_rel = None if env_reward_key is None else _under_next(env_reward_key, "env_reward_key")
        self._done_rel = _under_next(done_key, "done_key")
        out_keys = [self._reward_rel] + ([] if self._env_reward_rel is None else [self._env_reward_rel])
        super().__init__(in_keys=[logit_key], out_keys=out_keys)
        self.bias, self.logit_key, self.discriminator = bias, logit_key, discriminator
        self.reward_key, self.env_reward_key, self.done_key = unravel_key(reward_key), env_reward_key, done_key
        self.normalize_returns, self.gamma, self.eps = normalize_returns, gamma, eps
        self.return_normalizer = (DiscountedReturnNormalizer(gamma, eps, start=return_start) if normalize_returns
                                  else None)

    def reward(self, logit: torch.Tensor) -> torch.Tensor:
        """The unnormalised reward of ``logit`` under ``reward_map``."""
        if self.reward_map == "asymmetric":
            return asymmetric_reward(logit, self.bias)
        fn = REWARD_MAPS[self.reward_map] if isinstance(self.reward_map, str) else self.reward_map
        return fn(logit)

    def freeze(self) -> AsymmetricReward:
        """Stops updating the return statistics and ``R`` (e.g. for evaluation); see :meth:`unfreeze`."""
        if self.return_normalizer is not None:
            self.return_normalizer.frozen = True
        return self

    def unfreeze(self) -> AsymmetricReward:
        if self.return_normalizer is not None:
            self.return_normalizer.frozen = False
        return self

    def _write(self, tensordict: TensorDictBase, logit: torch.Tensor, reward_key: NestedKey,
               env_reward_key: NestedKey | None, done_key: NestedKey, time_dim: int | None) -> None:
        """Writes the reward into ``tensordict`` (the batch, or the ``"next"`` sub-tensordict in an env)."""
        env_reward = tensordict.get(reward_key, None)
        r = self.reward(logit)
        if env_reward is not None:
            if env_reward_key is not None and env_reward_key not in tensordict.keys(True):
                tensordict.set(env_reward_key, env_reward)
            r = r.reshape(env_reward.shape).to(env_reward.dtype)
        if self.return_normalizer is not None:
            done = tensordict.get(done_key, None)
            if done is None:
                raise KeyError(f"AsymmetricReward(normalize_returns=True) needs {done_key!r} in the batch.")
            r = self.return_normalizer(r, done, time_dim)
        tensordict.set(reward_key, r)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        logit = ensure_logit(tensordict, self.logit_key, self.discriminator, type(self).__name__)
        self._write(next_tensordict, logit, self._reward_rel, self._env_reward_rel, self._done_rel, None)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        logit = ensure_logit(tensordict, self.logit_key, self.discriminator, type(self).__name__)
        time_dim = tensordict.ndim - 1 if tensordict.ndim else None  # time is the last batch dim
        self._write(tensordict, logit, self.reward_key, self.env_reward_key, self.done_key, time_dim)
        return tensordict

    def transform_reward_spec(self, reward_spec):
        if self._reward_rel not in reward_spec.keys(True, True):
            raise KeyError(f"AsymmetricReward: the env has no reward entry {self._reward_rel!r}.")
        base = reward_spec[self._reward_rel]
        if self._env_reward_rel is not None:
            reward_spec[self._env_reward_rel] = base.clone()
        reward_spec[self._reward_rel] = Unbounded(shape=base.shape, dtype=base.dtype, device=base.device)
        return reward_spec

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # state dicts saved before the normaliser was its own module hold its entries at this level; the committed
        # tests/golden/tuned_checkpoint_1024.pt is one (tests/test_golden.py resumes it)
        for old in [k for k in state_dict if k.startswith((prefix + "return_rms.", prefix + "running_return"))]:
            state_dict[prefix + "return_normalizer." + old[len(prefix):]] = state_dict.pop(old)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def __repr__(self) -> str:
        name = self.reward_map if isinstance(self.reward_map, str) else getattr(self.reward_map, "__name__", "?")
        return (f"{type(self).__name__}(bias={self.bias}, reward_map={name!r}, logit_key={self.logit_key!r}, "
                f"reward_key={self.reward_key!r}, normalize_returns={self.normalize_returns})")
