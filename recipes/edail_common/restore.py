"""A saved run, restored for reading: :func:`restore_run` is what probes and tools use to get at a checkpoint's
configuration, observation normaliser, discriminator, expert subset, exploratory buffer and policy.

    run = restore_run("runs/edail_fetchpush_0.01_s0/final.pt")
    disc = run.discriminator()             # the run's D, weights loaded, eval mode
    z = run.normalise(run.expert()["observation"])    # as the loop normalised its expert batches
    obs, act = run.buffer_pairs()          # the exploratory buffer, as stored (normalised)
    obs, act = run.agent_pairs(envs=16, steps=60, seed=0)   # fresh pairs of the run's own policy
    logits = draw_logits(disc, obs, act, draws=8)           # [8, N]: one-draw logits of every pair
    by_shift, noise = shifted_logits(disc, obs, act, dim=0, shifts=[0.2], draws=8)   # D's slope along action 0
"""
from __future__ import annotations

import dataclasses
import functools
import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.modules import ProbabilisticActor

from edail_trl import FrozenObservationNorm, denormalize_observation, normalize_observation, save_policy
from edail_trl.errors import InputError
from edail_trl.exploration import ExploratorySplit
from edail_trl.normalization import StableVecNorm

from .build import (ACT, OBS, build_actor_critic, build_split, env_vecnorm, expert_pairs, load_vecnorm_state,
                    make_train_env, obs_norm_options, observation_normaliser, task_env_options)
from .config import Config
from .methods import METHODS, build_discriminator
from .run_io import load_checkpoint



