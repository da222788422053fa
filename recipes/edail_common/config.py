"""The training configuration: one dataclass, a short note per field, presets, and a CLI parser.

Every recipe (``recipes/edail_<task>.py``) is a :class:`Config` with its task's Table I values and a call to
:func:`edail_common.main` (``train`` after parsing the flags). Any field can be overridden on the command line
(``--field-name value``).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
from dataclasses import dataclass, field, fields
from typing import Any, get_type_hints

from edail_trl.errors import InputError
from edail_trl.ppo import SUCCESS_BOOTSTRAP_MODES

from .methods import METHODS as _METHOD_TABLE
from .methods import check_method_overrides

METHODS = tuple(_METHOD_TABLE)
LOGGERS = ("wandb", "csv", "none")
# sync: the reference (one in-process Collector); the other two are opt-in speed modes (docs/benchmarks.md)
COLLECTORS = ("sync", "multisync", "async")


def _f(default: Any, note: str, **kw: Any) -> Any:
    return field(default=default, metadata={"help": note, **kw})


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean, got {text!r}")


def _parse_success_mode(text: str) -> bool | str:
    return "positive" if text.lower() == "positive" else _parse_bool(text)


@dataclass
class Config:
    # --- experiment -------------------------------------------------------------------------------------
    task: str = _f("fetchpush", "task name, see edail_trl.envs.TASKS")
    method: str = _f("edail", "which composition of components to train", choices=METHODS)
    seed: int = _f(0, "seeds torch, the demo subset and the envs (env i gets seed + i)")
    total_frames: int = _f(5_000_000, "environment steps to train for (Table I 'Env Steps')")
    preset: str | None = _f(None, "named override set applied before the CLI overrides: 'smoke', "
                                   "'reference', 'tuned' (see PRESETS)")
    # --- data -------------------------------------------------------------------------------------------
    demos: str | None = _f(None, "path of a demonstration .npz; default: the task's shipped dataset")
    demo_fraction: float = _f(0.01, "fraction of the demonstration pairs used (paper: 0.01 or 0.1)")
    init_noise: float = _f(0.0, "uniform noise on initial states, train and eval (paper's Ant ablation: "
                                "0.01 / 0.03 / 0.05)")
    # --- collection -------------------------------------------------------------------------------------
    num_envs: int = _f(32, "parallel training envs (reference: 32); frames_per_batch is split across them")
    frames_per_batch: int = _f(4096, "frames per PPO iteration (reference: 32 envs x 128 steps)")
    reset_at_checkpoint: bool = _f(False, "reset and reseed every training env at each checkpoint, so that a "
                                          "resumed run is bit-identical to an uninterrupted one (False: the "
                                          "reference, envs only reset at episode ends; a resumed run starts "
                                          "fresh episodes once, at the resume point)")
    collector: str = _f("sync", "sync: in-process Collector (reference, bit-reproducible); multisync: collector_workers "
                                "processes step num_envs/workers envs each, same policy per batch; async: the next batch "
                                "is collected during the update (policy lag); see docs/benchmarks.md",
                        choices=COLLECTORS)
    collector_workers: int = _f(2, "worker processes of the multisync / async collectors")
    obs_norm_decay: float = _f(1.0, "decay per frame of the observation normaliser's running mean/var (1.0: "
                                     "count-based, the reference's VecNormalize; < 1: VecNormV2's EMA, memory "
                                     "~1/(1-decay) frames; 0.9999 was an earlier default)")
    obs_clip: float = _f(10.0, "clip normalised observations to +-obs_clip, for the policy, D and the expert "
                               "batches (reference: 10; 0: no clip, an earlier default)")
    train_end_on_success: bool = _f(True, "training episodes end at the first success, as the task does (False: "
                                          "they run on to the time limit, success stays sticky; evaluation keeps "
                                          "the task's protocol; no effect on tasks that never end at success)")
    # --- discriminator (DRAIL diffusion classifier) -----------------------------------------------------
    disc_hidden: int = _f(1024, "width of the denoiser MLP (Table I 'D Hidden Dim')")
    disc_depth: int = _f(3, "hidden layers computed (Table I 'D Layer' 5 -> 3, 3 -> 1; see docs/concepts.md)")
    disc_lr: float = _f(1e-3, "Adam learning rate of the discriminator (Table I 'D LR')")
    disc_batch_size: int = _f(128, "expert, exploratory and agent minibatch size (Table I 'Batch Size')")
    disc_epochs: int = _f(1, "passes over the expert minibatches per iteration (reference n-drail-epochs)")
    disc_num_samples: int = _f(1, "(t, eps) draws averaged per diffusion loss (reference: 1)")
    disc_antithetic: bool = _f(False, "antithetic timesteps t / T-1-t (DRAIL code) instead of uniform (EDAIL)")
    disc_grad_penalty: float = _f(0.0, "gradient-penalty coefficient (reference: 0)")
    disc_common_noise: bool = _f(False, "both class branches on the same (t, eps) draws (False: each branch "
                                        "draws its own, the reference)")
    reward_draws: int = _f(1, "(t, eps) draws averaged per pair for the reward (the exploratory split and the "
                              "loss keep one draw; reference: 1)")
    disc_min_steps: int = _f(1, "at least this many disc steps per iteration, via extra passes over a small "
                                "expert set (1: the reference's disc_epochs x expert batches, 1 at 1 % Push)")
    # --- EDAIL -------------------------------------------------------------------------------------------
    bias: float = _f(0.4, "shift b of the asymmetric reward log D - log(1-D) + b (Eq. 8)")
    exploratory: bool = _f(True, "use agent pairs with D >= tau as extra positives (Eq. 3-5)")
    explore_capacity: int = _f(1024, "FIFO capacity of the exploratory buffer (reference: 1024; docs/concepts.md, "
                                     "\"Deviations\", note 4)")
    tau_min: float = _f(0.9, "lower clip of tau = mean D(expert) (reference: 0.9)")
    explore_sampling: str = _f("without_replacement", "how exploratory batches are drawn: "
                               "'without_replacement' (the reference: each disc update shuffles the buffer "
                               "once into disjoint batches, and the update ends when they run out) or "
                               "'with_replacement' (each step draws uniformly with replacement)",
                               choices=("without_replacement", "with_replacement"))
    explore_gate: str = _f("reference", "when exploratory pairs join the positives: 'reference' (once the buffer "
                                        "holds more than floor(N_expert / batch) batches of pairs, and a second "
                                        "expert batch stands in before; with N_expert >= capacity it never "
                                        "opens) or 'batch' (once it holds one batch; the expert batch alone "
                                        "before)", choices=("reference", "batch"))
    explore_support_margin: float = _f(0.0, "> 0: a pair is exploratory only inside the expert set's "
                                            "per-feature box of normalised observations widened by this "
                                            "margin (0: off, the paper; docs/concepts.md, \"Deviations\", note 20)")
    explore_admissible: bool = _f(False, "a pair is exploratory only in states the task's admissible rule "
                                         "accepts (fetchpush: block on the table; off: the paper; "
                                         "docs/concepts.md, \"Deviations\", note 21)")
    negatives: str = _f("all", "agent pairs used as negatives: 'all' (the reference code) or 'below_tau' (the "
                               "paper's pi_n, D < tau; it let the exploratory buffer lock onto off-table "
                               "FetchPush states, docs/experiments/negatives-all-vs-below-tau.md)",
                               choices=("below_tau", "all"))
    reward_norm: bool = _f(True, "divide the IL reward by the std of its discounted return (reference)")
    # --- PPO ---------------------------------------------------------------------------------------------
    ppo_hidden: int = _f(256, "width of the 2-hidden-layer tanh actor and critic (Table I 'PPO Hidden Dim')")
    ppo_lr: float = _f(1e-4, "Adam learning rate of actor and critic, decayed linearly to 0")
    ppo_epochs: int = _f(10, "PPO epochs per iteration")
    ppo_minibatches: int = _f(32, "minibatches per PPO epoch")
    clip_epsilon: float = _f(0.2, "PPO ratio clip (also the value clip)")
    entropy_coeff: float = _f(1e-3, "entropy bonus coefficient")
    gamma: float = _f(0.99, "discount")
    gae_lambda: float = _f(0.95, "GAE lambda")
    max_grad_norm: float = _f(0.5, "gradient-norm clip of the PPO update")
    bootstrap_truncation: bool = _f(False, "GAE bootstraps at the time limit (False: the time limit is a "
                                           "terminal, as the reference's wrappers make it for Fetch, Hand and "
                                           "Maze; its Hopper, Walker and Ant bootstrap, and their recipes say so)")
    bootstrap_success: bool | str = _f(False, "GAE bootstraps from the critic's value at a success that ends the "
                                              "episode (an absorbing state instead of a terminal worth 0; against "
                                              "survival bias, docs/concepts.md); 'positive': only where that value "
                                              "is positive, i.e. from max(V, 0)", parse=_parse_success_mode)
    bootstrap_success_until: int = _f(0, "with bootstrap_success: from this many frames on, successes are true "
                                         "terminals again, as in the reference (0: never)")
    log_std_init: float = _f(0.0, "initial state-independent log-std of the Gaussian policy")
    # --- BC (method bc: supervised on the demonstrations; the env only evaluates) -----------------------
    bc_steps: int = _f(5000, "Adam steps on the demonstrations")
    bc_batch_size: int = _f(128, "BC minibatch size (reference traj-batch-size)")
    bc_lr: float = _f(1e-3, "BC Adam learning rate, cosine-decayed to 0")
    bc_loss: str = _f("nll", "BC loss: Gaussian NLL of the expert action, or MSE of the mean", choices=("nll", "mse"))
    bc_eval_interval: int = _f(1000, "BC steps between evaluations (0: only at the end)")
    # --- evaluation, logging, checkpoints ----------------------------------------------------------------
    eval_interval: int = _f(100_000, "frames between evaluations (0: only at the end)")
    eval_episodes: int = _f(20, "episodes per evaluation (one per eval env)")
    eval_deterministic: bool = _f(False, "evaluate the mean action (reference: stochastic policy)")
    checkpoint_interval: int = _f(500_000, "frames between checkpoints (always one at the end)")
    logger: str = _f("wandb", "wandb (offline unless logged in), csv or none", choices=LOGGERS)
    wandb_project: str = _f("edail_trl", "W&B project")
    output_dir: str = field(default_factory=lambda: os.environ.get("EDAIL_RUNS", "runs"), metadata={
        "help": "runs are written to <output_dir>/<run_name>/ (default: $EDAIL_RUNS, else runs/; keep long runs "
                "outside a checkout that may be replaced)"})
    run_name: str | None = _f(None, "default: <method>_<task>_<fraction>_s<seed>")
    resume: str | None = _f(None, "checkpoint file to continue from (its config is the base; flags override)")
    stop_at_frames: int = _f(0, "checkpoint and exit at the first iteration that reaches this many frames (0: run "
                                "to total_frames); schedules still span total_frames, so the run resumes on "
                                "exactly; not inherited by --resume")
    keep_checkpoints: bool = _f(False, "also keep checkpoint_<frames>.pt at every checkpoint, not just the last")
    threads: int = _f(1, "torch threads (tiny nets: 1 is fastest)")
    progress: bool = _f(True, "show a progress bar")

    @classmethod
    def from_saved(cls, saved: dict[str, Any]) -> "Config":
        """The config of a saved run (a checkpoint's ``"config"``). A field the saved run predates takes the
        value it had then (:data:`SAVED_DEFAULTS`), so an old run resumes and is evaluated as it ran.

        >>> Config.from_saved({"task": "fetchpush"}).obs_norm_decay   # saved before the field existed
        0.9999
        """
        return cls(**{**SAVED_DEFAULTS, **saved})

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` with a one-line message for out-of-range values."""
        if self.bootstrap_success not in SUCCESS_BOOTSTRAP_MODES:
            raise InputError(f"bootstrap_success must be false, true or positive, got {self.bootstrap_success!r}")
        if self.bootstrap_success_until < 0:
            raise InputError(f"bootstrap_success_until must be >= 0 frames, got {self.bootstrap_success_until}")
        if not math.isfinite(self.bias):
            raise InputError(f"bias must be finite, got {self.bias}")
        if not 0.0 < self.demo_fraction <= 1.0:
            raise InputError(f"demo_fraction must be in (0, 1], got {self.demo_fraction}")
        if not (math.isfinite(self.init_noise) and self.init_noise >= 0.0):
            raise InputError(f"init_noise must be finite and >= 0, got {self.init_noise}")
        if not 0.0 <= self.tau_min <= 1.0:
            raise InputError(f"tau_min must be in [0, 1], got {self.tau_min}")
        if not (math.isfinite(self.explore_support_margin) and self.explore_support_margin >= 0.0):
            raise InputError(f"explore_support_margin must be finite and >= 0 (0: off), got "
                             f"{self.explore_support_margin}")
        for name in ("total_frames", "num_envs", "frames_per_batch", "disc_hidden", "disc_depth",
                     "disc_batch_size", "disc_epochs", "disc_num_samples", "reward_draws", "disc_min_steps",
                     "explore_capacity", "ppo_hidden", "ppo_epochs", "ppo_minibatches", "eval_episodes", "threads",
                     "bc_steps", "bc_batch_size"):
            if getattr(self, name) <= 0:
                raise InputError(f"{name} must be positive, got {getattr(self, name)}")
        if self.frames_per_batch % self.num_envs:
            raise InputError(f"frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                             f"num_envs ({self.num_envs})")
        if not 0.0 < self.obs_norm_decay <= 1.0:
            raise InputError(f"obs_norm_decay must be in (0, 1], got {self.obs_norm_decay}")
        if not (math.isfinite(self.obs_clip) and self.obs_clip >= 0.0):
            raise InputError(f"obs_clip must be finite and >= 0 (0: no clip), got {self.obs_clip}")
        if self.stop_at_frames < 0:
            raise InputError(f"stop_at_frames must be >= 0 (0: off), got {self.stop_at_frames}")
        if self.collector_workers <= 0:
            raise InputError(f"collector_workers must be positive, got {self.collector_workers}")
        if self.collector == "multisync" and (self.num_envs % self.collector_workers
                                              or self.num_envs // self.collector_workers < 2):
            raise InputError(f"collector 'multisync' splits num_envs ({self.num_envs}) over collector_workers "
                             f"({self.collector_workers}): it must be a multiple with at least 2 envs per worker")
        for f in fields(self):
            choices = f.metadata.get("choices")
            if choices and getattr(self, f.name) not in choices:
                raise InputError(f"{f.name} must be one of {', '.join(choices)}; got {getattr(self, f.name)!r}")

    @property
    def name(self) -> str:
        return self.run_name or f"{self.method}_{self.task}_{self.demo_fraction:g}_s{self.seed}"


# Defaults that changed after runs were saved without the field: the value those runs used.
SAVED_DEFAULTS: dict[str, Any] = {"obs_norm_decay": 0.9999, "obs_clip": 0.0,  # EMA, no clip
                                   "reset_at_checkpoint": True, "explore_sampling": "with_replacement",
                                   "explore_gate": "batch"}

# Presets are override dicts applied on top of a recipe's config.
PRESETS: dict[str, dict[str, Any]] = {
    # One iteration of every phase, in well under a minute on 2 CPU cores.
    "smoke": dict(total_frames=1024, frames_per_batch=512, num_envs=2, disc_hidden=64, ppo_hidden=32,
                  ppo_epochs=2, ppo_minibatches=4, eval_interval=512, eval_episodes=2,
                  checkpoint_interval=512, disc_batch_size=32, explore_capacity=256, bc_steps=50,
                  bc_eval_interval=25),
    # The reference's training loop (lipengcheng-nudt/EDAIL; docs/concepts.md, "Deviations"), pinned: these
    # are the defaults today, and the preset keeps them one flag away should a default change. Task-specific
    # values (Table I, the time-limit handling) stay the recipe's.
    "reference": dict(num_envs=32, frames_per_batch=4096, reset_at_checkpoint=False, disc_common_noise=False,
                      disc_min_steps=1, disc_num_samples=1, reward_draws=1, negatives="all",
                      explore_sampling="without_replacement", explore_gate="reference", bootstrap_success=False,
                      explore_admissible=False, explore_support_margin=0.0),
    # The best FetchPush configuration before the loop followed the reference: the earlier defaults (8 envs x
    # 512 steps, resets at checkpoints, shared draws, >= 4 disc steps, GAE bootstrapping at the time limit,
    # exploratory batches with replacement once the buffer holds one batch) plus a lower PPO lr and successes
    # bootstrapped from max(V, 0) (docs/results.md, "FetchPush 1 %").
    "tuned": dict(num_envs=8, frames_per_batch=4096, reset_at_checkpoint=True, disc_common_noise=True,
                  disc_min_steps=4, bootstrap_truncation=True, explore_sampling="with_replacement",
                  explore_gate="batch", ppo_lr=3e-5, bootstrap_success="positive"),
}


def apply_preset(cfg: Config, preset: str | None) -> Config:
    if preset is None:
        return cfg
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    return dataclasses.replace(cfg, preset=preset, **PRESETS[preset])


def parse_args(base: Config, argv: list[str] | None = None) -> Config:
    """Override ``base`` from the command line: ``--preset smoke --seed 3 --total-frames 2e6``.

    Precedence: recipe defaults < preset < explicit flags. With ``--resume`` the checkpoint's own config
    (which already holds its preset) replaces the first two; explicit flags still override.
    """
    hints = get_type_hints(Config)
    parser = argparse.ArgumentParser(description=f"EDAIL recipe for task {base.task!r}")
    for f in fields(Config):
        kind = hints[f.name]
        conv: Any = str
        if "parse" in f.metadata:  # a field with its own syntax (e.g. a boolean or a named mode)
            conv = f.metadata["parse"]
        elif kind is bool:
            conv = _parse_bool
        elif kind is int:
            conv = lambda s: int(float(s))  # noqa: E731  accepts 2e6
        elif kind is float:
            conv = float
        text = f"{f.metadata.get('help', '')} (default: {getattr(base, f.name)})"
        # argparse %-formats help strings; notes such as "1 % Push" must not reach it raw.
        parser.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=conv, default=None,
                            choices=f.metadata.get("choices"), help=text.replace("%", "%%"))
    args = vars(parser.parse_args(argv))
    preset = args.pop("preset")
    if args["resume"]:  # continue the checkpointed run with its own configuration (its preset included)
        from .run_io import load_checkpoint
        # a stop point belongs to the invocation that set it, not to the run
        cfg = dataclasses.replace(Config.from_saved(load_checkpoint(args["resume"])["config"]), stop_at_frames=0)
    else:
        cfg = apply_preset(base, preset)
    overrides = {k: v for k, v in args.items() if v is not None}
    check_method_overrides(overrides.get("method", cfg.method), overrides)
    return dataclasses.replace(cfg, **overrides)
