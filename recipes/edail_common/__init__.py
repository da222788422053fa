"""Support code of the recipes: the config, the shared training loop, evaluation, logging and checkpoints.

This is recipe code, not library code: ``edail_trl`` never imports it.
"""
from .config import (BCConfig, Config, DiscConfig, EDAILConfig, EnvConfig, PPOConfig, PRESETS, ResearchConfig,
                     RunConfig, parse_args)
from .entry import main
from .loop import train

__all__ = ["BCConfig", "Config", "DiscConfig", "EDAILConfig", "EnvConfig", "PPOConfig", "PRESETS", "ResearchConfig",
           "RunConfig", "main", "parse_args", "train"]
