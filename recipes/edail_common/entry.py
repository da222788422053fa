"""The recipes' command-line entry point: parse the flags, train, and report bad input as argparse does."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from edail_trl.errors import InputError, run_command

from .config import Config, parse_args
from .loop import train

RECIPES = Path(__file__).resolve().parents[1]  # the folder of the recipe scripts, beside this package


def recipe_defaults(task: str) -> tuple[Config, str | None]:
    """``recipes/edail_<task>.py``'s ``CONFIG`` (the task's Table I values) and the ``PRESET`` its command runs
    (``None`` where it runs ``CONFIG`` as it is): what ``python recipes/edail_<task>.py`` trains without flags.

    >>> recipe_defaults("fetchpush")[1], recipe_defaults("maze2d")[1]
    ('tuned', None)
    """
    name = f"edail_{task}"
    recipe = sys.modules.get(name)
    if recipe is None:  # loaded from its file: this package may be imported from outside recipes/ (benchmarks)
        path = RECIPES / f"{name}.py"
        if not path.is_file():
            raise InputError(f"no recipe {path}: the recipes' configs are read from a checkout of the project")
        spec = importlib.util.spec_from_file_location(name, path)
        recipe = importlib.util.module_from_spec(spec)
        sys.modules[name] = recipe
        spec.loader.exec_module(recipe)
    return recipe.CONFIG, getattr(recipe, "PRESET", None)


def main(base: Config, argv: list[str] | None = None, preset: str | None = None) -> dict[str, float]:
    """``train(parse_args(base, argv, preset=preset))``, ``preset`` being the recipe's default preset; an
    :class:`~edail_trl.errors.InputError` (a bad value, name or file) ends the program with
    ``<prog>: error: <message>`` on stderr and exit status 2, without a traceback. Any other exception is a bug
    and keeps its traceback."""
    return run_command(lambda: train(parse_args(base, argv, preset=preset)))
