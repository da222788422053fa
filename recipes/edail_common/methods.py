"""The methods of the paper's comparison, each a composition of library components (docs/methods.md).

``METHODS[name]`` is a :class:`MethodSpec`: which discriminator, whether exploratory positives are used,
which reward map, the bias, the negatives and the trainer. The loop reads the spec; it never branches on the
method's name. A :class:`~edail_common.config.Config` writes the spec's fixed values into itself when it is
made (so ``config.json`` records what actually ran), and :func:`build_discriminator` builds the discriminator.

    >>> from edail_common.config import Config
    >>> cfg = Config.from_flat(method="drail", disc_hidden=64)
    >>> type(build_discriminator(METHODS[cfg.method], cfg, 6, 2)).__name__
    'DiffusionDiscriminator'
    >>> type(build_discriminator(METHODS["gail"], cfg, 6, 2)).__name__
    'MLPLogitDiscriminator'
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from tensordict.nn import TensorDictModule
from torch import nn

from edail_trl.discriminators import DiffAILDiscriminator, DiffusionDiscriminator, MLPLogitDiscriminator
from edail_trl.errors import InputError
from edail_trl.score_matching import ScoreMatchingScorer

__all__ = ["MethodSpec", "METHODS", "build_discriminator", "check_method_overrides", "method_spec",
           "GAIL_HIDDEN", "GAIL_DEPTH", "AIRL_POSITIVE_SHIFT", "DIFFAIL_HIDDEN", "DIFFAIL_DEPTH", "DIFFAIL_TIMESTEPS"]

# GAIL: the DRAIL code's GAIL discriminator (rlf GailDiscrim: --discrim-num-unit 64, --discrim-depth 4 = an
# injection layer + 4 tanh layers, i.e. 5 hidden tanh layers of 64), which the EDAIL fork ships unchanged.
GAIL_HIDDEN, GAIL_DEPTH = 64, 5
# DiffAIL: its own denoiser (ML-Group-SDU/DiffAIL model.py: 3 Mish layers, 256 wide for Hopper), T = 10 linear.
DIFFAIL_HIDDEN, DIFFAIL_DEPTH, DIFFAIL_TIMESTEPS = 256, 3, 10
# SMILING: its authors' settings (ziqian2000/SMILING config/alg/smiling.yaml, config/train.yaml; docs/methods.md)
SMILING_HIDDEN, SMILING_DEPTH, SMILING_TIMESTEPS = 256, 1, 5000  # the grid and expert steps: --score-*
SMILING_LR, SMILING_BATCH, SMILING_CAPACITY = 5e-3, 1024, 200_000
SMILING_STEPS_PER_FRAME = 98 / 1001  # learner-model gradient steps per environment step (1 epoch of 100k / 1,001)
# DRAIL's reward on locomotion: its code's ``--reward-type airl-positive``, log-odds + 20 (NVlabs/DRAIL
# configs/walker/*/drail.yaml; the EDAIL code's Hopper GAIL baselines use it too, configs/hopper/traj/gail.yaml)
AIRL_POSITIVE_SHIFT = 20.0


@dataclass(frozen=True)
class MethodSpec:
    """Which components a method composes.

    Attributes:
        discriminator: ``"diffusion"`` (DRAIL/EDAIL conditional denoiser, Eq. 6), ``"diffail"`` (unconditional
            denoiser, ``D = exp(-L)``), ``"mlp"`` (GAIL), ``"smiling"`` (two score models, no classifier; its
            score is SMILING's reward) or None (no discriminator: BC).
        exploratory: exploratory positives ``D >= tau`` (Eq. 3-5).
        reward_map: ``"asymmetric"`` (``logit + b``, Eq. 8), ``"gail"`` (``-log(1 - D)``) or ``"standardized"``
            (SMILING: its score z-scored over the batch), the ``AsymmetricReward(reward_map=...)`` option; None
            for BC.
        bias: forced ``b``; None keeps the config's (``--bias``, e.g. for sweeps).
        negatives: forced ``DiscriminatorLoss(negatives=...)``; None keeps the config's. Without the
            exploratory split there is no ``pi_n``, so every agent pair is a negative (``"all"``), as in the
            DRAIL / GAIL / DiffAIL code.
        trainer: ``"adversarial"`` (discriminator + PPO on the env) or ``"bc"`` (supervised on the
            demonstrations; the env only evaluates).
        paper: one line relating the method to the paper.
        raw_observations: the discriminator reads raw observations (the loop inverts its normaliser) instead of
            normalised ones: SMILING's frozen expert model needs inputs that do not drift with the statistics.
    """

    discriminator: Literal["diffusion", "diffail", "mlp", "smiling"] | None
    exploratory: bool
    reward_map: Literal["asymmetric", "gail", "standardized"] | None
    bias: float | None
    negatives: Literal["below_tau", "all"] | None
    trainer: Literal["adversarial", "bc"]
    paper: str
    raw_observations: bool = False


METHODS: dict[str, MethodSpec] = {
    "edail": MethodSpec("diffusion", True, "asymmetric", None, None, "adversarial",
                        "EDAIL (ours in the paper): exploratory positives + asymmetric reward, Eq. 3-8."),
    "drail": MethodSpec("diffusion", False, "asymmetric", 0.0, "all", "adversarial",
                        "DRAIL baseline [23]: diffusion classifier (Eq. 6), log-odds reward (Eq. 2), b = 0."),
    "drail-positive": MethodSpec("diffusion", False, "asymmetric", AIRL_POSITIVE_SHIFT, "all", "adversarial",
                                 "DRAIL baseline [23] with its code's locomotion reward airl-positive: "
                                 "log-odds + 20."),
    "diffail": MethodSpec("diffail", False, "gail", 0.0, "all", "adversarial",
                          "DiffAIL baseline [9]: unconditional diffusion D = exp(-L), T = 10, r = -log(1 - D)."),
    "gail": MethodSpec("mlp", False, "gail", 0.0, "all", "adversarial",
                       "GAIL baseline [6]: MLP discriminator, r = -log(1 - D) (Sec. III-A)."),
    "bc": MethodSpec(None, False, None, None, None, "bc",
                     "BC baseline [4]: supervised on the demonstrations; a horizontal line in Fig. 3/4."),
    "smiling": MethodSpec("smiling", False, "standardized", 0.0, "all", "adversarial",
                          "SMILING baseline: learner minus expert score-model denoising error, z-scored x 0.1.",
                          raw_observations=True),
    "edail-explore-only": MethodSpec("diffusion", True, "asymmetric", 0.0, None, "adversarial",
                                     "Ablation 'Exploratory Policy' (Fig. 7): exploratory positives, b = 0."),
    "edail-asym-only": MethodSpec("diffusion", False, "asymmetric", None, "all", "adversarial",
                                  "Ablation 'Asymmetric Reward' (Fig. 7): reward logit + b, no exploration."),
}


METHOD_FIXED_FIELDS = ("bias", "negatives")  # the config fields a MethodSpec can fix (None: the config's)


def method_spec(name: str) -> MethodSpec:
    """``METHODS[name]``, with the valid names in the error."""
    try:
        return METHODS[name]
    except KeyError:
        raise InputError(f"unknown method {name!r}; valid methods: {', '.join(METHODS)}") from None


def check_method_overrides(method: str, overrides: dict[str, Any]) -> None:
    """Refuse explicit settings that ``method`` would silently replace (``--method drail --bias 0.4``).

    >>> check_method_overrides("drail", {"bias": 0.0})
    >>> check_method_overrides("drail", {"bias": 0.4})
    Traceback (most recent call last):
    ...
    edail_trl.errors.InputError: --method drail fixes bias = 0.0; drop --bias or use a method that reads it
    """
    spec = method_spec(method)
    forced = {name: getattr(spec, name) for name in METHOD_FIXED_FIELDS}
    for name, value in forced.items():
        if value is not None and name in overrides and overrides[name] != value:
            flag = "--" + name.replace("_", "-")
            raise InputError(f"--method {method} fixes {name} = {value}; drop {flag} or use a method that reads it")


def build_discriminator(spec: MethodSpec, cfg: Any, obs_dim: int, act_dim: int) -> nn.Module | None:
    """The discriminator of ``spec`` (None for BC) from the config ``cfg``.

    * ``"diffusion"``: ``DiffusionDiscriminator(hidden=cfg.disc.hidden, depth=cfg.disc.depth,
      num_samples=cfg.disc.num_samples, antithetic=cfg.research.disc_antithetic,
      common_noise=cfg.research.disc_common_noise)``
      (Table I widths);
    * ``"diffail"``: ``DiffAILDiscriminator`` with DiffAIL's own width and depth and ``T = 10``
      (:data:`DIFFAIL_HIDDEN`, :data:`DIFFAIL_DEPTH`), ``num_samples`` and ``antithetic`` from the config;
    * ``"smiling"``: a ``TensorDictModule`` around ``ScoreMatchingScorer`` on the observation, of its authors'
      sizes (:data:`SMILING_HIDDEN`, ...) and ``cfg.disc.score_grid`` timesteps;
    * ``"mlp"``: ``MLPLogitDiscriminator`` (tanh) of the DRAIL code's GAIL size (:data:`GAIL_HIDDEN`,
      :data:`GAIL_DEPTH`).
    """
    kind = spec.discriminator
    if kind is None:
        return None
    if kind == "diffusion":
        return DiffusionDiscriminator(obs_dim, act_dim, hidden=cfg.disc.hidden, depth=cfg.disc.depth,
                                      num_samples=cfg.disc.num_samples, antithetic=cfg.research.disc_antithetic,
                                      common_noise=cfg.research.disc_common_noise)
    if kind == "diffail":
        return DiffAILDiscriminator(obs_dim, act_dim, hidden=DIFFAIL_HIDDEN, depth=DIFFAIL_DEPTH,
                                    num_timesteps=DIFFAIL_TIMESTEPS, num_samples=cfg.disc.num_samples,
                                    antithetic=cfg.research.disc_antithetic)
    if kind == "mlp":
        return MLPLogitDiscriminator(obs_dim, act_dim, hidden=GAIL_HIDDEN, depth=GAIL_DEPTH)
    if kind == "smiling":  # on states, as the authors' default (use_action=false)
        return TensorDictModule(ScoreMatchingScorer(obs_dim, hidden=SMILING_HIDDEN, depth=SMILING_DEPTH,
                                                    num_timesteps=SMILING_TIMESTEPS, grid=cfg.disc.score_grid,
                                                    capacity=SMILING_CAPACITY),
                                in_keys=["observation"], out_keys=["disc_logit"])
    raise ValueError(f"unknown discriminator kind {kind!r}")
