"""The training configuration: a dataclass per component, a short note per field, presets, and the CLI.

Every recipe (``recipes/edail_<task>.py``) is a :class:`Config` with its task's Table I values and a call to
:func:`edail_common.main`. The groups follow the pieces of Algorithm 1: ``env`` (envs, collection,
observation normaliser), ``disc`` (the diffusion discriminator), ``edail`` (the exploratory positives and the
asymmetric reward), ``ppo``, ``bc`` (the BC baseline), ``run`` (evaluation, logging, checkpoints) and
``research`` (options that change what the reference does; docs/concepts.md, "Deviations").

Every field also has a *flat name*, unique across groups (``ppo.lr`` is ``ppo_lr``): it is the command-line
flag (``--ppo-lr 3e-5``), the key of presets and grid overrides, and the key under which runs save their
config (checkpoints, ``config.json``).

    >>> cfg = Config.from_flat(task="maze2d", ppo_lr=3e-5)
    >>> cfg.ppo.lr, cfg.flat()["ppo_lr"], cfg.replace(seed=3).seed
    (3e-05, 3e-05, 3)
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union, get_args, get_origin, get_type_hints

import tyro

from edail_trl.errors import InputError
from edail_trl.ppo import SUCCESS_BOOTSTRAP_MODES, TRUNCATION_MODES

from .devices import DEVICES
from .methods import METHODS as _METHOD_TABLE
from .methods import METHOD_FIXED_FIELDS, check_method_overrides, method_spec
from .run_io import load_run_checkpoint

METHODS = tuple(_METHOD_TABLE)
LOGGERS = ("wandb", "csv", "none")
# sync: the reference (one in-process Collector); the other two are opt-in speed modes (docs/benchmarks.md)
COLLECTORS = ("sync", "multisync", "async")

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _bool_from_str(args: list[str]) -> bool:
    text = args[0].lower()
    if text in _TRUE or text in _FALSE:
        return text in _TRUE
    raise ValueError(f"expected a boolean (true/false), got {args[0]!r}")


def _success_mode_from_str(args: list[str]) -> bool | str:
    return "positive" if args[0].lower() == "positive" else _bool_from_str(args)


def _truncation_mode_from_str(args: list[str]) -> bool | str:
    return "own_value" if args[0].lower() == "own_value" else _bool_from_str(args)


# Command-line syntax: booleans as values (``--progress false``), ints in float notation (``--total-frames
# 2e6``), and the success-bootstrap mode ``false|true|positive``.
Bool = Annotated[bool, tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="{true,false}", instance_from_str=_bool_from_str, is_instance=lambda x: isinstance(x, bool),
    str_from_instance=lambda x: [str(x).lower()])]
Int = Annotated[int, tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="INT", instance_from_str=lambda a: int(float(a[0])),
    is_instance=lambda x: isinstance(x, int) and not isinstance(x, bool), str_from_instance=lambda x: [str(x)])]
SuccessMode = Annotated[Union[bool, str], tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="{false,true,positive}", instance_from_str=_success_mode_from_str,
    is_instance=lambda x: x in SUCCESS_BOOTSTRAP_MODES, str_from_instance=lambda x: [str(x).lower()])]
TruncationMode = Annotated[Union[bool, str], tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="{false,true,own_value}", instance_from_str=_truncation_mode_from_str,
    is_instance=lambda x: x in TRUNCATION_MODES, str_from_instance=lambda x: [str(x).lower()])]


def opt(flat: str, note: str) -> Any:
    """A field's flat name (its flag, ``--`` + the name with ``-``) and its help note."""
    return tyro.conf.arg(name=flat.replace("_", "-"), prefix_name=False, help=note)


