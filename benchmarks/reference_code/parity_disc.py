"""Tensor-level parity of the discriminator side of the loop against the reference's own code.

Each piece takes its reference object from a real reference runner (:func:`parity_common.reference_runner`) and
builds ours as ``recipes/edail_fetchpush.py --preset reference`` does; both get the same weights (copied from the
reference's discriminator), the same inputs, and the same (t, eps) draws: the two codes draw t with
``torch.randint`` and then eps with ``torch.randn`` for each class branch in the same order, so seeding torch's
global generator before a call aligns them.

- ``D(s, a)``: the reference's ``_compute_disc_val`` against ``sigmoid`` of our ``DiffusionDiscriminator`` logit;
- the D loss and one Adam step: the reference's ``_compute_discrim_loss`` + its BCE terms and ``self.opt``, against
  our ``DiscriminatorLoss`` and the recipe's Adam;
- tau, the exploratory admission and the buffer: the reference's ``_compute_discrim_reward`` (which admits pairs
  with D >= tau into its 1024-pair FIFO) against our ``ExploratorySplit``;
- the reward (log D - log(1 - D) + b) on the same draws;
- the reward's return normalisation over one reward sequence with episode ends: the reference's ``_get_reward``
  against our ``DiscountedReturnNormalizer``;
- the D steps per update: counted while the reference runs one real update, against our trainer's count.
"""
from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from parity_common import Row

OBS_DIM, ACT_DIM = 16, 3


def _our_config() -> Any:
    from parity_ppo import recipe_config

    return recipe_config()