@dataclasses.dataclass
class RestoredRun:
    """A checkpoint (``ckpt``, the dict of :func:`~edail_common.run_io.load_checkpoint`) and its ``cfg``."""

    ckpt: dict[str, Any]
    cfg: Config

    @property
    def frames(self) -> int:
        return int(self.ckpt["frames"])

    @functools.cached_property
    def vecnorm(self) -> StableVecNorm:
        """The run's observation normaliser with its checkpointed statistics, frozen."""
        env = self.cfg.env
        vecnorm = observation_normaliser(env.obs_norm_decay, env.obs_norm_counting, env.obs_norm_scale)
        with warnings.catch_warnings():  # a standalone normaliser in one process: its "not shared" warning is moot
            warnings.filterwarnings("ignore", category=UserWarning, message="VecNorm wasn't initialized")
            vecnorm.load_state_dict(self.ckpt["vecnorm"])
        return vecnorm.freeze()

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw observations as the run's policy and D saw them: its statistics, then its ``obs_clip``."""
        td = TensorDict({OBS: obs}, batch_size=obs.shape[:-1])
        return normalize_observation(td, self.vecnorm, clip=self.cfg.env.obs_clip or None)[OBS]

    def denormalise(self, z: torch.Tensor) -> torch.Tensor:
        """Normalised observations back to raw ones (an entry clipped at ``obs_clip`` comes back at the clip's
        edge, not at its raw value)."""
        return denormalize_observation(TensorDict({OBS: z}, batch_size=z.shape[:-1]), self.vecnorm)[OBS]

    def expert(self) -> TensorDictBase:
        """The expert pairs the run trained on (raw observations): the loop's own subset of its demos."""
        return expert_pairs(self.cfg)

    def discriminator(self, obs_dim: int | None = None, act_dim: int | None = None) -> torch.nn.Module:
        """The run's discriminator with its weights, in eval mode (sizes default to the expert data's)."""
        if obs_dim is None or act_dim is None:
            expert = self.expert()
            obs_dim, act_dim = expert[OBS].shape[-1], expert[ACT].shape[-1]
        disc = build_discriminator(METHODS[self.cfg.method], self.cfg, obs_dim, act_dim)
        if disc is None:
            raise ValueError(f"method {self.cfg.method!r} has no discriminator")
        disc.load_state_dict(self.ckpt["disc"])
        return disc.eval()

    @functools.cached_property
    def split(self) -> ExploratorySplit:
        """The run's exploratory split with its checkpointed state: ``tau``, the buffer (and the support box of
        a gated run)."""
        split = build_split(self.cfg)  # the run's own tau_min, support margin and admission entry
        split.load_state_dict(self.ckpt["split"])
        return split

    def buffer_pairs(self, *, slot_order: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """(observation, action) of the exploratory buffer, oldest first, as stored (observations normalised
        with the statistics in force when each pair was selected); empty tensors when nothing was selected.

        ``slot_order=True``: in the ring buffer's slot order instead (once the buffer has wrapped, the oldest
        pair sits at the write cursor, not first); the same pairs. A diffusion D draws its (t, eps) per pair in
        batch order, so its per-pair scores hang on the order: the probes score the buffer in slot order, the
        order their recorded numbers were made in."""
        split = self.split
        pairs = split.buffer[:].select(OBS, ACT) if slot_order and len(split) else split.contents()
        return (torch.empty(0), torch.empty(0)) if pairs is None else (pairs[OBS], pairs[ACT])

    @torch.no_grad()
    def agent_pairs(self, envs: int, steps: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised (observation, action) of ``steps`` steps in ``envs`` envs (episodes restart as they end),
        acted by the run's policy through its frozen normaliser. ``seed`` seeds the envs (``seed + k``); the
        policy's actions come from torch's generator, so a caller seeds it first for reproducible pairs."""
        env, actor = frozen_policy_env(self.ckpt, envs, seed)
        try:
            obs_dim, act_dim = env.observation_spec[OBS].shape[-1], env.action_spec.shape[-1]
            rollout = env.rollout(steps, actor, break_when_any_done=False)
        finally:
            env.close()
        return rollout[OBS].reshape(-1, obs_dim), rollout[ACT].reshape(-1, act_dim)


@torch.no_grad()
def draw_logits(disc: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor, draws: int) -> torch.Tensor:
    """``[draws, N]``: the one-draw logits of every (observation, action) pair, ``draws`` calls of ``disc``
    (each on a fresh copy of the pairs; a diffusion D draws one (t, eps) per pair and call). The mean over
    draws is :class:`edail_trl.DrawAveragedLogit`'s score, up to rounding."""
    td = TensorDict({OBS: obs, ACT: act}, batch_size=[obs.shape[0]])
    return torch.stack([disc(td.clone())["disc_logit"].squeeze(-1) for _ in range(draws)])


def averaged_d(disc: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor, draws: int) -> float:
    """Mean over pairs of sigmoid(the pair's logit averaged over ``draws`` calls); NaN for no pairs."""
    if obs.shape[0] == 0:
        return float("nan")
    return torch.sigmoid(draw_logits(disc, obs, act, draws).mean(0)).mean().item()


@torch.no_grad()
def shifted_logits(disc, obs: torch.Tensor, act: torch.Tensor, dim: int, shifts: list[float], draws: int,
                   seed: int = 0) -> tuple[dict[float, float], float]:
    """Mean logit of the pairs with ``act[:, dim] + shift`` for each shift (0 included), every variant with the
    same draws; and the one-draw noise (std over draws per pair, averaged) of the unshifted pairs."""
    out, noise = {}, float("nan")
    for shift in sorted({0.0, *shifts}):
        moved = act.clone()
        moved[:, dim] += shift
        torch.manual_seed(seed)  # the same (t, eps) draws for every shift
        logits = draw_logits(disc, obs, moved, draws)
        out[shift] = logits.mean().item()
        if shift == 0.0:
            noise = logits.std(dim=0).mean().item()
    return out, noise


def frozen_policy_env(ckpt: dict, num_envs: int, seed: int, *,
                      stats: dict | None = None) -> tuple[TransformedEnv, ProbabilisticActor]:
    """``num_envs`` envs of the checkpoint's task (seeds ``seed + k``) whose normaliser is frozen at the
    checkpoint's statistics (or ``stats``, another normaliser state), and the checkpoint's actor. The caller
    closes the env."""
    cfg = Config.from_saved(ckpt["config"])
    env = make_train_env(cfg.task, num_envs, seed, cfg.env.init_noise, **obs_norm_options(cfg),
                         env_options=task_env_options(cfg))
    try:
        vecnorm = env_vecnorm(env)
        load_vecnorm_state(vecnorm, ckpt["vecnorm"] if stats is None else stats)
        vecnorm.freeze()
        actor, _ = build_actor_critic(cfg, env.observation_spec[OBS].shape[-1], env.action_spec.shape[-1],
                                      env.action_spec)
        actor.load_state_dict(ckpt["actor"])
    except BaseException:
        env.close()
        raise
    return env, actor


def restore_run(checkpoint: str | Path | dict[str, Any]) -> RestoredRun:
    """The run of ``checkpoint`` (a path, or an already loaded checkpoint dict)."""
    ckpt = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    return RestoredRun(ckpt, Config.from_saved(ckpt["config"]))


def export_policy(ckpt: dict[str, Any], path: str | Path) -> Path:
    """Write the policy of an adversarial run's checkpoint (or of the state the loop is about to checkpoint)
    as a standalone policy file (:func:`edail_trl.save_policy`): the actor and the observation statistics
    frozen at the checkpoint, with the run's task, method, seed and frames as metadata."""
    if not {"actor", "vecnorm", "config"} <= set(ckpt):
        raise InputError("export_policy needs an adversarial run's checkpoint ('actor', 'vecnorm', 'config'); "
                         "a BC run's final.pt has no observation normaliser of the env")
    run = restore_run(ckpt)
    cfg = run.cfg
    norm = FrozenObservationNorm.from_vecnorm(run.vecnorm, "observation", clip=cfg.env.obs_clip or None)
    save_policy(path, ckpt["actor"], norm, hidden=cfg.ppo.hidden, task=cfg.task, method=cfg.method, seed=cfg.seed,
                demo_fraction=cfg.demo_fraction, init_noise=cfg.env.init_noise, frames=run.frames, run_name=cfg.name,
                arm_joint_limits=cfg.env.arm_joint_limits)
    return Path(path)
