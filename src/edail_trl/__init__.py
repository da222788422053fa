"""EDAIL as TorchRL components."""

# core (issue 2): discriminators, rewards, transforms, objectives
from edail_trl.discriminators import (  # noqa: E402
    DiffAILDiscriminator,
    DiffusionDiscriminator,
    MLPLogitDiscriminator,
)
from edail_trl.normalization import StableVecNorm, denormalize_observation, normalize_observation  # noqa: E402
from edail_trl.objectives import DiscriminatorLoss, exploratory_threshold  # noqa: E402
from edail_trl.rewards import airl_reward, asymmetric_reward, gail_reward, log_d_reward  # noqa: E402
from edail_trl.transforms import AsymmetricReward, ExploratorySplit  # noqa: E402

__all__ = [
    "AsymmetricReward", "DiffAILDiscriminator", "DiffusionDiscriminator", "DiscriminatorLoss", "ExploratorySplit",
    "MLPLogitDiscriminator", "StableVecNorm", "airl_reward", "asymmetric_reward", "denormalize_observation",
    "exploratory_threshold", "gail_reward", "log_d_reward", "normalize_observation",
]
