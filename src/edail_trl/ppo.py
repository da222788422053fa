"""Reusable PPO update (not a training loop): GAE + stock ``ClipPPOLoss`` + Adam + lr decay.

One :meth:`PPOUpdater.update` call = one PPO iteration of the reference (``rl-toolkit/rlf``,
``lipengcheng-nudt/EDAIL``'s ``rl-toolkit/rlf/algos/on_policy/ppo.py`` and ``rollout_storage.py``):

1. GAE (``torchrl.objectives.value.GAE``) is computed **once** on the full rollout
   (``[*envs, T]``, time = last batch dim), with the critic *before* the update, like the
   reference's ``compute_returns``. TorchRL's sota scripts recompute it every epoch; we do not.
   GAE bootstraps through truncation (``("next","terminated")`` stops bootstrapping,
   ``("next","done")`` only cuts the trace).
2. The advantage is normalised **per rollout** (``(A - mean) / (std + 1e-5)``, reference
   ``rollout_storage.py``), so ``ClipPPOLoss(normalize_advantage=False)``.
3. ``epochs`` passes over ``num_minibatches`` minibatches drawn without replacement (``drop_last``) by
   TorchRL's ``SamplerWithoutReplacement`` over a ``TensorStorage`` that wraps the flat batch (no copy);
   the minibatches index the batch directly, selecting only the entries the loss reads, instead of going
   through a replay buffer's ``extend``/``sample`` copies: the same minibatches and RNG consumption as the
   buffer, without its copying cost (docs/benchmarks.md).
4. loss = ``loss_objective + loss_critic + loss_entropy``; grad-norm clip ``max_grad_norm``
   on all actor + critic parameters; Adam step.
5. The learning rate decays linearly: update ``k`` (0-based) uses ``lr * (1 - k / total_updates)``
   (reference ``update_linear_schedule``). ``total_updates=None`` keeps it constant.

ClipPPOLoss semantics worth knowing (torchrl 0.14, ``objectives/ppo.py``):

* ``loss_critic_type="l2"`` is ``F.mse_loss`` = ``(V - V_targ)²`` (no ½), and ``loss_critic =
  critic_coeff * that``. The reference computes ``0.5 * max(unclipped, clipped)`` and multiplies by
  ``value_loss_coef = 0.5``, i.e. ``0.25 * (V - V_targ)²``: hence the default ``critic_coeff=0.25``.
  (SB3's ``vf_coef=0.5`` on ``F.mse_loss`` is ``critic_coeff=0.5``.)
* ``clip_value=0.2`` gives the reference's clipped value loss ``max((V-R)², (V_old + clip(V-V_old,
  ±0.2) - R)²)``; ``V_old`` is the ``"state_value"`` that GAE writes into the batch.
* ``loss_entropy = -entropy_coeff * entropy`` (analytic entropy for ``IndependentNormal``).

Adam ``eps`` defaults to the reference's ``1e-12`` (``base_net_algo.py``); torch's default
(1e-8) or SB3's (1e-5) make no practical difference at these gradient scales, and the expert
recipe passes SB3's 1e-5 because it copies SB3's PPO defaults.

Example (Pendulum, 256 frames):
    >>> import torch
    >>> from torchrl.envs import GymEnv
    >>> from torchrl.collectors import Collector
    >>> from edail_trl.policies import make_actor_critic
    >>> env = GymEnv("Pendulum-v1")
    >>> actor, critic = make_actor_critic(3, 1, action_spec=env.action_spec)
    >>> batch = next(iter(Collector(env, actor, frames_per_batch=256, total_frames=256,
    ...                             auto_register_policy_transforms=False)))
    >>> ppo = PPOUpdater(actor, critic, epochs=2, num_minibatches=4, total_updates=10)
    >>> metrics = ppo.update(batch)
    >>> {"clip_fraction", "entropy", "explained_variance"} <= set(metrics)
    True
"""

from __future__ import annotations

from typing import Any, Iterator

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data.replay_buffers import SamplerWithoutReplacement, TensorStorage
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