@dataclass
class EnvConfig:
    """Training envs, collection and the observation normaliser."""

    init_noise: Annotated[float, opt("init_noise", "uniform noise on initial states, train and eval (paper's Ant "
                                     "ablation: 0.01 / 0.03 / 0.05)")] = 0.0
    num_envs: Annotated[Int, opt("num_envs", "parallel training envs (reference: 32); frames_per_batch is split "
                                 "across them")] = 32
    frames_per_batch: Annotated[Int, opt("frames_per_batch", "frames per PPO iteration (reference: 32 envs x 128 "
                                         "steps)")] = 4096
    collector: Annotated[Literal[COLLECTORS], opt(
        "collector", "sync: in-process Collector (reference, bit-reproducible); multisync: collector_workers "
        "processes step num_envs/workers envs each, same policy per batch; async: the next batch is collected "
        "during the update (policy lag); see docs/benchmarks.md")] = "sync"
    collector_workers: Annotated[Int, opt("collector_workers", "worker processes of the multisync / async "
                                          "collectors")] = 2
    obs_norm_decay: Annotated[float, opt("obs_norm_decay", "decay per frame of the observation normaliser's "
                                         "running mean/var (1.0: count-based, the reference's VecNormalize; < 1: "
                                         "VecNormV2's EMA, memory ~1/(1-decay) frames)")] = 1.0
    obs_clip: Annotated[float, opt("obs_clip", "clip normalised observations to +-obs_clip, for the policy, D and "
                                   "the expert batches (reference: 10; 0: no clip)")] = 10.0
    obs_norm_counting: Annotated[Literal["every_call", "per_env_step"], opt(
        "obs_norm_counting", "which observations the normaliser counts: 'every_call' (VecNormV2: every env's next "
        "observation at a step, terminal ones included, and the whole batch again at a partial reset) or "
        "'per_env_step' (the reference's VecNormalize: one row per env per step, a finished env's reset "
        "observation in place of its terminal one)")] = "every_call"
    obs_norm_scale: Annotated[Literal["clamp", "add_eps"], opt(
        "obs_norm_scale", "the normaliser's scale: 'clamp' max(sqrt(var), 1e-4) or 'add_eps' sqrt(var + 1e-8) (the "
        "reference's); they differ for features with std below ~3e-4")] = "clamp"
    arm_joint_limits: Annotated[Literal["limited", "unlimited"], opt(
        "arm_joint_limits", "fetchpush only: 'limited' (gymnasium-robotics' Fetch model, the demonstrations') or "
        "'unlimited' (its seven torso/head/arm joints without limits, as in the reference's gym 0.17 model under "
        "MuJoCo 2.1); training and evaluation envs alike")] = "limited"
    train_end_on_success: Annotated[Bool, opt("train_end_on_success", "training episodes end at the first "
                                              "success, as the task does (False: they run on to the time limit, "
                                              "success stays sticky; evaluation keeps the task's protocol)")] = True


@dataclass
class DiscConfig:
    """The DRAIL diffusion discriminator and its update."""

    hidden: Annotated[Int, opt("disc_hidden", "width of the denoiser MLP (Table I 'D Hidden Dim')")] = 1024
    depth: Annotated[Int, opt("disc_depth", "hidden layers computed (Table I 'D Layer' 5 -> 3, 3 -> 1; see "
                              "docs/concepts.md)")] = 3
    lr: Annotated[float, opt("disc_lr", "Adam learning rate of the discriminator (Table I 'D LR')")] = 1e-3
    batch_size: Annotated[Int, opt("disc_batch_size", "expert, exploratory and agent minibatch size (Table I "
                                   "'Batch Size')")] = 128
    epochs: Annotated[Int, opt("disc_epochs", "passes over the expert minibatches per iteration (reference "
                               "n-drail-epochs)")] = 1
    num_samples: Annotated[Int, opt("disc_num_samples", "(t, eps) draws averaged per diffusion loss (reference: "
                                    "1)")] = 1
    grad_penalty: Annotated[float, opt("disc_grad_penalty", "gradient-penalty coefficient (reference: 0)")] = 0.0
    score_expert_steps: Annotated[Int, opt("score_expert_steps", "--method smiling: steps that train the expert "
                                           "score model before it is frozen (its authors': 20,000)")] = 20_000
    score_grid: Annotated[Int, opt("score_grid", "--method smiling: timesteps of the reward's grid, dividing "
                                   "T = 5000 (its authors': 500)")] = 500


