"""EDAIL's TorchRL transforms: :class:`AsymmetricReward` (Eq. 8) and :class:`ExploratorySplit` (Eq. 3-4).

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

import warnings
from typing import Callable, Iterator

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Binary, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import Transform
from torchrl.envs.transforms import RunningMeanStd

from edail_trl.objectives import exploratory_mask, exploratory_threshold
from edail_trl.rewards import airl_reward, asymmetric_reward, gail_reward, log_d_reward

__all__ = ["AsymmetricReward", "ExploratorySplit", "REWARD_MAPS"]

# Name -> logit-to-reward map of edail_trl.rewards (the formulas live there only). "asymmetric" is the only map
# that takes the bias b; the others are parameter-free.
REWARD_MAPS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "airl": airl_reward,      # log D - log(1 - D) = logit (Eq. 2; "asymmetric" with b = 0)
    "gail": gail_reward,      # -log(1 - D) = softplus(logit) (GAIL, DiffAIL)
    "log_d": log_d_reward,    # log D = -softplus(-logit)
}


def _under_next(key: NestedKey, name: str) -> NestedKey:
    """The part of ``("next", *rest)`` relative to the ``"next"`` sub-tensordict."""
    key = unravel_key(key)
    if isinstance(key, str) or key[0] != "next":
        raise ValueError(f"{name} must be a key under 'next' (e.g. ('next', 'reward')), got {key!r}.")
    return unravel_key(key[1:])


def _get_logit(tensordict: TensorDictBase, key: NestedKey, discriminator: TensorDictModuleBase | None,
               owner: str) -> torch.Tensor:
    logit = tensordict.get(key, None)
    if logit is None:
        if discriminator is None:
            raise KeyError(f"{owner}: no {key!r} entry in the tensordict and no discriminator to compute it.")
        with torch.no_grad():
            pairs = tensordict.select(*discriminator.in_keys, strict=False)
            logit = discriminator(pairs).get(discriminator.out_keys[0])
        tensordict.set(key, logit)
    return logit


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

    Return normalisation (``normalize_returns=True``, the reference's ``--drail-reward-norm``): a per-env
    discounted return ``R <- R * gamma * (1 - done_prev) + r`` feeds a running mean/var (parallel update,
    ``RunningMeanStd``) after every step, and the reward becomes ``r / sqrt(var(R) + eps)``: no mean
    subtraction, ``b`` added before the division. Time is the *last* batch dim (``[n_envs, T]`` from a
    collector; a 1-D batch is one env's trajectory ``[T]``; in an env every ``_step`` is one time step), so
    shuffled replay-buffer samples should not be normalised. The return starts at 0 (the reference starts it
    at the first reward). Statistics and ``R`` update on every call unless :meth:`freeze` was called (not
    tied to ``train()`` / ``eval()``: TorchRL switches a transform to eval mode when it joins an env or a
    ``Compose``); all are buffers (``R`` is sized on first use and restored by ``load_state_dict``).

    Args:
        bias: the shift ``b`` (Table I: 0.4 or 3). Default 0 (the AIRL / DRAIL reward, Eq. 2).

    Keyword Args:
        reward_map: ``"asymmetric"``, ``"gail"``, ``"airl"``, ``"log_d"`` or a callable. Default ``"asymmetric"``.
        discriminator: used when the input has no ``logit_key`` entry. Default None.
        logit_key: Default ``"disc_logit"``.
        reward_key: where the IL reward goes, under ``"next"``. Default ``("next", "reward")``.
        env_reward_key: where the env reward is kept, or None to not keep it. Default ``("next", "env_reward")``.
        done_key: read by the return normalisation. Default ``("next", "done")``.
        normalize_returns: Default False.
        gamma: discount of the running return. Default 0.99.
        eps: Default 1e-8.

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
        self.normalize_returns, self.gamma, self.eps, self.frozen = normalize_returns, gamma, eps, False
        if normalize_returns:
            self.return_rms = RunningMeanStd(shape=())
            self.register_buffer("running_return", torch.zeros(0))

    def reward(self, logit: torch.Tensor) -> torch.Tensor:
        """The unnormalised reward of ``logit`` under ``reward_map``."""
        if self.reward_map == "asymmetric":
            return asymmetric_reward(logit, self.bias)
        fn = REWARD_MAPS[self.reward_map] if isinstance(self.reward_map, str) else self.reward_map
        return fn(logit)

    def _normalize_step(self, r: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """One time step ``r``, ``done`` ``[*n_envs, 1]``."""
        if self.running_return.shape != r.shape:
            if self.running_return.numel():
                warnings.warn(f"AsymmetricReward: batch of envs changed from {tuple(self.running_return.shape)} "
                              f"to {tuple(r.shape)}; the running return restarts at 0.")
            self.running_return = torch.zeros_like(r)
        ret = self.running_return * self.gamma + r
        if not self.frozen:
            self.return_rms.update(ret)
            self.running_return = ret * (~done.reshape(r.shape).bool())
        return r / torch.sqrt(self.return_rms.var + self.eps)

    def freeze(self) -> AsymmetricReward:
        """Stops updating the return statistics and ``R`` (e.g. for evaluation); see :meth:`unfreeze`."""
        self.frozen = True
        return self

    def unfreeze(self) -> AsymmetricReward:
        self.frozen = False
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
        if self.normalize_returns:
            done = tensordict.get(done_key, None)
            if done is None:
                raise KeyError(f"AsymmetricReward(normalize_returns=True) needs {done_key!r} in the batch.")
            if time_dim is None:
                r = self._normalize_step(r, done)
            else:
                r = torch.stack([self._normalize_step(r_t, d_t)
                                 for r_t, d_t in zip(r.unbind(time_dim), done.unbind(time_dim))], time_dim)
        tensordict.set(reward_key, r)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        logit = _get_logit(tensordict, self.logit_key, self.discriminator, type(self).__name__)
        self._write(next_tensordict, logit, self._reward_rel, self._env_reward_rel, self._done_rel, None)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        logit = _get_logit(tensordict, self.logit_key, self.discriminator, type(self).__name__)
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
        key = prefix + "running_return"
        if self.normalize_returns and key in state_dict:  # lazily sized buffer: adopt the saved shape
            self.running_return = torch.zeros_like(state_dict[key], device=self.running_return.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def __repr__(self) -> str:
        name = self.reward_map if isinstance(self.reward_map, str) else getattr(self.reward_map, "__name__", "?")
        return (f"{type(self).__name__}(bias={self.bias}, reward_map={name!r}, logit_key={self.logit_key!r}, "
                f"reward_key={self.reward_key!r}, normalize_returns={self.normalize_returns})")


class ExploratorySplit(Transform):
    """Marks exploratory pairs ``D >= tau`` (Eq. 3) and keeps the latest ones in a FIFO buffer.

    ``forward`` writes the bool mask ``"exploratory"`` ``[*B, 1]`` (same batch shape; negatives are
    ``~mask``) and appends the exploratory rows (only ``pair_keys``) to a bounded FIFO
    ``TensorDictReplayBuffer(LazyTensorStorage(capacity))``. For a ``[*B, T]`` batch (time last) rows enter in
    time-major order (step by step, env by env), like the reference, so eviction drops the oldest steps.
    ``>=`` as the reference code (the paper writes ``>``). The threshold ``tau`` starts at ``tau_min`` and is
    set by :meth:`update_tau` from the mean D on expert pairs (Eq. 4, :func:`exploratory_threshold`).

    In an env (mode (a)) the mask of ``(s_t, a_t)`` goes to ``("next", "exploratory")`` (declared in the reward
    spec, so ``step_mdp`` does not carry it to the next root); in modes (b)/(c) to the root ``"exploratory"``.
    As a replay-buffer transform a pair sampled twice is pushed twice.

    ``state_dict`` holds ``tau`` and the buffer (contents and write cursor), so a checkpoint restores the
    exploratory set exactly.

    ``support_margin`` (an option the paper lacks; default None, off): a pair is exploratory only if every
    entry of its ``support_key`` lies within the box of the reference observations given to
    :meth:`update_support` (the expert's, in the batch's units), widened by ``support_margin`` on each side.
    Outside the expert data, D's score is an extrapolation, and a pair admitted there is then trained as a
    positive, which raises D there further (docs/concepts.md, deviation 20).

    ``admit_key`` (an option the paper lacks; default None, off): a pair is exploratory only where the bool
    entry ``admit_key`` (``[*B]`` or ``[*B, 1]``, written by the caller, e.g. from a task's
    :func:`~edail_trl.envs.admissible_rule`) is True. It keeps states no expert can be in (a FetchPush block
    fallen off the table) out of the positive class (docs/concepts.md, deviation 21).

    Keyword Args:
        tau_min: lower bound of ``tau``, in ``[0, 1]``. Default 0.9 (reference).
        capacity: FIFO size. Default 1024, the reference's (next to a ``#4096`` comment there).
        discriminator: used when the input has no ``logit_key`` entry. Default None.
        logit_key: Default ``"disc_logit"``.
        mask_key: Default ``"exploratory"``.
        pair_keys: keys stored in the buffer. Default: the discriminator's ``in_keys``, else
            ``["observation", "action"]``.
        device: storage device of the buffer. Default ``"auto"`` (the device of the first pairs stored).
        support_margin: widening of the support box, in the observation's units; None (default) disables the
            support test.
        support_key: the entry tested against the support box. Default ``"observation"``.
        admit_key: bool entry that must be True for a pair to be exploratory; None (default) disables it.

    Examples:
        >>> from tensordict import TensorDict
        >>> split = ExploratorySplit(tau_min=0.5, capacity=8)
        >>> batch = TensorDict(disc_logit=torch.tensor([[-1.0], [0.0], [3.0]]), observation=torch.arange(3.0)[:, None],
        ...                    action=torch.zeros(3, 1), batch_size=[3])
        >>> split(batch)["exploratory"].squeeze(-1)
        tensor([False,  True,  True])
        >>> len(split), split.contents()["observation"].squeeze(-1)
        (2, tensor([1., 2.]))
        >>> split.update_tau(0.95), split.sample(4)["observation"].shape
        (0.95, torch.Size([4, 1]))
        >>> gated = ExploratorySplit(tau_min=0.5, support_margin=0.5)
        >>> gated.update_support(torch.tensor([[0.0], [1.0]]))   # expert observations span [0, 1]
        >>> gated(batch)["exploratory"].squeeze(-1)               # observation 2.0 lies outside [-0.5, 1.5]
        tensor([False,  True, False])
        >>> admitting = ExploratorySplit(tau_min=0.5, admit_key="admissible")
        >>> admitting(batch.set("admissible", torch.tensor([True, False, True])))["exploratory"].squeeze(-1)
        tensor([False, False,  True])
    """

    def __init__(
        self, *, tau_min: float = 0.9, capacity: int = 1024, discriminator: TensorDictModuleBase | None = None,
        logit_key: NestedKey = "disc_logit", mask_key: NestedKey = "exploratory",
        pair_keys: list[NestedKey] | None = None, device: torch.device | str = "auto",
        support_margin: float | None = None, support_key: NestedKey = "observation",
        admit_key: NestedKey | None = None,
    ) -> None:
        if not 0.0 <= tau_min <= 1.0:
            raise ValueError(f"tau_min must be in [0, 1], got {tau_min}.")
        if support_margin is not None and not support_margin >= 0.0:
            raise ValueError(f"support_margin must be >= 0 or None, got {support_margin}.")
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive int, got {capacity!r}.")
        super().__init__(in_keys=[logit_key], out_keys=[mask_key])
        self.tau_min, self.capacity, self.logit_key, self.mask_key = tau_min, capacity, logit_key, mask_key
        self.discriminator = discriminator
        if pair_keys is None:
            pair_keys = list(discriminator.in_keys) if discriminator is not None else ["observation", "action"]
        self.pair_keys = list(pair_keys)
        self.register_buffer("_tau", torch.tensor(float(tau_min), dtype=torch.float64))
        self._buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=device))
        self.support_margin, self.support_key = support_margin, support_key
        self._support: tuple[torch.Tensor, torch.Tensor] | None = None  # (low, high), set by update_support
        self.admit_key = admit_key

    @property
    def tau(self) -> float:
        """The current threshold."""
        return float(self._tau)

    def update_tau(self, mean_expert_d: float | torch.Tensor) -> float:
        """Sets ``tau = clip(mean_expert_d, tau_min, 1)`` (Eq. 4) and returns it."""
        self._tau.fill_(exploratory_threshold(mean_expert_d, self.tau_min))
        return self.tau

    def update_support(self, observation: torch.Tensor) -> None:
        """Sets the support box to the per-entry min and max of ``observation`` ``[..., F]`` (the expert's, in
        the units of the batches to split: call it again whenever a normaliser changes those units), widened
        by ``support_margin``. Without ``support_margin`` it raises."""
        if self.support_margin is None:
            raise RuntimeError("ExploratorySplit.update_support: this split has no support_margin.")
        flat = observation.detach().reshape(-1, observation.shape[-1])
        self._support = (flat.amin(0) - self.support_margin, flat.amax(0) + self.support_margin)

    def _in_support(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        if self.support_margin is None:
            return None
        if self._support is None:
            raise RuntimeError("ExploratorySplit: call update_support(expert_observations) before splitting "
                               "(support_margin is set).")
        obs = tensordict.get(self.support_key)
        low, high = (t.to(obs.device) for t in self._support)
        return ((obs >= low) & (obs <= high)).all(dim=-1, keepdim=True)

    @property
    def buffer(self) -> TensorDictReplayBuffer:
        """The FIFO replay buffer of exploratory pairs."""
        return self._buffer

    @property
    def buffer_size(self) -> int:
        return len(self._buffer)

    def __len__(self) -> int:
        return len(self._buffer)

    def __bool__(self) -> bool:  # an empty buffer must not make the transform falsy
        return True

    def sample(self, batch_size: int) -> TensorDictBase | None:
        """``batch_size`` pairs drawn uniformly with replacement, or None while the buffer is empty."""
        if not len(self._buffer):
            return None
        return self._buffer.sample(batch_size).select(*self.pair_keys)

    def batches(self, batch_size: int) -> Iterator[TensorDictBase]:
        """One pass over the buffer in a fresh random order: ``len(self) // batch_size`` disjoint batches (the
        remainder is dropped), as the reference's exploratory sampler draws them in each discriminator epoch.

        >>> from tensordict import TensorDict
        >>> split = ExploratorySplit()
        >>> _ = split.buffer.extend(TensorDict(observation=torch.arange(5.0)[:, None], action=torch.zeros(5, 1),
        ...                                    batch_size=[5]))
        >>> [b["observation"].shape[0] for b in split.batches(2)]
        [2, 2]
        """
        n = len(self._buffer)
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}.")
        if n < batch_size:
            return
        data = self._buffer[:].select(*self.pair_keys)
        for idx in torch.randperm(n)[: n // batch_size * batch_size].split(batch_size):
            yield data[idx]

    def contents(self) -> TensorDictBase | None:
        """All stored pairs, oldest first (None if empty)."""
        n = len(self._buffer)
        if not n:
            return None
        data = self._buffer[:].select(*self.pair_keys)
        if n == self.capacity:  # ring buffer: the next write position holds the oldest pair
            data = data[torch.arange(n).roll(-(self._buffer.write_count % n))]
        return data

    def _push(self, tensordict: TensorDictBase, mask: torch.Tensor) -> None:
        missing = [k for k in self.pair_keys if k not in tensordict.keys(True, True)]
        if missing:
            raise KeyError(f"ExploratorySplit: keys {missing} to store are not in the tensordict.")
        pairs = tensordict.select(*self.pair_keys)
        m = mask.reshape(tensordict.shape)
        if pairs.ndim == 0:
            rows = pairs.unsqueeze(0)[m.reshape(1)]
        elif pairs.ndim == 1:
            rows = pairs[m]
        else:  # time-major order over [*B, T]
            pairs, m = pairs.reshape(-1, pairs.shape[-1]), m.reshape(-1, m.shape[-1])
            idx = m.T.nonzero()
            rows = pairs[idx[:, 1], idx[:, 0]]
        if rows.batch_size.numel():
            self._buffer.extend(rows)

    def _mask(self, tensordict: TensorDictBase) -> torch.Tensor:
        logit = _get_logit(tensordict, self.logit_key, self.discriminator, type(self).__name__)
        mask = exploratory_mask(logit, self._tau.to(logit.device))
        inside = self._in_support(tensordict)
        if inside is not None:
            mask = mask & inside.reshape(mask.shape)
        if self.admit_key is not None:
            admitted = tensordict.get(self.admit_key, None)
            if admitted is None:
                raise KeyError(f"ExploratorySplit: admit_key {self.admit_key!r} is not in the tensordict; write "
                               "the bool admission mask there before splitting.")
            mask = mask & admitted.to(torch.bool).reshape(mask.shape)
        self._push(tensordict, mask)
        return mask

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.mask_key, self._mask(tensordict))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.mask_key, self._mask(tensordict))
        return next_tensordict

    def transform_reward_spec(self, reward_spec):
        leaves = list(reward_spec.keys(True, True))
        shape = reward_spec[leaves[0]].shape if leaves else (*reward_spec.shape, 1)
        reward_spec[self.mask_key] = Binary(shape=shape, dtype=torch.bool, device=reward_spec.device)
        return reward_spec

    def get_extra_state(self) -> dict:
        state = {"buffer": self._buffer.state_dict()}
        if self._support is not None:
            state["support"] = self._support
        return state

    def set_extra_state(self, state: dict) -> None:
        self._buffer.load_state_dict(state["buffer"])
        self._support = state.get("support")
        storage = self._buffer.storage
        if getattr(storage, "device", None) == "auto" and getattr(storage, "initialized", False):
            # a lazily-placed storage restored with contents keeps the placeholder "auto": pin it to the
            # contents' device, or sampling from the restored buffer fails
            storage.device = storage._storage.device

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(tau={self.tau:.4f}, tau_min={self.tau_min}, size={len(self)}/"
                f"{self.capacity}, mask_key={self.mask_key!r})")
