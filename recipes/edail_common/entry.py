"""The recipes' command-line entry point: parse the flags, train, and report bad input as argparse does."""
from __future__ import annotations

import sys
from pathlib import Path

from edail_trl.errors import InputError

from .config import Config, parse_args
from .loop import train


def main(base: Config, argv: list[str] | None = None, preset: str | None = None) -> dict[str, float]:
    """``train(parse_args(base, argv, preset=preset))``, ``preset`` being the recipe's default preset; an
    :class:`~edail_trl.errors.InputError` (a bad value, name or file) ends the program with
    ``<prog>: error: <message>`` on stderr and exit status 2, without a traceback. Any other exception is a bug
    and keeps its traceback."""
    try:
        return train(parse_args(base, argv, preset=preset))
    except InputError as err:
        print(f"{Path(sys.argv[0]).name}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