@dataclass
class EDAILConfig:
    """EDAIL's two changes to DRAIL: exploratory positives (Eq. 3-5) and the asymmetric reward (Eq. 8)."""

    bias: Annotated[float, opt("bias", "shift b of the asymmetric reward log D - log(1-D) + b (Eq. 8)")] = 0.4
    capacity: Annotated[Int, opt("explore_capacity", "FIFO capacity of the exploratory buffer (reference: 1024; "
                                 "docs/concepts.md, \"Deviations\", note 4)")] = 1024
    tau_min: Annotated[float, opt("tau_min", "lower clip of tau = mean D(expert) (reference: 0.9)")] = 0.9
    negatives: Annotated[Literal["below_tau", "all"], opt(
        "negatives", "agent pairs used as negatives: 'all' (the reference code) or 'below_tau' (the paper's pi_n, "
        "D < tau; docs/experiments/negatives-all-vs-below-tau.md)")] = "all"
    reward_norm: Annotated[Bool, opt("reward_norm", "divide the IL reward by the std of its discounted return "
                                     "(reference)")] = True
    reward_norm_start: Annotated[Literal["zero", "first_reward"], opt(
        "reward_norm_start", "the normaliser's running return before the first step: 'zero' or 'first_reward' "
        "(the reference's, whose first return is (1 + gamma) r_0; docs/concepts.md, \"Deviations\", row 16)")] = "zero"


@dataclass
class PPOConfig:
    """The PPO learner (stock ClipPPOLoss, GAE once per rollout, lr decayed linearly to 0)."""

    hidden: Annotated[Int, opt("ppo_hidden", "width of the 2-hidden-layer tanh actor and critic (Table I 'PPO "
                               "Hidden Dim')")] = 256
    lr: Annotated[float, opt("ppo_lr", "Adam learning rate of actor and critic, decayed linearly to 0")] = 1e-4
    epochs: Annotated[Int, opt("ppo_epochs", "PPO epochs per iteration")] = 10
    minibatches: Annotated[Int, opt("ppo_minibatches", "minibatches per PPO epoch")] = 32
    clip_epsilon: Annotated[float, opt("clip_epsilon", "PPO ratio clip (also the value clip)")] = 0.2
    entropy_coeff: Annotated[float, opt("entropy_coeff", "entropy bonus coefficient")] = 1e-3
    gamma: Annotated[float, opt("gamma", "discount")] = 0.99
    gae_lambda: Annotated[float, opt("gae_lambda", "GAE lambda")] = 0.95
    max_grad_norm: Annotated[float, opt("max_grad_norm", "gradient-norm clip of the PPO update")] = 0.5
    bootstrap_truncation: Annotated[TruncationMode, opt(
        "bootstrap_truncation", "GAE at the time limit: false (a terminal, as the reference's wrappers make it for "
        "Fetch, Hand and Maze), true (bootstraps gamma V(s_T) from the real final observation) or own_value (the "
        "limit step's target is its own value V(s_{T-1}), advantage 0: the reference's bad_masks for Hopper, "
        "Walker and Ant, whose recipes use it)")] = False
    log_std_init: Annotated[float, opt("log_std_init", "initial state-independent log-std of the Gaussian "
                                       "policy")] = 0.0


@dataclass
class BCConfig:
    """The BC baseline (method bc): supervised on the demonstrations; the env only evaluates."""

    steps: Annotated[Int, opt("bc_steps", "Adam steps on the demonstrations")] = 5000
    batch_size: Annotated[Int, opt("bc_batch_size", "BC minibatch size (reference traj-batch-size)")] = 128
    lr: Annotated[float, opt("bc_lr", "BC Adam learning rate, cosine-decayed to 0")] = 1e-3
    loss: Annotated[Literal["nll", "mse"], opt("bc_loss", "BC loss: Gaussian NLL of the expert action, or MSE of "
                                               "the mean")] = "nll"
    eval_interval: Annotated[Int, opt("bc_eval_interval", "BC steps between evaluations (0: only at the "
                                      "end)")] = 1000


