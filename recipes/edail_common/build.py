"""Factories of the training loop: envs with their observation normaliser, the collector, and the components
one iteration updates (actor/critic, the discriminator trainer, the reward, PPO). ``loop.train`` composes them.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import ClipTransform, TransformedEnv, VecNormV2

from edail_trl import denormalize_observation
from edail_trl.data import load_demos, subset_demos
from edail_trl.discriminators import DrawAveragedLogit
from edail_trl.envs import admissible_rule, make_env, task_spec
from edail_trl.errors import InputError
from edail_trl.exploration import ExploratorySplit
from edail_trl.normalization import StableVecNorm
from edail_trl.objectives import DiscriminatorLoss
from edail_trl.policies import make_actor_critic
from edail_trl.ppo import PPOUpdater
from edail_trl.score_matching import ScoreMatchingTrainer
from edail_trl.trainer import DiscriminatorTrainer
from edail_trl.transforms import AsymmetricReward

from .config import Config
from .devices import collector_devices, learner_device
from .methods import METHODS, SMILING_BATCH, SMILING_LR, SMILING_STEPS_PER_FRAME, build_discriminator
from .split_step import GatedSplit, NoSplit

OBS, ACT = "observation", "action"
EVAL_SEED_OFFSET = 10_000  # evaluation env i of a run seeded seed + EVAL_SEED_OFFSET + i: never a training seed
ADMISSIBLE = "admissible"  # the bool entry ExploratorySplit(admit_key=...) reads with --explore-admissible
ENV_SEED_STRIDE = 7919  # envs are reseeded at each checkpoint boundary k with seed + k * stride


@dataclasses.dataclass
class Components:
    """What one iteration's update uses (built by :func:`build_components`; checkpointed by :meth:`stateful`)."""

    actor: Any
    critic: Any
    disc: Any  # scores rollouts for the split (the module the trainer's loss trains)
    trainer: DiscriminatorTrainer  # the discriminator, its loss and optimiser, and the exploratory split
    reward: AsymmetricReward
    ppo: PPOUpdater
    rescore: Any  # what the reward reads: DrawAveragedLogit(disc, reward_draws) re-scores; Identity keeps step 4's
    explore: GatedSplit | NoSplit = dataclasses.field(default_factory=NoSplit)  # step 4's split, gates included
    bootstrap_success: bool | str = False  # PPOUpdater.bootstrap_success of --bootstrap-success ...
    bootstrap_success_until: int = 0  # ... until this many frames (0: for the whole run)
    device: torch.device = torch.device("cpu")  # the learner's: every module, buffer and optimiser state above
    raw_observations: bool = False  # the discriminator reads raw observations (MethodSpec.raw_observations)

    @property
    def split(self) -> ExploratorySplit:
        return self.trainer.split

    def disc_inputs(self, raw_expert: TensorDictBase, expert: TensorDictBase, agent: TensorDictBase,
                    vecnorm: VecNormV2) -> tuple[TensorDictBase, TensorDictBase]:
        """Steps 2-3's (expert, agent) inputs of the discriminator update: the ``expert`` pairs and the ``agent``
        pairs both normalised with the live statistics, as they are; or, for a method that reads raw
        observations, the ``raw_expert`` pairs and the agent's observations un-normalised."""
        if self.raw_observations:
            return raw_expert, denormalize_observation(agent, vecnorm)
        return expert, agent

    def score(self, batch: TensorDictBase, agent: TensorDictBase) -> None:
        """Step 4's one pass of the discriminator: ``disc_logit`` of every pair of ``batch``. ``agent``: the
        batch's pairs as :meth:`disc_inputs` gave them to the update (flat), which a method that reads raw
        observations scores instead of the batch itself."""
        if not self.raw_observations:
            self.disc(batch)
            return
        batch.set("disc_logit", self.disc(agent)["disc_logit"].reshape(*batch.shape, 1))

    def ppo_update(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        """Step 5: PPO on ``batch``, the update that brings the run to ``frames``; successes are bootstrapped as
        ``bootstrap_success`` says until ``bootstrap_success_until`` frames, not from then on."""
        self.ppo.bootstrap_success = self.bootstraps_success(frames)
        return self.ppo.update(batch)

    def bootstraps_success(self, frames: int) -> bool | str:
        """``PPOUpdater.bootstrap_success`` of the update that brings the run to ``frames``
        (:func:`bootstrap_success_at`).

        >>> comps = Components(*[None] * 7, bootstrap_success=True, bootstrap_success_until=8192)
        >>> [comps.bootstraps_success(f) for f in (4096, 8192)]
        [True, False]
        """
        return bootstrap_success_at(self.bootstrap_success, self.bootstrap_success_until, frames)

    def stateful(self) -> dict[str, Any]:
        return {"actor": self.actor, "critic": self.critic, "ppo": self.ppo, "disc": self.disc,
                "disc_optim": self.trainer.optimizer, "split": self.split, "reward": self.reward}


def bootstrap_success_at(setting: bool | str, until: int, frames: int) -> bool | str:
    """``PPOUpdater.bootstrap_success`` of the update that brings a run to ``frames``: ``setting``
    (``--bootstrap-success``) until ``until`` frames (``--bootstrap-success-until``; 0: the whole run), then
    False, the reference's true terminals.

    >>> [bootstrap_success_at("positive", 8192, f) for f in (4096, 8192)], bootstrap_success_at(True, 0, 10**9)
    (['positive', False], True)
    """
    return False if until and frames >= until else setting


def build_ppo(cfg: Config, actor: Any, critic: Any) -> PPOUpdater:
    """The PPO updater of ``cfg`` (stock GAE + ClipPPOLoss, lr decayed linearly to 0 over the run). One clip range
    serves the ratio and the value loss, as the reference's ``clip_param`` (``rlf/algos/on_policy/ppo.py`` L30-42)."""
    iterations = -(-cfg.total_frames // cfg.env.frames_per_batch)
    return PPOUpdater(actor, critic, lr=cfg.ppo.lr, epochs=cfg.ppo.epochs, num_minibatches=cfg.ppo.minibatches,
                      clip_epsilon=cfg.ppo.clip_epsilon, clip_value=cfg.ppo.clip_epsilon,
                      entropy_coeff=cfg.ppo.entropy_coeff, gamma=cfg.ppo.gamma,
                      lmbda=cfg.ppo.gae_lambda, max_grad_norm=cfg.ppo.max_grad_norm, total_updates=iterations,
                      bootstrap_truncation=cfg.ppo.bootstrap_truncation,
                      bootstrap_success=cfg.research.bootstrap_success)


def build_trainer(cfg: Config, disc: torch.nn.Module, split: ExploratorySplit,
                  exploratory: bool | None = None) -> DiscriminatorTrainer:
    """The discriminator update of ``cfg``: ``disc``'s loss (negatives, gradient penalty), its Adam optimiser
    and the schedule, gate and sampling of the exploratory positives from ``split``. ``exploratory`` (default:
    the method's) says whether the split's pairs join the positives (a probe compares both)."""
    if METHODS[cfg.method].discriminator == "smiling":  # two score models, SMILING's own update
        steps = max(1, round(SMILING_STEPS_PER_FRAME * cfg.env.frames_per_batch))
        return ScoreMatchingTrainer(disc, split, lr=SMILING_LR, batch_size=SMILING_BATCH,
                                    expert_steps=cfg.disc.score_expert_steps, learner_steps=steps)
    loss = DiscriminatorLoss(disc, negatives=cfg.edail.negatives, gradient_penalty_coeff=cfg.disc.grad_penalty)
    return DiscriminatorTrainer(loss, torch.optim.Adam(disc.parameters(), lr=cfg.disc.lr), split,
                                batch_size=cfg.disc.batch_size, epochs=cfg.disc.epochs,
                                min_steps=cfg.research.disc_min_steps,
                                exploratory=cfg.exploratory if exploratory is None else exploratory,
                                explore_gate=cfg.research.explore_gate,
                                explore_sampling=cfg.research.explore_sampling)


def expert_pairs(cfg: Config, demos: TensorDictBase | None = None) -> TensorDictBase:
    """The expert pairs (raw observations, actions) a run of ``cfg`` trains on: its seed's ``demo_fraction``
    subset of ``demos``, by default the task's (or ``cfg.demos``') demonstration file."""
    demos = load_demos(cfg.demos or cfg.task) if demos is None else demos
    return subset_demos(demos, cfg.demo_fraction, seed=cfg.seed, rng=cfg.demo_subset_rng).select(OBS, ACT)


def build_split(cfg: Config, device: torch.device | str = "auto") -> ExploratorySplit:
    """The exploratory split of ``cfg``: capacity, tau's lower clip, and the options that gate admission (the
    support box, the task's admissibility entry), its buffer on ``device``. The loop and :mod:`restore` both
    build it here."""
    return ExploratorySplit(capacity=cfg.edail.capacity, tau_min=cfg.edail.tau_min, device=device,
                            support_margin=cfg.research.explore_support_margin or None,
                            admit_key=ADMISSIBLE if cfg.research.explore_admissible else None)


def build_split_step(cfg: Config, split: ExploratorySplit) -> GatedSplit | NoSplit:
    """Step 4 of ``cfg``'s method: ``split`` with the gates ``cfg`` turns on (with ``--explore-admissible``, the
    task's rule), or :class:`NoSplit` for a method without exploratory positives."""
    if not cfg.exploratory:
        return NoSplit()
    return GatedSplit(split, admissible_rule(cfg.task) if cfg.research.explore_admissible else None)


def build_actor_critic(cfg: Config, obs_dim: int, act_dim: int, action_spec: Any = None,
                       device: torch.device | str = "cpu") -> tuple[Any, Any]:
    """The run's actor and critic (``--ppo-hidden``, ``--log-std-init``; actions bounded by ``action_spec``), on
    ``device``: what a run trains and what its checkpoint's ``actor`` / ``critic`` load into."""
    actor, critic = make_actor_critic(obs_dim, act_dim, hidden=cfg.ppo.hidden, log_std_init=cfg.ppo.log_std_init,
                                      action_spec=action_spec)
    return actor.to(device), critic.to(device)


def build_components(cfg: Config, obs_dim: int, act_dim: int, action_spec: Any,
                     device: torch.device | None = None) -> Components:
    """Actor/critic, discriminator + loss + optimiser, exploratory split, reward and PPO updater of ``cfg``, on
    ``device`` (default: ``--device``'s). Networks are moved before their optimisers are made."""
    device = learner_device(cfg.run.device) if device is None else device
    method = METHODS[cfg.method]
    actor, critic = build_actor_critic(cfg, obs_dim, act_dim, action_spec, device)
    disc = build_discriminator(method, cfg, obs_dim, act_dim)
    disc = disc.to(device) if disc is not None else None
    split = build_split(cfg, device).to(device)
    explore = build_split_step(cfg, split)  # an unknown rule fails here, before any frame
    trainer = build_trainer(cfg, disc, split)
    reward = AsymmetricReward(bias=cfg.edail.bias, reward_map=method.reward_map,
                              normalize_returns=cfg.edail.reward_norm, gamma=cfg.ppo.gamma,
                              return_start=cfg.edail.reward_norm_start).to(device)
    ppo = build_ppo(cfg, actor, critic)
    draws = cfg.research.reward_draws
    if method.raw_observations and draws > 1:
        raise InputError(f"--reward-draws averages a classifier's draws; --method {cfg.method} takes none")
    rescore = DrawAveragedLogit(disc, draws) if disc is not None and draws > 1 else torch.nn.Identity()
    return Components(actor, critic, disc, trainer, reward, ppo, rescore, explore,
                      cfg.research.bootstrap_success, cfg.research.bootstrap_success_until, device,
                      method.raw_observations)


def observation_normaliser(decay: float = 1.0, counting: str = "every_call", scale_rule: str = "clamp", *,
                           stats: TensorDictBase | None = None, lock: Any = None) -> StableVecNorm:
    """The observation normaliser of the training envs (``--obs-norm-decay``, ``--obs-norm-counting``,
    ``--obs-norm-scale``), one set of statistics over every env of a batch; ``stats``/``lock``: shared ones."""
    return StableVecNorm(in_keys=[OBS], decay=decay, reduce_batch_dims=True, shared_data=stats, lock=lock,
                         counting=counting, scale_rule=scale_rule)


def make_train_env(task: str, num_envs: int, seed: int | None, init_noise: float = 0.0,
                   stats: TensorDictBase | None = None, lock: Any = None, obs_norm_decay: float = 1.0,
                   obs_clip: float = 10.0, env_options: dict[str, Any] | None = None,
                   obs_norm_counting: str = "every_call", obs_norm_scale: str = "clamp") -> TransformedEnv:
    """A training (or evaluation) env: ``make_env`` + ``StableVecNorm`` on the observation (one set of stats for
    all envs, decay ``obs_norm_decay``; 1.0 is count-based; ``counting=obs_norm_counting``,
    ``scale_rule=obs_norm_scale``), then a ``ClipTransform`` to ``±obs_clip`` when ``obs_clip > 0``. The
    defaults are the reference's VecNormalize (count-based, clip 10) but for what it counts and its scale
    (docs/concepts.md, "Deviations", rows 22-23). :func:`env_vecnorm` finds the normaliser again.

    ``stats``/``lock``: the shared-memory statistics of :func:`share_vecnorm_stats` (collector workers
    build their env with this module-level function, so every worker updates the same statistics).
    ``env_options``: task options for ``make_env`` (see :func:`train_env_options`).
    """
    vecnorm = observation_normaliser(obs_norm_decay, obs_norm_counting, obs_norm_scale, stats=stats, lock=lock)
    env = make_env(task, num_envs=num_envs, seed=seed, init_noise=init_noise, **(env_options or {}))
    env.append_transform(vecnorm)  # after the task's StepCounter + RewardSum (no nested TransformedEnv)
    if obs_clip:
        env.append_transform(ClipTransform(in_keys=[OBS], low=-obs_clip, high=obs_clip))
    return env


def obs_norm_options(cfg: Config) -> dict[str, Any]:
    """The observation-normaliser keywords of :func:`make_train_env` that ``cfg`` sets."""
    return dict(obs_norm_decay=cfg.env.obs_norm_decay, obs_clip=cfg.env.obs_clip,
                obs_norm_counting=cfg.env.obs_norm_counting, obs_norm_scale=cfg.env.obs_norm_scale)


def arm_joint_options(arm_joint_limits: str) -> dict[str, Any]:
    """``make_env`` keywords for the FetchPush arm's joint limits: ``arm_joint_limits`` unless it is the default
    ``"limited"``, which passes nothing, so tasks without the option are built as before."""
    return {"arm_joint_limits": arm_joint_limits} if arm_joint_limits != "limited" else {}


def task_env_options(cfg: Config) -> dict[str, Any]:
    """Task options of *every* env of a run, training and evaluation: :func:`arm_joint_options` of ``cfg``."""
    return arm_joint_options(cfg.env.arm_joint_limits)


def train_env_options(cfg: Config) -> dict[str, Any]:
    """Task options of the *training* envs: :func:`task_env_options`, plus ``end_on_success=False`` when
    ``cfg.env.train_end_on_success`` is off and the task ends at success (the evaluation envs always keep the
    task's protocol)."""
    options = task_env_options(cfg)
    if not cfg.env.train_end_on_success and task_spec(cfg.task).end_on_success:
        options["end_on_success"] = False
    return options


def make_envs(cfg: Config) -> tuple[TransformedEnv, StableVecNorm, TransformedEnv, StableVecNorm]:
    """``(train_env, vecnorm, eval_env, eval_vecnorm)`` of ``cfg``: ``num_envs`` training envs sharing one
    normaliser (seeds ``seed + i``), and ``eval_episodes`` evaluation envs (seeds ``seed + EVAL_SEED_OFFSET + i``) whose
    normaliser :func:`evaluate_now` loads from the training one."""
    norm = obs_norm_options(cfg)
    train_env = make_train_env(cfg.task, cfg.env.num_envs, cfg.seed, cfg.env.init_noise, **norm,
                               env_options=train_env_options(cfg))
    eval_env = make_train_env(cfg.task, cfg.run.eval_episodes, cfg.seed + EVAL_SEED_OFFSET, cfg.env.init_noise, **norm,
                              env_options=task_env_options(cfg))
    return train_env, env_vecnorm(train_env), eval_env, env_vecnorm(eval_env)


def env_vecnorm(env: TransformedEnv) -> StableVecNorm:
    """The observation normaliser of a :func:`make_train_env` env."""
    return next(t for t in env.transform if isinstance(t, StableVecNorm))


def share_vecnorm_stats(vecnorm: VecNormV2) -> TensorDictBase:
    """Move ``vecnorm``'s statistics (as they are: zeros until the first reset) to shared memory; return them.

    The main process keeps reading the live values (expert normalisation, evaluation, checkpoints) while
    the collector workers update them.
    """
    if not bool(vecnorm.initialized):
        raise RuntimeError("share_vecnorm_stats: the VecNormV2 has no statistics yet (attach it to the env first)")
    stats = TensorDict(loc=vecnorm._loc, var=vecnorm._var, count=vecnorm._count).clone().share_memory_()
    vecnorm.load_state_dict({"initialized": torch.tensor(True),
                             "_extra_state": stats.flatten_keys(VecNormV2.SEP).to_dict()})
    return stats


def load_vecnorm_state(vecnorm: VecNormV2, state: dict[str, Any]) -> None:
    """``vecnorm.load_state_dict(state)``, but in place when the statistics are shared with collector workers
    (``VecNormV2.set_extra_state`` would replace the shared tensors by the checkpoint's)."""
    if not (bool(vecnorm.initialized) and vecnorm._stats_are_shared()):
        vecnorm.load_state_dict(state)
        return
    saved = TensorDict(state["_extra_state"]).unflatten_keys(VecNormV2.SEP)
    TensorDict(loc=vecnorm._loc, var=vecnorm._var, count=vecnorm._count).update_(saved)


def make_collector(cfg: Config, train_env: TransformedEnv, actor: Any, vecnorm: VecNormV2) -> Any:
    """The training collector of ``cfg.env.collector`` (batches ``[num_envs, frames_per_batch / num_envs]``).

    * ``"sync"`` (default): ``Collector(train_env, actor)`` in this process, the reference's behaviour.
    * ``"multisync"``: ``MultiSyncCollector`` of ``collector_workers`` processes with ``num_envs / workers``
      envs each, concatenated along the env dim. The workers wait while the main process updates, so every
      batch is collected by the current policy, as in ``"sync"``.
    * ``"async"``: ``MultiAsyncCollector`` of ``collector_workers`` processes with ``num_envs`` envs each:
      a worker starts its next batch as soon as it has handed one over, so collection overlaps the update.
      The policy's weights are in shared memory: the first part of a batch is collected while the previous
      update is still changing them (every stored ``action_log_prob`` is the one of the weights that acted).

    With an ``actor`` off the CPU (``--device cuda``) the collector acts with its own CPU copy of it
    (:func:`~edail_common.devices.collector_devices`), refreshed after each update by
    :func:`~edail_common.devices.sync_collector_policy`.

    Both multi-process modes build ``train_env``'s envs in the workers instead (``train_env`` is closed
    here; it served for the specs) and share ``vecnorm``'s statistics with them. Their step order across
    processes is the OS scheduler's, so they are not bit-reproducible.
    """
    if cfg.env.collector == "sync":
        return Collector(train_env, actor, frames_per_batch=cfg.env.frames_per_batch, total_frames=-1,
                         auto_register_policy_transforms=False, **collector_devices(actor))
    stats = share_vecnorm_stats(vecnorm)
    train_env.close()
    workers = cfg.env.collector_workers
    per_worker = cfg.env.num_envs // workers if cfg.env.collector == "multisync" else cfg.env.num_envs
    env_kwargs = [dict(task=cfg.task, num_envs=per_worker, seed=cfg.seed + i * per_worker,
                       init_noise=cfg.env.init_noise, stats=stats, lock=vecnorm.lock, **obs_norm_options(cfg),
                       env_options=train_env_options(cfg)) for i in range(workers)]
    # create_env_kwargs travel to the workers with torch's pickler (shared memory stays shared); the env
    # function itself is cloudpickled, which would copy tensors bound into it.
    common = dict(create_env_kwargs=env_kwargs, frames_per_batch=cfg.env.frames_per_batch, total_frames=-1,
                  num_threads=cfg.run.threads, auto_register_policy_transforms=False, **collector_devices(actor))
    if cfg.env.collector == "multisync":
        return MultiSyncCollector([make_train_env] * workers, actor, cat_results=0, **common)
    return MultiAsyncCollector([make_train_env] * workers, actor, **common)


def close_collector(collector: Any) -> None:
    """``collector.shutdown()``, then the shutdown of its weight-sync schemes (torchrl 0.14.1 leaves the
    multi-process collectors' ``SharedMemWeightSyncScheme`` to ``__del__``, which then hangs the interpreter
    at exit while starting a queue thread)."""
    collector.shutdown()
    for scheme in (getattr(collector, "_weight_sync_schemes", None) or {}).values():
        scheme.shutdown()


def reseed_collector(cfg: Config, collector: Any, seed: int, *, running: bool) -> None:
    """``collector.set_seed(seed); collector.reset()``, except for a running ``"async"`` collector, whose
    workers are mid-batch (its runs are not reproducible anyway)."""
    if running and cfg.env.collector == "async":
        return
    collector.set_seed(seed)
    collector.reset()
