"""The library's one exception type for inputs it cannot use: :class:`InputError`.

Raised for a config value out of range, an unknown name (task, method, preset), a file that is missing,
corrupt or of the wrong kind (demonstrations, checkpoints). Its message says what to change, so a command-line
entry point prints it as ``<prog>: error: <message>`` (exit status 2, as argparse does) instead of a
traceback; anything else is a bug and keeps its traceback. It is a ``ValueError``, so code that catches
those keeps working.

    >>> try:
    ...     raise InputError("demo_fraction must be in (0, 1], got 0.0")
    ... except ValueError as err:
    ...     print(err)
    demo_fraction must be in (0, 1], got 0.0
"""
from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

__all__ = ["InputError", "run_command"]

T = TypeVar("T")


class InputError(ValueError):
    """An input the library cannot use; the message names it and what would be valid."""


def run_command(main: Callable[[], T], prog: str | None = None) -> T:
    """``main()`` for a command-line entry point: an :class:`InputError` ends the program with
    ``<prog>: error: <message>`` on stderr and exit status 2 (argparse's convention), without a traceback;
    any other exception is a bug and keeps its traceback. ``prog`` defaults to the script's file name.

        >>> def main():
        ...     raise InputError("no run directory runs/x")
        >>> import contextlib, io
        >>> with contextlib.redirect_stderr(io.StringIO()) as err:
        ...     try:
        ...         run_command(main, prog="window_means.py")
        ...     except SystemExit as stop:
        ...         print(stop.code, err.getvalue().strip())
        2 window_means.py: error: no run directory runs/x
    """
    try:
        return main()
    except InputError as err:
        print(f"{prog or Path(sys.argv[0]).name}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
