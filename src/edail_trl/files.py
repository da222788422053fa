"""Reading the project's files safely, with one-line errors: torch files with ``weights_only=True`` and ``.npz``
files with ``allow_pickle=False``, so that no file can execute code; a missing, corrupt or unsafe file raises
:class:`~edail_trl.errors.InputError` naming it and what is wrong.

    >>> import tempfile, torch
    >>> path = tempfile.mktemp(suffix=".pt")
    >>> torch.save({"w": torch.ones(2)}, path)
    >>> load_torch_file(path, "checkpoint")["w"].tolist()
    [1.0, 1.0]
    >>> try:
    ...     load_torch_file(path + ".missing", "policy file")
    ... except InputError as err:
    ...     print(str(err).split(" ")[:2], str(err).endswith("does not exist"))
    ['policy', 'file'] True
"""
from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edail_trl.errors import InputError

__all__ = ["load_npz_file", "load_torch_file"]


def load_torch_file(path: str | Path, what: str) -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)``; ``what`` names the kind of file in errors
    (``"checkpoint"``, ``"policy file"``, ``"expert file"``)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # say what is wrong, not torch's advice to load the file unsafely
        unsafe = isinstance(err, pickle.UnpicklingError) and "GLOBAL" in str(err)  # a class or function to import
        kind = ("holds objects other than tensors and plain data, which could run code; refused" if unsafe
                else f"is corrupt or not a {what}")
        raise InputError(f"cannot load {what} {path}: the file {kind} ({type(err).__name__})") from None


def load_npz_file(path: str | Path, what: str) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (``allow_pickle=False``: pickled objects are refused, never executed)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except Exception as err:  # corrupt, truncated, not an npz, or pickled objects
        kind = ("it holds pickled objects, which are refused" if "Object arrays" in str(err)
                else "not a readable .npz file of arrays")
        raise InputError(f"{path}: cannot read {what}: {kind} ({type(err).__name__})") from None
