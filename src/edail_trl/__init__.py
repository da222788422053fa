"""EDAIL as TorchRL components."""

# core: discriminators, exploration (Eq. 3-4), objectives, rewards, transforms; normalisation; policy files
from edail_trl.discriminators import (  # noqa: E402
    DiffAILDiscriminator,
    DiffusionDiscriminator,
    DrawAveragedLogit,
    MLPLogitDiscriminator,
    ensure_logit,
)
from edail_trl.exploration import ExploratorySplit, exploratory_mask, exploratory_threshold  # noqa: E402
from edail_trl.normalization import (  # noqa: E402
    FrozenObservationNorm,
    StableVecNorm,
    denormalize_observation,
    normalize_observation,
)
from edail_trl.objectives import DiscriminatorLoss  # noqa: E402
from edail_trl.policy_io import load_policy, save_policy  # noqa: E402
from edail_trl.rewards import (  # noqa: E402
    DiscountedReturnNormalizer,
    airl_reward,
    asymmetric_reward,
    gail_reward,
    log_d_reward,
)
from edail_trl.trainer import DiscriminatorTrainer  # noqa: E402
from edail_trl.transforms import AsymmetricReward  # noqa: E402

__all__ = [
    "AsymmetricReward", "DiffAILDiscriminator", "DiffusionDiscriminator", "DiscountedReturnNormalizer",
    "DiscriminatorLoss", "DiscriminatorTrainer", "DrawAveragedLogit",
    "ExploratorySplit", "FrozenObservationNorm", "MLPLogitDiscriminator", "StableVecNorm", "airl_reward",
    "asymmetric_reward", "denormalize_observation", "ensure_logit", "exploratory_mask", "exploratory_threshold",
    "gail_reward", "load_policy", "log_d_reward", "normalize_observation", "save_policy",
]
