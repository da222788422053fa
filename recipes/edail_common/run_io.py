"""Where a run writes: the torchrl logger (W&B offline by default), a metrics.jsonl record, checkpoints."""
from __future__ import annotations

import json
import netrc
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from torchrl.record.loggers import Logger, WandbLogger, get_logger

from edail_trl.errors import InputError
from edail_trl.files import load_torch_file
from edail_trl.policy_io import POLICY_FORMAT


def wandb_mode() -> str:
    """``online`` only if the user configured an account; otherwise ``offline`` (upload later: wandb sync)."""
    if os.environ.get("WANDB_MODE"):
        return os.environ["WANDB_MODE"]
    if os.environ.get("WANDB_API_KEY"):
        return "online"
    try:
        if netrc.netrc().authenticators("api.wandb.ai"):
            return "online"
    except (FileNotFoundError, netrc.NetrcParseError, OSError):
        pass
    return "offline"


def wandb_group(cfg: Any) -> str:
    """The W&B group of a run: ``<task>/<method>/<fraction>``, plus ``/<wandb_group or preset>`` when set, so the
    seeds of one configuration form one group (one mean +- std curve in a grouped panel).

    >>> from edail_common.config import Config
    >>> wandb_group(Config.from_flat(task="maze2d", seed=3)), wandb_group(Config.from_flat(wandb_group="lr3e-5"))
    ('maze2d/edail/0.01', 'fetchpush/edail/0.01/lr3e-5')
    """
    suffix = cfg.run.wandb_group or cfg.preset
    return f"{cfg.task}/{cfg.method}/{cfg.demo_fraction:g}" + (f"/{suffix}" if suffix else "")


def make_logger(cfg: Any, run_dir: Path, step_metric: str = "frames") -> Logger | None:
    """The torchrl logger of ``cfg.run.logger``: ``wandb`` (offline unless logged in), ``csv`` or ``none``.

    A W&B run gets the group :func:`wandb_group`, the job type ``train`` (``bc`` for the BC baseline), the
    tags ``seed<seed>``, the method, the task and ``fraction<fraction>``, the flat config, and ``step_metric``
    as the x-axis of every chart (``frames``; the BC baseline, which takes no env steps: ``bc/step``).
    """
    kind = cfg.run.logger
    if kind == "none":
        return None
    if kind == "csv":
        return get_logger("csv", logger_name=str(run_dir), experiment_name="csv")
    os.environ.setdefault("WANDB_SILENT", "true")
    tags = [f"seed{cfg.seed}", cfg.method, cfg.task, f"fraction{cfg.demo_fraction:g}"]
    logger = get_logger("wandb", logger_name=str(run_dir), experiment_name=cfg.name,
                        wandb_kwargs={"project": cfg.run.wandb_project, "mode": wandb_mode(), "config": cfg.flat(),
                                      "dir": str(run_dir), "group": wandb_group(cfg),
                                      "job_type": "bc" if cfg.method == "bc" else "train", "tags": tags})
    logger.experiment.define_metric(step_metric)
    logger.experiment.define_metric("*", step_metric=step_metric)
    return logger


def run_summary(path: Path) -> dict[str, float]:
    """What a run reached, from its ``metrics.jsonl`` (so a resumed run counts its whole history): the final and
    the best evaluation success rate and return, the frames, and the median ``time/fps`` of its iterations."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line] if path.exists() else []
    evals = [r for r in rows if "eval/success_rate" in r]
    fps = sorted(r["time/fps"] for r in rows if "time/fps" in r)
    out: dict[str, float] = {"frames": float(rows[-1]["frames"]) if rows else 0.0}
    for key in ("success_rate", "return"):
        values = [r[f"eval/{key}"] for r in evals if f"eval/{key}" in r]
        if values:
            out[f"final/eval_{key}"], out[f"best/eval_{key}"] = values[-1], max(values)
    if fps:
        out["time/fps_median"] = fps[len(fps) // 2]
    return out


def close_logger(logger: Logger | None, run_dir: Path) -> dict[str, float]:
    """Write the run's :func:`run_summary` to ``summary.json`` (and to the W&B run's summary), then finish the
    W&B run. Returns the summary."""
    summary = run_summary(run_dir / "metrics.jsonl")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    if isinstance(logger, WandbLogger):
        logger.experiment.summary.update(summary)
        logger.experiment.finish()
    return summary


class MetricsRecord:
    """Appends one JSON line per logging step to ``metrics.jsonl``: the run's own, format-free record.

    The plot and results commands read it, whatever logger the run used; a resumed run truncates it to the
    checkpoint's frame count so the file never holds a step twice.
    """

    def __init__(self, path: Path, resume_frames: int | None = None) -> None:
        self.path = path
        if resume_frames is not None and path.exists():
            kept = [line for line in path.read_text().splitlines()
                    if line and json.loads(line)["frames"] <= resume_frames]
            path.write_text("".join(line + "\n" for line in kept))
        elif path.exists():
            path.unlink()

    def write(self, frames: int, metrics: dict[str, float]) -> None:
        with self.path.open("a") as fh:
            fh.write(json.dumps({"frames": frames, **metrics}) + "\n")


def log_metrics(logger: Logger | None, record: MetricsRecord, metrics: dict[str, Any], frames: int,
                step: int | None = None) -> None:
    """One logging step: a ``metrics.jsonl`` line and the logger's; W&B's step is ``step`` (default: ``frames``,
    which is also logged as the charts' x-axis)."""
    clean = {k: float(v) for k, v in metrics.items()}
    record.write(frames, clean)
    if isinstance(logger, WandbLogger):
        logger.log_metrics({**clean, "frames": float(frames)}, step=frames if step is None else step,
                           override_global_step=True)
    elif logger is not None:
        logger.log_metrics(clean, step=frames)


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write atomically: a temporary file in the same folder, then ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load with ``weights_only=True``: a checkpoint can never execute code. A missing, corrupt or unsafe
    file raises :class:`~edail_trl.errors.InputError` with a one-line message."""
    return load_torch_file(path, "checkpoint")


def load_run_checkpoint(path: str | Path) -> dict[str, Any]:
    """:func:`load_checkpoint` of a file ``--resume`` can continue from: a run's ``checkpoint.pt`` or
    ``final.pt`` (they carry the run's ``config``). Any other file is an :class:`InputError` that says what it
    is (a policy file, an RL expert file, ...)."""
    ckpt = load_checkpoint(path)
    if isinstance(ckpt, dict) and "config" in ckpt:
        return ckpt
    fmt = ckpt.get("format") if isinstance(ckpt, dict) else None
    kind = ("a policy file (recipes/export_policy.py, a run's policy.pt)" if fmt == POLICY_FORMAT
            else f"a file of format {fmt!r}" if fmt else "a torch file without a run's config")
    raise InputError(f"{path} is {kind}, not a run's checkpoint: resume from <run>/checkpoint.pt or final.pt")
