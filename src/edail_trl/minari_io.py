"""Demonstrations as Minari datasets, the Farama standard beside gymnasium-robotics.

A Minari dataset stores whole episodes (``N + 1`` observations, ``N`` actions, rewards, terminations and
truncations) under a local root: ``MINARI_DATASETS_PATH``, by default ``~/.minari/datasets``. Nothing here
downloads. Minari is an optional extra: ``pip install 'edail_trl[minari]'``.

- :func:`read_minari_dataset` reads a local dataset into the arrays of our ``.npz`` format
  (:func:`edail_trl.data.read_demos`), so ``load_demos("minari:<dataset_id>")`` and the recipes'
  ``--demos minari:<dataset_id>`` train from it with the same checks as from a file.
- :func:`write_minari_dataset` writes those arrays as a dataset (``python -m edail_trl.make_demos
  --export-minari TASK``). An episode's end is a termination when it came before the task's time limit
  (a success, a fall) and a truncation at the limit, or where the recording was cut (a last pair with
  ``done = False``, which comes back with ``done = True``). Our files hold no rewards: they are written as 0.

TorchRL's ``MinariExperienceReplay(load_from_local_minari=True)`` would be the natural reader, but in torchrl
0.14 it returns zeros for every entry (its ``memmap_like`` copies the layout of the data, not the data;
``tests/test_minari.py`` checks that this is still so), so the episodes are read with Minari itself.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from edail_trl.errors import InputError

MINARI_PREFIX = "minari:"  # a demos argument naming a local Minari dataset: "minari:<dataset_id>"


def minari_module() -> Any:
    """The ``minari`` package, or a one-line :class:`InputError` saying how to install it."""
    try:
        import minari
    except ImportError:
        raise InputError("Minari datasets need the minari extra: pip install 'edail_trl[minari]'") from None
    return minari


@contextmanager
def datasets_root(root: str | os.PathLike | None) -> Iterator[Path]:
    """Minari's local root set to ``root`` for the block (``None``: as it is), restored after."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets"))
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def episode_bounds(episode: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, end), ...]`` of the runs of equal ids in ``episode`` (``end`` exclusive), in file order.

    >>> episode_bounds(np.array([0, 0, 1, 1, 1, 2]))
    [(0, 2), (2, 5), (5, 6)]
    """
    cuts = np.flatnonzero(episode[1:] != episode[:-1]) + 1
    starts, ends = np.r_[0, cuts], np.r_[cuts, len(episode)]
    return [(int(s), int(e)) for s, e in zip(starts, ends)]


def episode_ends(done_last: bool, length: int, time_limit: int | None) -> tuple[bool, bool]:
    """``(terminated, truncated)`` of an episode's last step: a ``done`` before the time limit is a
    termination; a ``done`` at the limit, and a recording cut without ``done``, are truncations.

    >>> episode_ends(True, 37, 60), episode_ends(True, 1000, 1000), episode_ends(False, 12, 60)
    ((True, False), (False, True), (False, True))
    """
    terminated = bool(done_last) and (time_limit is None or length < time_limit)
    return terminated, not terminated


def write_minari_dataset(dataset_id: str, arrays: dict[str, np.ndarray], *, observation_space: Any,
                         action_space: Any, time_limit: int | None, description: str,
                         algorithm_name: str, root: str | os.PathLike | None = None) -> Path:
    """Write demonstration ``arrays`` (the keys of :func:`edail_trl.data.read_demos`) as the local Minari dataset
    ``dataset_id`` (``namespace/name-vN``), one Minari episode per run of equal ``episode`` ids. Returns the
    dataset's folder."""
    minari = minari_module()
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for k, (start, end) in enumerate(episode_bounds(arrays["episode"])):
        n = end - start
        terminations, truncations = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        terminations[-1], truncations[-1] = episode_ends(arrays["done"][end - 1], n, time_limit)
        observations = np.concatenate([arrays["observation"][start:end], arrays["next_observation"][end - 1:end]])
        buffers.append(EpisodeBuffer(id=k, observations=observations, actions=arrays["action"][start:end],
                                     rewards=np.zeros(n), terminations=terminations, truncations=truncations))
    with datasets_root(root) as where:
        if (where / dataset_id).exists():
            raise InputError(f"a Minari dataset {dataset_id} exists already under {where}; delete it first")
        minari.create_dataset_from_buffers(dataset_id, buffers, observation_space=observation_space,
                                           action_space=action_space, algorithm_name=algorithm_name,
                                           description=description, author="edail_trl")
        return where / dataset_id


def read_minari_dataset(dataset_id: str, root: str | os.PathLike | None = None) -> dict[str, np.ndarray]:
    """The local Minari dataset ``dataset_id`` as the arrays of our demo format: ``observation``, ``action``,
    ``next_observation``, ``done`` (terminated or truncated) and ``episode`` (the dataset's episode ids), plus
    ``task`` (the dataset id). Only flat ``Box`` observation and action spaces are read; anything else, a
    missing or empty dataset, is a one-line :class:`InputError`."""
    minari = minari_module()
    source = f"{MINARI_PREFIX}{dataset_id}"
    with datasets_root(root) as where:
        try:
            dataset = minari.load_dataset(dataset_id)
        except Exception as err:  # a missing id, a damaged file: one line naming the dataset and the root
            raise InputError(f"{source}: cannot load a local Minari dataset under {where} "
                             f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None
    for name, space in (("observation", dataset.observation_space), ("action", dataset.action_space)):
        if type(space).__name__ != "Box" or len(space.shape) != 1:
            raise InputError(f"{source}: its {name} space is {space}; only flat Box spaces can be read "
                             "(flatten the observations when recording)")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("observation", "action", "next_observation", "done",
                                                          "episode")}
    for ep in dataset.iterate_episodes():
        obs = np.asarray(ep.observations)
        parts["observation"].append(obs[:-1])
        parts["next_observation"].append(obs[1:])
        parts["action"].append(np.asarray(ep.actions))
        parts["done"].append(np.asarray(ep.terminations, dtype=bool) | np.asarray(ep.truncations, dtype=bool))
        parts["episode"].append(np.full(len(ep.actions), ep.id, dtype=np.int64))
    if not parts["action"] or sum(len(a) for a in parts["action"]) == 0:
        raise InputError(f"{source}: the dataset has no steps")
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    arrays["task"] = np.asarray(dataset_id)
    return arrays