__all__ = ["PPOUpdater"]

# written under "next" when bootstrap_success is on: the terminals that stop GAE's bootstrap (not the
# bootstrapped successes)
_UNSUCCESSFUL_TERMINAL = "terminated_unsuccessful"
# the values PPOUpdater.bootstrap_success (and the recipes' --bootstrap-success) accept
SUCCESS_BOOTSTRAP_MODES = (False, True, "positive")
TRUNCATION_MODES = (True, False, "own_value")
# ("next", ...) entry GAE reads as the reward with bootstrap_truncation="own_value": the step's reward, or at a
# time-limit end the critic's value of the step's own state
_OWN_VALUE_REWARD = "reward_own_value_at_limit"

_METRIC_KEYS = (
    "loss_objective",
    "loss_critic",
    "loss_entropy",
    "entropy",
    "kl_approx",
    "clip_fraction",
    "value_clip_fraction",
    "explained_variance",
)


class PPOUpdater:
    """PPO update component (see the module docstring for the exact procedure).

    Args:
        actor: ``ProbabilisticActor`` writing ``action`` / ``action_log_prob`` (see
            :func:`edail_trl.policies.make_actor_critic`).
        critic: ``ValueOperator`` writing ``state_value``.

    Keyword Args:
        lr: initial Adam learning rate. Reference: 1e-4; SB3 MuJoCo default: 3e-4.
        total_updates: number of :meth:`update` calls over which lr decays linearly to 0
            (``None``: constant lr).
        epochs, num_minibatches: PPO epochs and minibatches per epoch (reference: 4 × 32).
        clip_epsilon: ratio clip (0.2).
        entropy_coeff: entropy bonus weight (rlf's default 0.01; the EDAIL configs set 1e-3 or 1e-4).
        critic_coeff: ClipPPOLoss ``critic_coeff`` (0.25 = reference 0.5·0.5·MSE).
        clip_value: value-loss clip range (reference: 0.2; ``None`` disables).
        loss_critic_type: ``"l2"`` (reference), ``"smooth_l1"`` or ``"l1"``.
        gamma, lmbda: discount and GAE λ.
        max_grad_norm: grad-norm clip (``None`` disables).
        adam_eps: Adam epsilon (reference 1e-12).
        normalize_advantage: per-rollout advantage normalisation.
        reward_key: reward entry read under ``"next"`` by GAE and the loss.
        bootstrap_truncation: ``True``: GAE bootstraps from the value at a time-limit end
            (``("next", "terminated")`` stops it). ``False``: every episode end stops it, as in the
            reference for FetchPush, HandRotate and Maze2D, whose time limits sit under other wrappers and
            so count as true terminals (docs/concepts.md, "Deviations", row 1). With a mostly
            positive per-step reward and episodes that end at success, bootstrapping at the time limit
            makes success cost the whole continuation value (survival bias), not just the steps left.
            ``"own_value"`` (default, the reference's ``--use-proper-time-limits``): its ``bad_masks`` where its
            ``TimeLimitMask`` is the outermost wrapper (Hopper, Walker, Ant;
            ``rl-toolkit/rlf/storage/rollout_storage.py`` L180-197): the time-limit step's
            advantage is 0 and its value target its own value V(s_{T-1}) (its reward is not used), and the steps
            before it bootstrap from V(s_{T-1}) as usual. Read from ``("next", "truncated")`` and
            ``("next", "terminated")``.
        bootstrap_success: ``False`` (default, the paper and the reference): a success that ends the
            episode is a true terminal, worth 0 after it. ``True``: GAE bootstraps from the critic's value
            of the success state, as if the episode went on into an absorbing state worth what the critic
            estimates there (a cheap stand-in for DAC's learned absorbing state, Kostrikov et al. 2019).
            With a per-step reward that is positive on expert-like steps (EDAIL's ``b > 0``), ending at
            the goal then no longer forfeits the continuation, so reaching it is not penalised. Reads
            ``("next", "success")``; terminals without success (a fall) still stop the bootstrap.
            ``"positive"``: bootstraps a success only where the critic's value of the success state is
            positive, so its target is ``r + gamma * max(V(s'), 0)``: where the values are positive this is
            ``True``, where they are negative it is the reference's terminal, which is then worth more than
            going on. A success is never worth less than either ending the episode or continuing
            (docs/concepts.md, deviation 17).
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        *,
        lr: float = 1e-4,
        total_updates: int | None = None,
        epochs: int = 4,
        num_minibatches: int = 32,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.01,
        critic_coeff: float = 0.25,
        clip_value: float | None = 0.2,
        loss_critic_type: str = "l2",
        gamma: float = 0.99,
        lmbda: float = 0.95,
        max_grad_norm: float | None = 0.5,
        adam_eps: float = 1e-12,
        normalize_advantage: bool = True,
        reward_key: NestedKey = "reward",
        bootstrap_truncation: bool | str = "own_value",
        bootstrap_success: bool | str = False,
    ) -> None:
        self.actor, self.critic = actor, critic
        self.epochs, self.num_minibatches = int(epochs), int(num_minibatches)
        self.max_grad_norm = max_grad_norm
        self.normalize_advantage = normalize_advantage
        self.total_updates = total_updates
        self.loss = ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=clip_epsilon,
            entropy_bonus=True,  # with coeff 0 the entropy is still logged, loss_entropy is 0
            entropy_coeff=float(entropy_coeff),
            critic_coeff=critic_coeff,
            loss_critic_type=loss_critic_type,
            normalize_advantage=False,
            clip_value=clip_value,
            # The loss then calls actor/critic directly instead of swapping their parameters in and out
            # with ``to_module`` on every call: same parameter objects (same order, so optimiser
            # checkpoints are interchangeable), same numbers, ~5 % less time per minibatch.
            functional=False,
        )
        self.gae = GAE(gamma=gamma, lmbda=lmbda, value_network=critic)
        if reward_key != "reward":
            self.loss.set_keys(reward=reward_key)
            self.gae.set_keys(reward=reward_key)
        # the entry under "next" that stops GAE's bootstrap: ("next", "terminated") by default
        if bootstrap_truncation not in TRUNCATION_MODES:
            raise ValueError(f"bootstrap_truncation must be True, False or 'own_value', got {bootstrap_truncation!r}")
        self.own_value_at_limit = bootstrap_truncation == "own_value"
        # every end stops the bootstrap with own_value too: its limit step is made worth exactly V(s_{T-1})
        self._terminal_key = "terminated" if bootstrap_truncation is True else "done"
        if self.own_value_at_limit:
            self._reward_key = reward_key
            self.gae.set_keys(reward=_OWN_VALUE_REWARD)
        self.bootstrap_success = bootstrap_success
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=lr, eps=adam_eps, foreach=True)
        if total_updates is None:
            factor = lambda k: 1.0  # noqa: E731
        else:
            n = max(int(total_updates), 1)
            factor = lambda k: max(1.0 - k / n, 0.0)  # noqa: E731
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, factor)
        self.num_updates = 0
        tk = self.loss.tensor_keys
        # entries ClipPPOLoss.forward reads (the ("next", ...) in_keys only feed its own value estimator,
        # which is not used: the advantage is computed beforehand)
        self._loss_keys = list(dict.fromkeys(
            [*actor.in_keys, *critic.in_keys, tk.action, tk.sample_log_prob, tk.advantage, tk.value_target,
             tk.value]))

    # ------------------------------------------------------------------ helpers
    @property
    def bootstrap_success(self) -> bool | str:
        """Whether a success that ends an episode bootstraps from the critic: ``False``, ``True`` or
        ``"positive"`` (see the class docstring).

        Settable between updates, e.g. to return to the reference's true terminals once the critic's values
        are negative (docs/concepts.md, deviation 17):

        >>> import torch
        >>> from edail_trl.policies import make_actor_critic
        >>> actor, critic = make_actor_critic(4, 2, hidden=8)
        >>> ppo = PPOUpdater(actor, critic, bootstrap_success=True)
        >>> ppo.bootstrap_success = False
        >>> ppo.gae.tensor_keys.terminated   # every episode end stops GAE again ("own_value" handles the limit)
        'done'
        """
        return self._bootstrap_success

    @bootstrap_success.setter
    def bootstrap_success(self, value: bool | str) -> None:
        if value not in SUCCESS_BOOTSTRAP_MODES:
            raise ValueError(f"bootstrap_success must be False, True or 'positive', got {value!r}")
        self._bootstrap_success = value if isinstance(value, str) else bool(value)
        self.gae.set_keys(terminated=_UNSUCCESSFUL_TERMINAL if self._bootstrap_success else self._terminal_key)

    def parameters(self):
        """Parameters optimised (actor + critic, as seen by the loss)."""
        return self.loss.parameters()

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def minibatches(self, flat: TensorDictBase) -> Iterator[TensorDictBase]:
        """The update's minibatches of the flat batch: ``epochs`` passes of ``len(flat) // mb`` disjoint
        minibatches of ``mb = len(flat) // num_minibatches`` frames each, from one
        ``SamplerWithoutReplacement(drop_last=True)`` (a new permutation whenever one runs out).

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from edail_trl.policies import make_actor_critic
        >>> ppo = PPOUpdater(*make_actor_critic(4, 2, hidden=8), epochs=2, num_minibatches=4)
        >>> mbs = [mb["i"] for mb in ppo.minibatches(TensorDict(i=torch.arange(10), batch_size=[10]))]
        >>> len(mbs), len(mbs[0]), len(torch.cat(mbs[:5]).unique())   # 2 epochs x 5 of 2 frames, disjoint
        (10, 2, 10)
        """
        n = flat.numel()
        mb = n // self.num_minibatches
        if mb < 1:
            raise ValueError(f"batch of {n} frames is smaller than num_minibatches={self.num_minibatches}")
        storage, sampler = TensorStorage(flat), SamplerWithoutReplacement(drop_last=True)
        for _ in range(self.epochs * (n // mb)):
            idx, _info = sampler.sample(storage, mb)
            yield flat[idx]

    def minibatch_step(self, minibatch: TensorDictBase, loss_module: nn.Module | None = None) -> dict[str, float]:
        """One gradient step of ``ClipPPOLoss`` (or ``loss_module``, over the same parameters) on ``minibatch``
        (advantages computed), gradient-norm clipped; returns its metrics (the loss terms, entropy, KL, clip
        fractions, ``grad_norm``)."""
        loss_module = self.loss if loss_module is None else loss_module
        params = list(loss_module.parameters())
        out = loss_module(minibatch)
        loss = out["loss_objective"] + out.get("loss_critic", 0.0) + out.get("loss_entropy", 0.0)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_grad_norm is not None:
            gn = torch.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
        else:
            gn = torch.nn.utils.get_total_norm([p.grad for p in params if p.grad is not None])
        self.optimizer.step()
        metrics = {k: float(out[k].detach().mean()) for k in _METRIC_KEYS if k in out.keys()}
        metrics["grad_norm"] = float(gn)
        return metrics

    @torch.no_grad()
    def compute_advantage(self, batch: TensorDictBase) -> TensorDictBase:
        """GAE on the full rollout (in place) + per-rollout advantage normalisation."""
        if self.own_value_at_limit:
            nxt = batch.get("next")
            limit = nxt.get("truncated").bool() & ~nxt.get("terminated").bool()
            value = self.critic(batch.select(*self.critic.in_keys)).get(self.gae.tensor_keys.value)
            nxt.set(_OWN_VALUE_REWARD, torch.where(limit, value, nxt.get(self._reward_key)))
        if self.bootstrap_success:
            nxt = batch.get("next")
            if "success" not in nxt.keys():
                raise KeyError(f"PPOUpdater(bootstrap_success={self.bootstrap_success!r}) needs ('next', 'success') "
                               "in the batch")
            bootstrapped = nxt.get("success").bool()
            if self.bootstrap_success == "positive":  # only where the success state's value is positive
                value = self.critic(nxt.select(*self.critic.in_keys)).get(self.gae.tensor_keys.value)
                bootstrapped = bootstrapped & (value > 0)
            nxt.set(_UNSUCCESSFUL_TERMINAL, nxt.get(self._terminal_key) & ~bootstrapped)
        self.gae(batch)
        if self.normalize_advantage:
            adv = batch.get("advantage")
            batch.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-5))
        return batch

    @staticmethod
    def advantage_at_termination(batch: TensorDictBase) -> float:
        """Mean advantage, as the policy gradient sees it, of the transitions into a true terminal state.

        In the tasks that end at the first success (FetchPush, HandRotate, Maze2D) these are the success
        steps: a negative value means PPO is taught that reaching the goal was worse than the critic
        expected: a survival bias where episodes end at success. NaN when the batch has none.
        """
        terminated = batch.get(("next", "terminated"), None)
        if terminated is None or not terminated.any():
            return float("nan")
        advantage = batch.get("advantage")
        return float(advantage[terminated.expand_as(advantage)].mean())

    def success_bootstrap_fraction(self, batch: TensorDictBase) -> float:
        """Fraction of the batch's successes that end an episode which GAE bootstrapped (after
        :meth:`compute_advantage`): 0 or 1 unless ``bootstrap_success="positive"``; NaN without any."""
        nxt = batch.get("next")
        if "success" not in nxt.keys():
            return float("nan")
        successes = nxt.get("success").bool() & nxt.get(self._terminal_key)
        if not successes.any():
            return float("nan")
        if not self.bootstrap_success:
            return 0.0
        return float((successes & ~nxt.get(_UNSUCCESSFUL_TERMINAL)).sum() / successes.sum())

    # ------------------------------------------------------------------ update
    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One PPO iteration on ``batch`` (collector output, ``[*envs, T]``); returns detached metrics.

        Metrics: means over minibatches of ``loss_objective``, ``loss_critic``, ``loss_entropy``,
        ``entropy``, ``kl_approx``, ``clip_fraction``,
        ``value_clip_fraction`` (when value clipping is on), ``explained_variance``, ``grad_norm``;
        plus ``explained_variance_pre`` (critic before the update, whole batch), ``lr`` (used for this
        update), ``value_target_mean``, ``advantage_at_termination`` (see that method; NaN when no
        episode terminated), ``success_bootstrap_fraction`` (see that method) and ``num_updates``.
        """
        batch = batch.exclude("advantage", "value_target", "state_value", ("next", "state_value"))
        self.compute_advantage(batch)
        with torch.no_grad():
            v, tgt = batch.get("state_value"), batch.get("value_target")
            ev_pre = 1.0 - (tgt - v).var() / (tgt.var() + 1e-8)
        adv_terminal = self.advantage_at_termination(batch)
        success_bootstrapped = self.success_bootstrap_fraction(batch)
        lr_used = self.lr
        flat = batch.select(*self._loss_keys, strict=False).reshape(-1)
        sums: dict[str, float] = {}
        count = 0
        for minibatch in self.minibatches(flat):
            for k, v in self.minibatch_step(minibatch).items():
                sums[k] = sums.get(k, 0.0) + v
            count += 1
        self.scheduler.step()
        self.num_updates += 1
        metrics = {k: s / max(count, 1) for k, s in sums.items()}
        metrics.update(
            explained_variance_pre=float(ev_pre),
            lr=lr_used,
            value_target_mean=float(tgt.mean()),
            advantage_at_termination=adv_terminal,
            success_bootstrap_fraction=success_bootstrapped,
            num_updates=float(self.num_updates),
        )
        return metrics

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Optimiser + scheduler + update counter (network weights live in actor/critic)."""
        return {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.num_updates = int(state["num_updates"])
