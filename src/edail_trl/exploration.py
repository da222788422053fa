"""EDAIL's exploration, paper Eq. (3)-(4): which agent pairs count as exploratory, the threshold tau, and
:class:`ExploratorySplit`, the TorchRL transform that marks them and keeps the latest in a FIFO buffer.

``exploratory_mask`` (Eq. 3) and ``exploratory_threshold`` (Eq. 4) are the formulas; the split applies
them to collected pairs (reading their ``"disc_logit"``, :func:`~edail_trl.discriminators.ensure_logit`),
owns tau and the buffer, and serves the buffer's pairs as positives for the discriminator
(:meth:`ExploratorySplit.batches`, :meth:`ExploratorySplit.sample`).
"""
from __future__ import annotations

from typing import Iterator

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Transform

from edail_trl.discriminators import ensure_logit

__all__ = ["ExploratorySplit", "exploratory_mask", "exploratory_threshold", "load_buffer_state"]


def exploratory_mask(logits: torch.Tensor, tau: float | torch.Tensor) -> torch.Tensor:
    """Membership of the exploratory set, paper Eq. (3): ``D(s, a) >= tau``.

    The paper writes ``>``; the reference code (and this function) uses ``>=``. Compared in probability
    space like the reference, so with ``tau = 1`` only pairs whose ``D`` rounds to exactly 1 qualify.

    Examples:
        >>> exploratory_mask(torch.tensor([0.0, 2.0]), 0.5)   # D = 0.5 (edge: included), 0.88
        tensor([True, True])
        >>> exploratory_mask(torch.tensor([0.0, 2.0]), 0.9)
        tensor([False, False])
    """
    return torch.sigmoid(logits) >= tau


def exploratory_threshold(mean_expert_d: float | torch.Tensor, tau_min: float = 0.9) -> float:
    """Threshold ``tau = clip(mean D on expert pairs, tau_min, 1)``, paper Eq. (4) plus the lower bound.

    Examples:
        >>> exploratory_threshold(0.5), exploratory_threshold(0.95), exploratory_threshold(1.2)
        (0.9, 0.95, 1.0)
    """
    if not 0.0 <= tau_min <= 1.0:
        raise ValueError(f"tau_min must be in [0, 1], got {tau_min}.")
    return min(max(float(mean_expert_d), tau_min), 1.0)


def load_buffer_state(buffer: TensorDictReplayBuffer, state: dict) -> None:
    """``buffer.load_state_dict(state)``, then the storage's device settled: a lazily placed storage
    (``device="auto"``) restored with contents keeps the placeholder, so it is pinned to the contents' device
    (sampling would fail otherwise); a storage with a device gets the contents moved there (a checkpoint read
    with ``map_location`` onto another device)."""
    buffer.load_state_dict(state)
    storage = buffer.storage
    if getattr(storage, "initialized", False):
        if getattr(storage, "device", None) == "auto":
            storage.device = storage._storage.device
        elif storage._storage.device != torch.device(storage.device):
            storage._storage = storage._storage.to(storage.device)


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
    positive, which raises D there further (docs/concepts.md, "Deviations", note 20).

    ``admit_key`` (an option the paper lacks; default None, off): a pair is exploratory only where the bool
    entry ``admit_key`` (``[*B]`` or ``[*B, 1]``, written by the caller, e.g. from a task's
    :func:`~edail_trl.envs.admissible_rule`) is True. It keeps states no expert can be in (a FetchPush block
    fallen off the table) out of the positive class (docs/concepts.md, "Deviations", note 21).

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
        logit = ensure_logit(tensordict, self.logit_key, self.discriminator, type(self).__name__)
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
        load_buffer_state(self._buffer, state["buffer"])
        self._support = state.get("support")

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(tau={self.tau:.4f}, tau_min={self.tau_min}, size={len(self)}/"
                f"{self.capacity}, mask_key={self.mask_key!r})")