@dataclass
class RunConfig:
    """Evaluation, logging, checkpoints, threads."""

    eval_interval: Annotated[Int, opt("eval_interval", "frames between evaluations (0: only at the end)")] = 100_000
    eval_episodes: Annotated[Int, opt("eval_episodes", "episodes per evaluation (one per eval env)")] = 20
    eval_deterministic: Annotated[Bool, opt("eval_deterministic", "evaluate the mean action (reference: "
                                            "stochastic policy)")] = False
    checkpoint_interval: Annotated[Int, opt("checkpoint_interval", "frames between checkpoints (always one at "
                                            "the end)")] = 500_000
    logger: Annotated[Literal[LOGGERS], opt("logger", "wandb (offline unless logged in), csv or "
                                                           "none")] = "wandb"
    wandb_project: Annotated[str, opt("wandb_project", "W&B project")] = "edail_trl"
    wandb_group: Annotated[Optional[str], opt("wandb_group", "names this configuration's overrides in the W&B "
                                              "group <task>/<method>/<fraction>/<this>, which the runs that "
                                              "differ only in their seed share (default: the preset, if "
                                              "any)")] = None
    output_dir: Annotated[str, opt("output_dir", "runs are written to <output_dir>/<run_name>/ (default: "
                                   "$EDAIL_RUNS, else runs/; keep long runs outside a checkout that may be "
                                   "replaced)")] = field(default_factory=lambda: os.environ.get("EDAIL_RUNS", "runs"))
    run_name: Annotated[Optional[str], opt("run_name", "default: <method>_<task>_<fraction>_s<seed>")] = None
    resume: Annotated[Optional[str], opt("resume", "checkpoint file to continue from (its config is the base; "
                                         "flags override)")] = None
    stop_at_frames: Annotated[Int, opt("stop_at_frames", "checkpoint and exit at the first iteration that reaches "
                                       "this many frames (0: run to total_frames); schedules still span "
                                       "total_frames, so the run resumes on exactly; not inherited by "
                                       "--resume")] = 0
    keep_checkpoints: Annotated[Bool, opt("keep_checkpoints", "also keep checkpoint_<frames>.pt at every "
                                          "checkpoint, not just the last")] = False
    threads: Annotated[Int, opt("threads", "torch threads (tiny nets: 1 is fastest)")] = 1
    device: Annotated[Literal[DEVICES], opt("device", "the learner's device: discriminator, actor/critic updates, "
                                            "expert set, exploratory buffer, reward statistics (auto: cuda when "
                                            "available); envs and collection stay on the CPU")] = "auto"
    progress: Annotated[Bool, opt("progress", "show a progress bar")] = True


@dataclass
class ResearchConfig:
    """Options that change what the reference does, each off (= the reference) by default; docs/concepts.md,
    "Deviations", lists each with its measured effect."""

    reset_at_checkpoint: Annotated[Bool, opt("reset_at_checkpoint", "reset and reseed every training env at each "
                                             "checkpoint, so that a resumed run is bit-identical to an "
                                             "uninterrupted one (False: the reference, envs only reset at episode "
                                             "ends; a resumed run starts fresh episodes once)")] = False
    disc_common_noise: Annotated[Bool, opt("disc_common_noise", "both class branches on the same (t, eps) draws "
                                           "(False: each branch draws its own, the reference)")] = False
    disc_antithetic: Annotated[Bool, opt("disc_antithetic", "antithetic timesteps t / T-1-t (DRAIL code) instead "
                                         "of uniform (EDAIL)")] = False
    disc_min_steps: Annotated[Int, opt("disc_min_steps", "at least this many disc steps per iteration, via extra "
                                       "passes over a small expert set (1: the reference's disc_epochs x expert "
                                       "batches, 1 at 1 % Push)")] = 1
    reward_draws: Annotated[Int, opt("reward_draws", "(t, eps) draws averaged per pair for the reward (the "
                                     "exploratory split and the loss keep one draw; reference: 1)")] = 1
    explore_sampling: Annotated[Literal["without_replacement", "with_replacement"], opt(
        "explore_sampling", "how exploratory batches are drawn: 'without_replacement' (the reference: each disc "
        "update shuffles the buffer once into disjoint batches) or 'with_replacement' (each step draws "
        "uniformly with replacement)")] = "without_replacement"
    explore_gate: Annotated[Literal["reference", "batch"], opt(
        "explore_gate", "when exploratory pairs join the positives: 'reference' (once the buffer holds more than "
        "floor(N_expert / batch) batches of pairs, and a second expert batch stands in before; with N_expert >= "
        "capacity it never opens) or 'batch' (once it holds one batch; the expert batch alone before)")] = "reference"
    explore_support_margin: Annotated[float, opt("explore_support_margin", "> 0: a pair is exploratory only inside "
                                                 "the expert set's per-feature box of normalised observations "
                                                 "widened by this margin (0: off, the paper)")] = 0.0
    explore_admissible: Annotated[Bool, opt("explore_admissible", "a pair is exploratory only in states the "
                                            "task's admissible rule accepts (fetchpush: block on the table; off: "
                                            "the paper)")] = False
    bootstrap_success: Annotated[SuccessMode, opt("bootstrap_success", "GAE bootstraps from the critic's value "
                                                  "at a success that ends the episode (an absorbing state instead "
                                                  "of a terminal worth 0); 'positive': only where that value is "
                                                  "positive, i.e. from max(V, 0)")] = False
    bootstrap_success_until: Annotated[Int, opt("bootstrap_success_until", "with bootstrap_success: from this "
                                                "many frames on, successes are true terminals again, as in the "
                                                "reference (0: never)")] = 0