def _our_discriminator(cfg: Any, ref_net: torch.nn.Module) -> torch.nn.Module:
    """The recipe's discriminator with the reference's weights. The reference builds ``depth + 1`` Linear layers
    (ReLUs between them) and uses ``depth - 1`` hidden ones plus the output layer (docs/concepts.md, note 1)."""
    from edail_common.methods import METHODS, build_discriminator

    ours = build_discriminator(METHODS["edail"], cfg, OBS_DIM, ACT_DIM)
    linears = [m for m in ref_net.model.linears if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for i, (layer, emb) in enumerate(zip(ours.denoiser.hidden_layers, ours.denoiser.time_embeddings)):
            layer.load_state_dict(linears[i].state_dict())
            emb.load_state_dict(ref_net.model.step_embeddings[i].state_dict())
        ours.denoiser.output_layer.load_state_dict(linears[-1].state_dict())
    return ours


def _copy_back(ours: torch.nn.Module, ref_net: torch.nn.Module) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(ours, reference) parameter pairs, in the mapping of :func:`_our_discriminator`."""
    linears = [m for m in ref_net.model.linears if isinstance(m, torch.nn.Linear)]
    pairs = []
    for i, (layer, emb) in enumerate(zip(ours.denoiser.hidden_layers, ours.denoiser.time_embeddings)):
        pairs += list(zip(layer.parameters(), linears[i].parameters()))
        pairs += list(zip(emb.parameters(), ref_net.model.step_embeddings[i].parameters()))
    pairs += list(zip(ours.denoiser.output_layer.parameters(), linears[-1].parameters()))
    return pairs


def _pairs(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, OBS_DIM, generator=g), torch.randn(n, ACT_DIM, generator=g)


def _td(obs: torch.Tensor, act: torch.Tensor) -> TensorDict:
    return TensorDict(observation=obs, action=act, batch_size=[obs.shape[0]])


def d_values(disc_algo: Any, ours: torch.nn.Module) -> Row:
    obs, act = _pairs(512, 1)
    torch.manual_seed(7)
    ref = disc_algo._compute_disc_val(obs, act)
    torch.manual_seed(7)
    mine = torch.sigmoid(ours.logit(torch.cat([obs, act], -1)))
    torch.manual_seed(8)  # a different draw must give a different D: the draws are really aligned, not ignored
    other = torch.sigmoid(ours.logit(torch.cat([obs, act], -1)))
    spread = (other - ref).abs().max().item()
    return Row("D(s, a) = sigmoid(L- - L+), one (t, eps) draw per branch", (ref - mine).abs().max().item(), 1e-5,
               f"512 pairs; another seed's draws differ by {spread:.2f}")


class _PositivesThenAgents(torch.nn.Module):
    """Our D called on the positives and then on the agent pairs, as the reference calls it, so both codes
    consume the same draws; :class:`DiscriminatorLoss` itself concatenates all pairs into one call."""

    def __init__(self, disc: torch.nn.Module, num_positive: int) -> None:
        super().__init__()
        self.disc, self.num_positive = disc, num_positive
        self.in_keys, self.out_keys = disc.in_keys, disc.out_keys

    def forward(self, td: TensorDict) -> TensorDict:
        pos, agent = td[: self.num_positive], td[self.num_positive:]
        logits = torch.cat([self.disc(pos.clone())[self.out_keys[0]], self.disc(agent.clone())[self.out_keys[0]]])
        return td.set(self.out_keys[0], logits)


def d_loss_and_step(disc_algo: Any, ours: torch.nn.Module, cfg: Any) -> list[Row]:
    from edail_trl.objectives import DiscriminatorLoss

    expert, explore, agent = _pairs(128, 2), _pairs(128, 3), _pairs(128, 4)
    # the reference normalises expert states with the env's filter; parity of the loss takes them as given
    allowed, disc_algo.allowed = disc_algo.allowed, True
    torch.manual_seed(11)
    expert_d, agent_d, _ = disc_algo._compute_discrim_loss(
        {"state": agent[0], "action": agent[1]}, {"state": expert[0], "actions": expert[1]},
        {"state": explore[0], "action": explore[1]}, None)
    ref_loss = (disc_algo._compute_expert_loss(expert_d, None) + disc_algo._compute_agent_loss(agent_d, None))
    disc_algo.opt.zero_grad()
    ref_loss.backward()
    ref_grads = [p.grad.clone() for _, p in _copy_back(ours, disc_algo.discrim_net)]
    disc_algo.opt.step()
    disc_algo.allowed = allowed

    loss_fn = DiscriminatorLoss(_PositivesThenAgents(ours, 256), negatives=cfg.edail.negatives)
    optim = torch.optim.Adam(ours.parameters(), lr=cfg.disc.lr)
    torch.manual_seed(11)
    out = loss_fn(TensorDict(expert=_td(*expert), exploratory=_td(*explore), agent=_td(*agent),
                             tau=torch.tensor(0.9)))
    optim.zero_grad()
    out["loss_discriminator"].backward()
    grads = [p.grad.clone() for p, _ in _copy_back(ours, disc_algo.discrim_net)]
    optim.step()
    after = max((a - b).abs().max().item() for a, b in _copy_back(ours, disc_algo.discrim_net))
    grad_scale = max(g.abs().max().item() for g in ref_grads)
    grad_diff = max((a - b).abs().max().item() for a, b in zip(grads, ref_grads)) / grad_scale
    return [
        Row("D loss: BCE(positives = [expert; exploratory], 1) + BCE(agent, 0)",
            abs(ref_loss.item() - out["loss_discriminator"].item()), 1e-5,
            f"128 + 128 positives, 128 agent pairs; loss {ref_loss.item():.4f}"),
        Row("D loss gradients, relative to the largest", grad_diff, 1e-5,
            "BCE with logits (ours) against BCE on the probability (reference): equal up to round-off"),
        Row("D weights after one Adam step (lr 1e-3), in units of lr", after / cfg.disc.lr, 0.05,
            "Adam's first step is lr * g / (|g| + 1e-8): round-off in a gradient near 1e-8 moves its weight by a "
            "visible part of lr"),
    ]


class _Storage:
    """What the reference's reward code reads of its rollout storage: ``get_obs``, ``actions``, ``masks``."""

    def __init__(self, obs: torch.Tensor, act: torch.Tensor, masks: torch.Tensor) -> None:
        self.obs, self.actions, self.masks = obs, act, masks

    def get_obs(self, step: int) -> torch.Tensor:
        return self.obs[step]


def exploratory_admission(disc_algo: Any, ours: torch.nn.Module, cfg: Any) -> list[Row]:
    """Six steps of 256 pairs through the reference's reward code (which admits D >= tau into its buffer) and
    through ours, with tau from the same expert D: the masks, the buffer's rows in order, and the rewards."""
    from edail_trl.exploration import ExploratorySplit, exploratory_threshold
    from edail_trl.rewards import asymmetric_reward

    steps, n = 10, 256
    obs, act = _pairs(steps * n, 5)
    obs, act = obs.reshape(steps, n, OBS_DIM), act.reshape(steps, n, ACT_DIM)
    expert_obs, expert_act = _pairs(128, 6)
    torch.manual_seed(13)
    ref_tau = disc_algo._compute_disc_val(expert_obs, expert_act).mean().clip(0.90, 1).item()  # edail.py L450
    torch.manual_seed(13)
    with torch.no_grad():
        our_d = torch.sigmoid(ours.logit(torch.cat([expert_obs, expert_act], -1)))
    our_tau = exploratory_threshold(our_d.mean(),
                                    cfg.edail.tau_min)
    # an untrained D scores every pair near 0.5, below any tau >= 0.9; tau = 0.5 (set in both codes) admits about
    # half of them, which exercises the admission rule and the FIFO's overflow
    tau = 0.5
    disc_algo.threshold = tau
    store = disc_algo.explore_storage
    store.top, store.step = 0, 0
    split = ExploratorySplit(tau_min=cfg.edail.tau_min, capacity=cfg.edail.capacity)
    split._tau.fill_(tau)
    storage = _Storage(obs, act, torch.ones(steps, n, 1))
    seen: dict[str, torch.Tensor] = {}
    disc_val = disc_algo._compute_disc_val

    def recording_disc_val(state, action, label=None):
        seen["d"] = disc_val(state, action, label)
        return seen["d"]

    disc_algo._compute_disc_val = recording_disc_val
    diffs_mask, diffs_reward, admitted = [], [], 0
    try:
        for step in range(steps):
            torch.manual_seed(100 + step)
            ref_reward = disc_algo._compute_discrim_reward(storage, step, {})
            ref_mask = (seen["d"] >= disc_algo.threshold).squeeze(-1)  # edail.py L466, the expression it admits by
            torch.manual_seed(100 + step)
            logit = ours.logit(torch.cat([obs[step], act[step]], -1))
            mask = split(_td(obs[step], act[step]).set("disc_logit", logit))["exploratory"].squeeze(-1)
            diffs_mask.append((mask != ref_mask).sum().item())
            admitted += int(mask.sum())
            diffs_reward.append((asymmetric_reward(logit, cfg.edail.bias) - ref_reward).abs().max().item())
    finally:
        del disc_algo._compute_disc_val
    ref_rows = store.obs[: store.step].reshape(store.step, OBS_DIM)  # [steps, processes = 1, obs]
    ours_rows = split.buffer.storage[: len(split)]["observation"]
    same_len = ref_rows.shape[0] == ours_rows.shape[0]
    buffer_diff = (ref_rows - ours_rows).abs().max().item() if same_len else float("inf")
    return [
        Row("tau = clip(mean D(expert), 0.9, 1)", abs(ref_tau - our_tau), 1e-6, f"tau {ref_tau:.3f}"),
        Row("exploratory admission D >= tau (pairs admitted differently)", max(diffs_mask), 0,
            f"{steps} steps x {n} pairs at tau = 0.5, {admitted} admitted"),
        Row("exploratory FIFO: rows in storage order after overflow", buffer_diff, 0,
            f"capacity {cfg.edail.capacity}: {admitted} admitted, {store.step} held, write cursor "
            f"{store.top} in both" if store.top == split.buffer.write_count % split.capacity else "cursors differ"),
        Row("reward log D - log(1 - D) + b, b = 0.4", max(diffs_reward), 1e-4,
            "the reference's 1e-20 guards saturate at |logit| > 46 only (Deviations row 15)"),
    ]


def return_normalisation(disc_algo: Any, cfg: Any) -> list[Row]:
    """One reward sequence (2 envs x 300 steps, episodes of 60 steps, env 1 offset by 17) through the
    reference's ``_get_reward`` (its running return and ``RunningMeanStd``) and our normaliser."""
    from edail_trl.rewards import DiscountedReturnNormalizer
    from rlf.baselines.common.running_mean_std import RunningMeanStd

    steps, n = 300, 2
    g = torch.Generator().manual_seed(9)
    rewards = torch.randn(steps, n, 1, generator=g) * 0.5 + 0.3
    ends = torch.zeros(steps, n, 1, dtype=torch.bool)
    ends[59::60, 0] = True
    ends[16::60, 1] = True
    masks = torch.ones(steps, n, 1)  # the reference's masks[t] = 0 when obs t starts a new episode
    masks[1:] = (~ends[:-1]).float()
    disc_algo.returns, disc_algo.ret_rms = None, RunningMeanStd(shape=())
    compute = disc_algo._compute_discrim_reward
    disc_algo._compute_discrim_reward = lambda storage, step, add_info: rewards[step].clone()
    storage = _Storage(None, None, masks)
    try:
        ref = torch.stack([disc_algo._get_reward(t, storage, {})[0] for t in range(steps)])
    finally:
        disc_algo._compute_discrim_reward = compute
    norm = DiscountedReturnNormalizer(gamma=cfg.ppo.gamma)
    mine = norm(rewards, ends, time_dim=0)
    diff = (ref.float() - mine).abs()
    first = DiscountedReturnNormalizer(gamma=cfg.ppo.gamma, start="first_reward")(rewards, ends, time_dim=0)
    diff_first = (ref.float() - first).abs().max().item()
    return [
        Row("reward / sqrt(Var[discounted return] + 1e-8), first episode (60 steps)", diff[:60].max().item(), 1e-4,
            "Deviations row 16: the reference starts its running return at (1 + gamma) r_0, ours at r_0"),
        Row("the same, steps 240-300", diff[240:].max().item(), 1e-4,
            "rewards of order 1; the first steps' returns stay in the running variance"),
        Row("the same, ours with --reward-norm-start first_reward", diff_first, 1e-5,
            "all 300 steps: row 16's start is the whole difference"),
    ]


def d_steps_per_update(runner: Any, cfg: Any, ours: torch.nn.Module) -> Row:
    """The reference's D optimiser steps in one real update (its own collection and update code), against our
    trainer's (the recipe's ``build_trainer``) on as many expert and agent pairs."""
    from edail_common.build import build_trainer
    from edail_trl.exploration import ExploratorySplit

    disc_algo = runner.updater.modules[0]
    count = {"n": 0}
    step = disc_algo.opt.step

    def counting_step(*a, **k):
        count["n"] += 1
        return step(*a, **k)

    disc_algo.opt.step = counting_step
    try:
        runner.training_iter(0)
    finally:
        disc_algo.opt.step = step
    num_expert = len(disc_algo.expert_train_loader.dataset)
    num_agent = runner.args.num_steps * runner.args.num_processes
    split = ExploratorySplit(tau_min=cfg.edail.tau_min, capacity=cfg.edail.capacity)
    trainer = build_trainer(cfg, ours, split)
    steps = trainer.update(_td(*_pairs(num_expert, 20)), _td(*_pairs(num_agent, 21)))["steps"]
    return Row("D steps per update", abs(count["n"] - steps), 0,
               f"reference {count['n']}, ours {steps:g}: {num_expert} expert pairs, {num_agent} agent pairs, "
               f"batch {cfg.disc.batch_size}")


def rows(runner: Any) -> list[Row]:
    cfg = _our_config()
    disc_algo = runner.updater.modules[0]
    ours = _our_discriminator(cfg, disc_algo.discrim_net)
    out = [d_values(disc_algo, ours)]
    out += exploratory_admission(disc_algo, ours, cfg)
    out += return_normalisation(disc_algo, cfg)
    out += d_loss_and_step(disc_algo, ours, cfg)  # after the others: it changes the weights
    out.append(d_steps_per_update(runner, cfg, ours))
    return out
