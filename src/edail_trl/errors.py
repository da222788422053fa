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

__all__ = ["InputError"]


class InputError(ValueError):
    """An input the library cannot use; the message names it and what would be valid."""