_GROUPS = {"env": EnvConfig, "disc": DiscConfig, "edail": EDAILConfig, "ppo": PPOConfig, "bc": BCConfig,
           "run": RunConfig, "research": ResearchConfig}


@dataclass
class Config:
    """One run: what to train on, and one group per component."""

    task: Annotated[str, opt("task", "task name, see edail_trl.envs.TASKS")] = "fetchpush"
    method: Annotated[Literal[METHODS], opt("method", "which composition of components to train "  # type: ignore
                                            "(docs/methods.md)")] = "edail"
    seed: Annotated[Int, opt("seed", "seeds torch, the demo subset and the envs (env i gets seed + i)")] = 0
    total_frames: Annotated[Int, opt("total_frames", "environment steps to train for (Table I 'Env "
                                     "Steps')")] = 5_000_000
    demos: Annotated[Optional[str], opt("demos", "path of a demonstration .npz, or minari:<dataset_id> (a local "
                                        "Minari dataset); default: the task's shipped dataset")] = None
    demo_fraction: Annotated[float, opt("demo_fraction", "fraction of the demonstration pairs used (paper: 0.01 "
                                        "or 0.1)")] = 0.01
    demo_subset_rng: Annotated[Literal["torch", "numpy"], opt(
        "demo_subset_rng", "how the seed draws the demonstration subset: 'torch' (torch.randperm) or 'numpy' (the "
        "reference's np.random.default_rng(seed).shuffle; the same pairs as the reference for the same "
        "seed)")] = "torch"
    preset: Annotated[Optional[str], opt("preset", "named override set applied before the flags: 'smoke', "
                                         "'reference', 'tuned' (see PRESETS)")] = None
    env: EnvConfig = field(default_factory=EnvConfig)
    disc: DiscConfig = field(default_factory=DiscConfig)
    edail: EDAILConfig = field(default_factory=EDAILConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    run: RunConfig = field(default_factory=RunConfig)
    research: ResearchConfig = field(default_factory=ResearchConfig)

    # ------------------------------------------------------------------ flat names
    @classmethod
    def from_flat(cls, **values: Any) -> "Config":
        """The config with ``values`` (flat names) over the defaults."""
        unknown = sorted(set(values) - set(FLAT_FIELDS))
        if unknown:
            raise InputError(f"unknown config field(s) {', '.join(unknown)}")
        top = {k: v for k, v in values.items() if FLAT_FIELDS[k][0] is None}
        groups = {g: kind(**{FLAT_FIELDS[k][1]: v for k, v in values.items() if FLAT_FIELDS[k][0] == g})
                  for g, kind in _GROUPS.items()}
        return cls(**top, **groups)

    def flat(self) -> dict[str, Any]:
        """``{flat name: value}`` of every field: what runs save and what presets and flags override."""
        return {name: getattr(self, attr) if group is None else getattr(getattr(self, group), attr)
                for name, (group, attr) in FLAT_FIELDS.items()}

    def replace(self, **values: Any) -> "Config":
        """A copy with ``values`` (flat names) replaced: ``cfg.replace(ppo_lr=3e-5, seed=2)``."""
        return Config.from_flat(**{**self.flat(), **values})

    @classmethod
    def from_saved(cls, saved: dict[str, Any]) -> "Config":
        """The config of a saved run (a checkpoint's ``"config"``, flat names). A field the saved run predates
        takes the value it had then (:data:`SAVED_DEFAULTS`), so an old run resumes and is evaluated as it ran.

        >>> Config.from_saved({"task": "fetchpush"}).env.obs_norm_decay   # saved before the field existed
        0.9999
        """
        kept = {k: v for k, v in saved.items() if k not in RETIRED_FIELDS}
        return cls.from_flat(**{**SAVED_DEFAULTS, **kept})

    # ------------------------------------------------------------------ the method, checks
    def __post_init__(self) -> None:
        self.validate()  # the method's name among the rest, before its fixed values are read
        self._apply_method()

    def _apply_method(self) -> None:
        """Write the values the method fixes (``METHODS[method]``: b = 0 for DRAIL, GAIL, DiffAIL and the
        explore-only ablation, negatives ``'all'`` where there is no exploratory split), once, when the config is
        made: every config then holds what runs, and ``config.json`` records it.

        >>> cfg = Config.from_flat(method="drail", bias=0.4, negatives="below_tau")
        >>> cfg.edail.bias, cfg.edail.negatives, cfg.exploratory
        (0.0, 'all', False)
        """
        spec = method_spec(self.method)
        forced = {k: getattr(spec, k) for k in METHOD_FIXED_FIELDS if getattr(spec, k) is not None}
        if forced:
            self.edail = dataclasses.replace(self.edail, **forced)

    @property
    def exploratory(self) -> bool:
        """Whether the method uses exploratory positives (Eq. 3-5): fixed by the method, not a setting."""
        return _METHOD_TABLE[self.method].exploratory

    def validate(self) -> None:
        """Raise :class:`~edail_trl.errors.InputError` with a one-line message for out-of-range values."""
        v = self.flat()
        if v["bootstrap_truncation"] not in TRUNCATION_MODES:
            raise InputError("bootstrap_truncation must be true, false or own_value, got "
                             f"{v['bootstrap_truncation']!r}")
        if v["bootstrap_success"] not in SUCCESS_BOOTSTRAP_MODES:
            raise InputError(f"bootstrap_success must be false, true or positive, got {v['bootstrap_success']!r}")
        for name, rule in NUMERIC_RANGES.items():
            check, text = RANGE_RULES[rule]
            if not check(v[name]):
                raise InputError(f"--{name.replace('_', '-')} must be {text}, got {v[name]}")
        if v["frames_per_batch"] % v["num_envs"]:
            raise InputError(f"frames_per_batch ({v['frames_per_batch']}) must be a multiple of "
                             f"num_envs ({v['num_envs']})")
        if v["arm_joint_limits"] == "unlimited" and v["task"] != "fetchpush":
            raise InputError(f"arm_joint_limits 'unlimited' applies to task fetchpush only, got task {v['task']!r}")
        if v["collector"] == "multisync" and (v["num_envs"] % v["collector_workers"]
                                              or v["num_envs"] // v["collector_workers"] < 2):
            raise InputError(f"collector 'multisync' splits num_envs ({v['num_envs']}) over collector_workers "
                             f"({v['collector_workers']}): it must be a multiple with at least 2 envs per worker")
        for name, choices in CHOICES.items():
            if v[name] not in choices:
                raise InputError(f"{name} must be one of {', '.join(choices)}; got {v[name]!r}")

    @property
    def name(self) -> str:
        return self.run.run_name or run_name(self.method, self.task, self.demo_fraction, self.seed)


def run_name(method: str, task: str, fraction: float, seed: int, bias: float | None = None) -> str:
    """``<method>_<task>_<fraction>_s<seed>`` (``_b<bias>`` before the seed when given): the one formula of a
    run's name, for ``Config.name`` and the grid's run directories.

    >>> run_name("edail", "maze2d", 0.01, 2), run_name("edail", "maze2d", 0.1, 0, bias=3.0)
    ('edail_maze2d_0.01_s2', 'edail_maze2d_0.1_b3_s0')
    """
    b = "" if bias is None else f"_b{bias:g}"
    return f"{method}_{task}_{fraction:g}{b}_s{seed}"


_ARG_CONFIG = type(tyro.conf.arg())  # what opt() returns


def _flat_fields() -> tuple[dict[str, tuple[str | None, str]], dict[str, tuple[Any, ...]]]:
    """``{flat name: (group or None, attribute)}`` in declaration order, and the choices of Literal fields."""
    out: dict[str, tuple[str | None, str]] = {}
    choices: dict[str, tuple[Any, ...]] = {}
    for group, kind in [(None, Config), *_GROUPS.items()]:
        hints = get_type_hints(kind, include_extras=True)
        for f in fields(kind):
            if f.name in _GROUPS and kind is Config:
                continue
            flat = next(m.name for m in get_args(hints[f.name])[1:] if isinstance(m, _ARG_CONFIG))
            flat = flat.replace("-", "_")
            out[flat] = (group, f.name)
            base = get_args(hints[f.name])[0]
            if get_origin(base) is Literal:
                choices[flat] = get_args(base)
    return out, choices


FLAT_FIELDS, CHOICES = _flat_fields()

# The valid range of every numeric field, checked where a config is made (Config.validate); a numeric field
# without an entry fails tests/test_robustness.py.
RANGE_RULES: dict[str, tuple[Any, str]] = {
    "positive": (lambda x: math.isfinite(x) and x > 0, "> 0"),
    "nonnegative": (lambda x: math.isfinite(x) and x >= 0, ">= 0"),
    "unit": (lambda x: 0.0 <= x <= 1.0, "in [0, 1]"),
    "fraction": (lambda x: 0.0 < x <= 1.0, "in (0, 1]"),
    "finite": (math.isfinite, "finite"),
}
NUMERIC_RANGES: dict[str, str] = {
    **dict.fromkeys(("total_frames", "num_envs", "frames_per_batch", "collector_workers", "disc_hidden", "disc_depth",
                     "disc_lr", "disc_batch_size", "disc_epochs", "disc_num_samples", "explore_capacity",
                     "ppo_hidden", "ppo_lr", "ppo_epochs", "ppo_minibatches", "clip_epsilon", "max_grad_norm",
                     "bc_steps", "bc_batch_size", "bc_lr", "eval_episodes", "threads", "disc_min_steps",
                     "reward_draws", "score_expert_steps", "score_grid"), "positive"),
    **dict.fromkeys(("seed", "init_noise", "obs_clip", "disc_grad_penalty", "entropy_coeff", "bc_eval_interval",
                     "eval_interval", "checkpoint_interval", "stop_at_frames", "explore_support_margin",
                     "bootstrap_success_until"), "nonnegative"),  # 0 turns an interval or option off
    **dict.fromkeys(("tau_min", "gamma", "gae_lambda"), "unit"),
    **dict.fromkeys(("demo_fraction", "obs_norm_decay"), "fraction"),
    **dict.fromkeys(("bias", "log_std_init"), "finite"),
}
# Fields saved configs may hold that are no longer settings: ``exploratory`` is the method's
# (``Config.exploratory``), and every saved run held its method's value.
RETIRED_FIELDS = ("exploratory",)
# Defaults that changed after runs were saved without the field: the value those runs used.
SAVED_DEFAULTS: dict[str, Any] = {"obs_norm_decay": 0.9999, "obs_clip": 0.0,  # EMA, no clip
                                   "reset_at_checkpoint": True, "explore_sampling": "with_replacement",
                                   "explore_gate": "batch"}

# Presets are override dicts (flat names) applied on top of a recipe's config.
PRESETS: dict[str, dict[str, Any]] = {
    # One iteration of every phase, in well under a minute on 2 CPU cores.
    "smoke": dict(total_frames=1024, frames_per_batch=512, num_envs=2, disc_hidden=64, ppo_hidden=32,
                  ppo_epochs=2, ppo_minibatches=4, eval_interval=512, eval_episodes=2,
                  checkpoint_interval=512, disc_batch_size=32, explore_capacity=256, bc_steps=50,
                  bc_eval_interval=25, score_expert_steps=20, score_grid=10),
    # The reference's training loop (lipengcheng-nudt/EDAIL; docs/concepts.md, "Deviations"), pinned: these
    # are the defaults today, and the preset keeps them one flag away should a default change. Task-specific
    # values (Table I, the time-limit handling) stay the recipe's.
    "reference": dict(num_envs=32, frames_per_batch=4096, reset_at_checkpoint=False, disc_common_noise=False,
                      disc_min_steps=1, disc_num_samples=1, reward_draws=1, negatives="all",
                      explore_sampling="without_replacement", explore_gate="reference", bootstrap_success=False,
                      explore_admissible=False, explore_support_margin=0.0),
    # The best FetchPush configuration found with the earlier loop defaults: 8 envs x 512 steps, resets at
    # checkpoints, shared draws, >= 4 disc steps, GAE bootstrapping at the time limit, exploratory batches
    # with replacement once the buffer holds one batch, a lower PPO lr and successes bootstrapped from
    # max(V, 0) (docs/results.md, "FetchPush 1 %").
    "tuned": dict(num_envs=8, frames_per_batch=4096, reset_at_checkpoint=True, disc_common_noise=True,
                  disc_min_steps=4, bootstrap_truncation=True, explore_sampling="with_replacement",
                  explore_gate="batch", ppo_lr=3e-5, bootstrap_success="positive"),
}


def apply_preset(cfg: Config, preset: str | None) -> Config:
    if preset is None:
        return cfg
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    return cfg.replace(preset=preset, **PRESETS[preset])


def _given_values(argv: list[str], names: tuple[str, ...]) -> dict[str, Any]:
    """The values of the flat fields ``names`` as given on the command line (``--bias 0.4`` or ``--bias=0.4``),
    in the fields' types: what was asked for, before the config writes its method's fixed values over them."""
    parser = argparse.ArgumentParser(add_help=False)
    for name in names:
        parser.add_argument("--" + name.replace("_", "-"), dest=name, default=None)
    known, _ = parser.parse_known_args(argv)
    defaults = Config().flat()
    return {name: type(defaults[name])(getattr(known, name)) for name in names if getattr(known, name) is not None}


def parse_args(base: Config, argv: list[str] | None = None, prog: str | None = None,
               preset: str | None = None) -> Config:
    """Override ``base`` from the command line: ``--preset smoke --seed 3 --total-frames 2e6``.

    ``preset`` is the recipe's own default preset, applied when the command line names none (the FetchPush
    recipe runs ``tuned`` unless given ``--preset reference``); a named preset replaces it, it does not stack.
    Precedence: recipe defaults < preset < explicit flags. With ``--resume`` the checkpoint's own config
    (which already holds its preset) replaces the first two; explicit flags still override. The parser is
    generated from :class:`Config` by ``tyro``; ``--help`` lists the flags by group.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--preset", default=None)
    first.add_argument("--resume", default=None)
    known, _ = first.parse_known_args(argv)
    if known.resume and not any(a in ("-h", "--help") for a in argv):
        # a stop point belongs to the invocation that set it, not to the run
        cfg = Config.from_saved(load_run_checkpoint(known.resume)["config"]).replace(stop_at_frames=0)
    else:
        cfg = apply_preset(base, known.preset or preset)
    cfg = tyro.cli(Config, default=cfg, args=argv, prog=prog or Path(sys.argv[0]).name,
                   description=f"EDAIL recipe for task {base.task!r}", config=(tyro.conf.FlagConversionOff,))
    check_method_overrides(cfg.method, _given_values(argv, METHOD_FIXED_FIELDS))
    return cfg
