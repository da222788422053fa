"""EDAIL as TorchRL components."""

# core: discriminators, rewards, transforms, objectives; normalisation; policy files
from edail_trl.discriminators import (  # noqa: E402
    DiffAILDiscriminator,
    DiffusionDiscriminator,
    MLPLogitDiscriminator,
)
from edail_trl.normalization import (  # noqa: E402
    FrozenObservationNorm,
    StableVecNorm,
    denormalize_observation,
    normalize_observation,
)
from edail_trl.objectives import DiscriminatorLoss, exploratory_threshold  # noqa: E402
from edail_trl.policy_io import load_policy, save_policy  # noqa: E402
from edail_trl.rewards import airl_reward, asymmetric_reward, gail_reward, log_d_reward  # noqa: E402
from edail_trl.transforms import AsymmetricReward, ExploratorySplit  # noqa: E402

__all__ = [
    "AsymmetricReward", "DiffAILDiscriminator", "DiffusionDiscriminator", "DiscriminatorLoss", "ExploratorySplit",
    "FrozenObservationNorm", "MLPLogitDiscriminator", "StableVecNorm", "airl_reward", "asymmetric_reward",
    "denormalize_observation", "exploratory_threshold", "gail_reward", "load_policy", "log_d_reward",
    "normalize_observation", "save_policy",
]
