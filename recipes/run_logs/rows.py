"""Reading run logs: a run directory's ``metrics.jsonl`` (gzipped as committed under ``docs/results/``, or a
reference run's ``ref_log.jsonl``), its curves, names and per-window means. Shared by the log tools of
``recipes/`` and by the grid; light to import (numpy only)."""
from __future__ import annotations

import gzip
import json
import math
import re
from pathlib import Path

import numpy as np

from edail_trl.errors import InputError

from .reference import from_reference_rows, is_reference_row, with_success_last_episodes

RETURN_TASKS = ("hopper", "walker")  # judged by return; every other task by success rate (Sec. IV-C)


def task_metric(task: str) -> str:
    """The evaluation metric a task is judged by: ``eval/return`` for Hopper and Walker, else success.

    >>> task_metric("walker"), task_metric("fetchpush")
    ('eval/return', 'eval/success_rate')
    """
    return "eval/return" if task in RETURN_TASKS else "eval/success_rate"


def metrics_file(path: Path) -> Path:
    """``path`` itself if it is a file, else the run directory's ``metrics.jsonl`` (or its ``.gz`` copy, as
    committed under ``docs/results/``), or a reference run's ``ref_log.jsonl`` (``benchmarks/reference_code/``)."""
    if path.is_file():
        return path
    for name in ("metrics.jsonl", "metrics.jsonl.gz", "ref_log.jsonl", "ref_log.jsonl.gz"):
        if (path / name).is_file():
            return path / name
    if not path.exists():
        raise InputError(f"no run directory or metrics file {path}")
    raise InputError(f"{path} holds neither metrics.jsonl(.gz) nor a reference run's ref_log.jsonl(.gz)")


def read_rows(path: Path) -> list[dict]:
    """The logged rows of a run directory or metrics file (gzipped or not).

    A last line without its newline is a row a live run is still writing: it is skipped if it does not parse.
    A reference run's log comes back in this project's metric names, and every log gains the reference's
    success metric ``train/success_last100`` (:mod:`run_logs.reference`).
    """
    file = metrics_file(path)
    opener = gzip.open if file.suffix == ".gz" else open
    try:
        with opener(file, "rt") as f:
            lines = f.read().split("\n")
    except (OSError, EOFError, UnicodeDecodeError) as error:  # a damaged .gz, bytes that are not text
        raise InputError(f"{file}: cannot read a metrics log ({type(error).__name__})") from None
    rows = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as error:
            if number == len(lines):  # no newline after it: still being written
                continue
            raise InputError(f"{file}:{number} is not a JSON row of a metrics log ({error.msg})") from None
    if not rows and any(line.strip() for line in lines):
        raise InputError(f"{file}: no JSON row of a metrics log in it")
    if rows and is_reference_row(rows[0]):
        rows = from_reference_rows(rows)
    return with_success_last_episodes(rows)


def read_curve(run_dir: Path, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(frames, values) of ``metric`` in a run's metrics file; rows without it are skipped."""
    rows = [r for r in read_rows(run_dir) if metric in r]
    if not rows:
        raise InputError(f"{metrics_file(run_dir)} has no {metric!r} entries")
    return np.array([r["frames"] for r in rows], float), np.array([r[metric] for r in rows], float)


def evaluation_file(checkpoint: Path, episodes: int, deterministic: bool = False) -> Path:
    """Where ``recipes/evaluate.py --save`` keeps a checkpoint's evaluation on ``episodes`` episodes, beside the
    checkpoint; ``recipes/aggregate.py --final-episodes`` reads the final checkpoint's from there.

    >>> evaluation_file(Path("runs/r/final.pt"), 200).as_posix()
    'runs/r/final_eval_200.json'
    >>> evaluation_file(Path("runs/r/checkpoint.pt"), 50, deterministic=True).name
    'checkpoint_eval_50_deterministic.json'
    """
    return checkpoint.with_name(f"{checkpoint.stem}_eval_{episodes}{'_deterministic' * deterministic}.json")


def run_name(path: Path) -> str:
    """The run's name: its directory's, also when ``path`` is the metrics file inside it."""
    return path.parent.name if path.is_file() else path.name


def group_name(run_dir: Path) -> str:
    """The run's name without its seed tag ``_s<seed>``, at the end or before a suffix of its variant
    (``edail_fetchpush_0.01_s3_bootsucc`` and ``..._s0_bootsucc`` are one group)."""
    return re.sub(r"_s\d+(?=_|$)", "", run_name(run_dir), count=1)


def window_means(rows: list[dict], metric: str, window: float) -> dict[int, float]:
    """``{k: mean of metric over the rows with k*window <= frames < (k+1)*window}``, NaNs skipped.

    >>> rows = [{"frames": 0, "m": 1.0}, {"frames": 5, "m": 3.0}, {"frames": 10, "m": float("nan")},
    ...         {"frames": 12, "m": 4.0}, {"frames": 25}]
    >>> window_means(rows, "m", 10)
    {0: 2.0, 1: 4.0}
    """
    if window <= 0:
        raise InputError(f"window must be positive, got {window}")
    sums: dict[int, list[float]] = {}
    for row in rows:
        value = row.get(metric)
        if value is None or (isinstance(value, float) and math.isnan(value)):
            continue
        sums.setdefault(int(row["frames"] // window), []).append(float(value))
    return {k: sum(v) / len(v) for k, v in sorted(sums.items())}
