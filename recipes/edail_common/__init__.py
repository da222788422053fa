"""Support code of the recipes: the config, the shared training loop, evaluation, logging and checkpoints.

This is recipe code, not library code: ``edail_trl`` never imports it.
"""
from .config import Config, PRESETS, parse_args
from .entry import main
from .loop import train

__all__ = ["Config", "PRESETS", "main", "parse_args", "train"]
