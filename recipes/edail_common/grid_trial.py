"""One trial of a grid (``recipes/grid.py``): a recipe run inside a Ray Tune function trainable.

The run directory ``<output_dir>/<run_name>`` holds the run's state, as for a run started by hand: a trial
whose ``final.pt`` exists reports its last evaluation and returns (a finished run is never trained again); one
whose ``checkpoint.pt`` exists resumes from it (after ``Tuner.restore``, or when a grid is started again over
the same folder); anything else starts afresh. Every evaluation is reported to Tune as ``frames``,
``eval/*`` and ``score`` (the task's metric, the one schedulers compare), with a small Tune checkpoint that
records where the run's own checkpoint is. ``--output-dir`` must therefore be a folder every node sees (one
machine, or a shared filesystem on a cluster).
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from run_logs import task_metric  # the results table's metric is the one a grid compares


def run_state(run_dir: Path) -> str:
    """``"done"`` (``final.pt``), ``"resume"`` (``checkpoint.pt``) or ``"new"``."""
    if (run_dir / "final.pt").exists():
        return "done"
    return "resume" if (run_dir / "checkpoint.pt").exists() else "new"


def last_evaluation(run_dir: Path) -> dict[str, float]:
    """``frames`` and the ``eval/*`` values of the last evaluation in ``run_dir/metrics.jsonl`` ({} if none)."""
    from run_logs import read_rows

    evals = [row for row in read_rows(run_dir) if any(k.startswith("eval/") for k in row)]
    if not evals:
        return {}
    return {k: v for k, v in evals[-1].items() if k == "frames" or k.startswith("eval/")}


def run_trial(config: dict[str, Any]) -> None:
    """The Tune trainable: ``config["trial"]`` is one entry of ``grid.plan`` (``task``, ``run_dir`` and the
    recipe's ``argv``), ``config["cwd"]`` the grid's working directory (relative paths in ``argv`` mean
    what they meant there)."""
    from ray import tune

    spec = config["trial"]
    if os.path.isdir(config.get("cwd", "")):  # Tune starts a trial in its own folder
        os.chdir(config["cwd"])
    run_dir, metric = Path(spec["run_dir"]), task_metric(spec["task"])

    def report(metrics: dict[str, float], checkpoint: Path | None) -> None:
        metrics = {**metrics, "score": metrics.get(metric, float("nan"))}
        if checkpoint is None:
            tune.report(metrics)
            return
        with tempfile.TemporaryDirectory() as tmp:  # a pointer: the run's checkpoint stays in its run dir
            (Path(tmp) / "run.json").write_text(json.dumps({"run_dir": str(run_dir), "frames": metrics["frames"]}))
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))

    state = run_state(run_dir)
    print(f"[grid] {spec['name']}: {state}", flush=True)
    if state == "done":
        report(last_evaluation(run_dir) or {"frames": 0}, run_dir / "final.pt")
        return
    argv = list(spec["argv"]) + (["--resume", str(run_dir / "checkpoint.pt")] if state == "resume" else [])
    from .config import parse_args
    from .entry import recipe_defaults
    from .loop import train

    base, preset = recipe_defaults(spec["task"])
    train(parse_args(base, argv, prog=f"edail_{spec['task']}.py", preset=preset), report=report)
