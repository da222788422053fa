"""Expert demonstrations: the ``.npz`` format, loading as a TensorDict, checking against an env, subsets.

File format (docs/CONTRACTS.md), read with ``np.load(allow_pickle=False)`` — nothing is ever unpickled:

- ``observation [N, obs_dim]`` float32, ``action [N, act_dim]`` float32, ``next_observation [N, obs_dim]``
  float32, ``done [N]`` bool (the pair ends its episode: success or time limit), ``episode [N]`` int64;
- scalar metadata: ``task`` (str) and optional extras (``expert``, ``seed``, ``expert_success``, ...).

Example:
    >>> from edail_trl.data import load_demos, subset_demos
    >>> demos = load_demos("fetchpush")
    >>> demos.batch_size, demos["observation"].shape[-1]
    (torch.Size([20311]), 16)
    >>> subset_demos(demos, 0.01, seed=1).batch_size
    torch.Size([203])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from edail_trl.errors import InputError
from edail_trl.files import load_npz_file
from edail_trl.minari_io import MINARI_PREFIX, read_minari_dataset

DEMO_DIR = Path(__file__).parent / "assets" / "demos"
SUBSET_RNGS = ("torch", "numpy")  # subset_demos(rng=...): torch.randperm, or the reference's numpy shuffle
ARRAY_KEYS = ("observation", "action", "next_observation", "done", "episode")


def demo_source(path_or_task: str | Path) -> str:
    """How errors name the demonstrations of ``path_or_task``: a ``minari:<dataset_id>`` as given, else the file
    :func:`demo_path` reads."""
    text = str(path_or_task)
    return text if text.startswith(MINARI_PREFIX) else str(demo_path(path_or_task))


def demo_path(path_or_task: str | Path) -> Path:
    """The file for a task name (``<DEMO_DIR>/<task>.npz``) or a path given as is."""
    path = Path(path_or_task)
    if path.suffix == ".npz" or path.is_file():
        return path
    return DEMO_DIR / f"{path_or_task}.npz"


def save_demos(
    path: str | Path,
    *,
    observation: np.ndarray,
    action: np.ndarray,
    next_observation: np.ndarray,
    done: np.ndarray,
    episode: np.ndarray,
    task: str,
    **metadata: Any,
) -> Path:
    """Write a compressed ``.npz`` demo file (float32 / bool / int64 arrays + scalar metadata)."""
    arrays = {
        "observation": np.asarray(observation, dtype=np.float32),
        "action": np.asarray(action, dtype=np.float32),
        "next_observation": np.asarray(next_observation, dtype=np.float32),
        "done": np.asarray(done, dtype=bool).reshape(-1),
        "episode": np.asarray(episode, dtype=np.int64).reshape(-1),
    }
    n = len(arrays["observation"])
    for key, arr in arrays.items():
        if len(arr) != n:
            raise InputError(f"{path}: '{key}' has {len(arr)} rows, 'observation' has {n}")
    for key, val in {"task": task, **metadata}.items():
        scalar = np.asarray(val)
        if scalar.ndim != 0 or scalar.dtype == object:
            raise InputError(f"{path}: metadata '{key}' must be a scalar str/number, got {val!r}")
        arrays[key] = scalar
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def read_demos(path_or_task: str | Path) -> dict[str, np.ndarray]:
    """The raw arrays of a demo file (``allow_pickle=False``); :class:`~edail_trl.errors.InputError` for a
    missing, unreadable or incomplete file."""
    path = demo_path(path_or_task)
    if not path.exists():
        raise InputError(f"no demonstration file {path} (task names map to {DEMO_DIR}/<task>.npz)")
    data = load_npz_file(path, "demonstrations")
    missing = [k for k in ARRAY_KEYS if k not in data]
    if missing:
        raise InputError(f"{path}: missing key(s) {missing}; found {sorted(data)}")
    return data


def load_demos(path_or_task: str | Path, *, env=None) -> TensorDict:
    """Load demonstrations as a TensorDict ``[N]`` (optionally checked against ``env``'s specs).

    Keys: ``observation [N, D]``, ``action [N, A]``, ``("next", "observation") [N, D]``,
    ``("next", "done") [N, 1]`` (bool, TorchRL's trailing-1 layout), ``episode [N]`` (int64).

    Args:
        path_or_task: a ``.npz`` path, a task name (``"fetchpush"``, ``"maze2d"``, ``"fetchpush-v4"``), or
            ``"minari:<dataset_id>"``: a local Minari dataset (:mod:`edail_trl.minari_io`).
        env: a TorchRL env of the task; if given, :func:`validate_demos` runs with the file name in errors.
    """
    source = demo_source(path_or_task)
    if source.startswith(MINARI_PREFIX):
        data = read_minari_dataset(source[len(MINARI_PREFIX):])
    else:
        data = read_demos(path_or_task)
    for key in ARRAY_KEYS:  # numbers only: strings, objects or complex values cannot become tensors
        kind = np.asarray(data[key]).dtype
        if not (np.issubdtype(kind, np.integer) or np.issubdtype(kind, np.floating) or kind == np.bool_):
            raise InputError(f"{source}: key {key!r} has dtype {kind}; demonstrations must be float, integer or "
                             "bool arrays")
    n = len(data["observation"])
    td = TensorDict(
        {
            "observation": torch.as_tensor(data["observation"], dtype=torch.float32),
            "action": torch.as_tensor(data["action"], dtype=torch.float32),
            "episode": torch.as_tensor(data["episode"], dtype=torch.int64),
            "next": {
                "observation": torch.as_tensor(data["next_observation"], dtype=torch.float32),
                "done": torch.as_tensor(data["done"], dtype=torch.bool).reshape(n, 1),
            },
        },
        batch_size=[n],
    )
    if env is not None:
        validate_demos(td, env, source=source)
    return td


def validate_demos(td: TensorDict, env, *, source: str = "<demos>") -> TensorDict:
    """Check demonstrations against a TorchRL env; one-line ``ValueError`` naming file, key and shapes.

    Checks: non-empty; keys ``observation``, ``action``, ``("next", "observation")`` present; trailing dims
    equal the env's ``observation_spec["observation"]`` / ``action_spec``; all values finite.
    """
    if td.batch_size.numel() == 0:
        raise InputError(f"{source}: demonstrations are empty (batch {list(td.batch_size)})")
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    for key, dim, what in (
        ("observation", obs_dim, "observation_spec['observation']"),
        (("next", "observation"), obs_dim, "observation_spec['observation']"),
        ("action", act_dim, "action_spec"),
    ):
        val = td.get(key, None)
        if val is None:
            raise InputError(f"{source}: missing key {key!r}; found {sorted(map(str, td.keys(True, True)))}")
        if val.shape[-1] != dim:
            raise InputError(
                f"{source}: key {key!r} has shape {list(val.shape)} but the env's {what} expects [..., {dim}]"
            )
        if not torch.isfinite(val).all():
            bad = int((~torch.isfinite(val)).any(-1).sum())
            raise InputError(f"{source}: key {key!r} has {bad} row(s) with non-finite values")
    return td


def subset_demos(td: TensorDict, fraction: float, seed: int, *, rng: str = "torch") -> TensorDict:
    """``int(N · fraction)`` pairs drawn uniformly without replacement, by ``seed``.

    The count follows the reference's ``compute_split`` (``int(len · frac)``); the paper's Table II sizes:
    fetchpush 20311 → 203 / 2031, maze2d 18525 → 185 / 1852, hopper/walker 40000 → 400 / 4000.
    Rows keep their file order (indices sorted), so episode ids stay readable.

    Args:
        rng: ``"torch"``: the first ``count`` of ``torch.randperm(N)`` with a Generator seeded by ``seed``;
            ``"numpy"``: the reference's draw (``rl-toolkit/rlf/il/transition_dataset.py`` L91-98), the first
            ``count`` of ``np.arange(N)`` shuffled in place by ``np.random.default_rng(seed).shuffle``, so a
            seed selects the same pairs as in the reference (which keeps them in shuffled order).

    >>> from tensordict import TensorDict
    >>> td = TensorDict(observation=torch.arange(10.0).unsqueeze(-1), batch_size=[10])
    >>> idx = np.arange(10)
    >>> np.random.default_rng(3).shuffle(idx)
    >>> subset_demos(td, 0.5, seed=3, rng="numpy")["observation"].flatten().tolist() == sorted(idx[:5].tolist())
    True
    """
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"fraction must be in (0, 1], got {fraction}")
    if rng not in SUBSET_RNGS:
        raise InputError(f"rng must be one of {', '.join(SUBSET_RNGS)}; got {rng!r}")
    n = td.shape[0]
    count = int(n * fraction)
    if count == 0:
        raise InputError(f"fraction {fraction} of {n} pairs selects no pair")
    if rng == "torch":
        gen = torch.Generator().manual_seed(int(seed))
        idx = torch.randperm(n, generator=gen)[:count]
    else:
        order = np.arange(0, n)
        np.random.default_rng(int(seed)).shuffle(order)
        idx = torch.from_numpy(order[:count])
    return td[idx.sort().values]


__all__ = ["DEMO_DIR", "SUBSET_RNGS", "demo_path", "load_demos", "read_demos", "save_demos", "subset_demos",
           "validate_demos"]
