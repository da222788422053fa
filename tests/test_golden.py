"""The training loop stays the same across refactors: short smoke runs log exactly the committed metrics, and
a committed checkpoint written by an earlier version of the code still resumes to the same numbers.

Regenerate the files (only when a change of behaviour is intended, and say so in the commit):
``EDAIL_WRITE_GOLDEN=1 python -m pytest tests/test_golden.py``.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"

from edail_common import Config, parse_args, train
from edail_common.config import PRESETS, apply_preset

WRITE = os.environ.get("EDAIL_WRITE_GOLDEN") == "1"


def golden_config(loop: str, out: Path, device: str = "cpu") -> Config:
    """FetchPush smoke runs of 4 iterations with tau_min = 0, so that every agent pair is exploratory and the
    exploratory positives are used from the second iteration on. ``loop``: ``"reference"`` (the defaults) or
    ``"tuned"`` (that preset's loop options on the smoke sizes). The learner on the CPU: the numbers are the
    CPU's (a GPU's kernels round differently)."""
    cfg = apply_preset(Config.from_flat(task="fetchpush"), "smoke")
    if loop == "tuned":
        sizes = ("num_envs", "frames_per_batch")
        cfg = cfg.replace(**{k: v for k, v in PRESETS["tuned"].items() if k not in sizes})
    return cfg.replace(total_frames=2048, checkpoint_interval=1024, tau_min=0.0, keep_checkpoints=True,
                               disc_hidden=16, ppo_hidden=16,  # a small checkpoint fixture
                               output_dir=str(out), run_name=loop, logger="none", progress=False, device=device)


def records(path: Path) -> list[dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line]
    return [{k: "nan" if v != v else v for k, v in r.items() if not k.startswith("time/")} for r in rows]


CUDA = torch.cuda.is_available()


@pytest.mark.parametrize("loop,device", [("reference", "cpu"), ("tuned", "cpu"),
                                         pytest.param("reference", "auto", marks=pytest.mark.skipif(
                                             CUDA, reason="--device auto is CUDA here, not the CPU's numbers"))])
def test_smoke_run_logs_the_golden_metrics(tmp_path: Path, loop: str, device: str) -> None:
    cfg = golden_config(loop, tmp_path, device)
    train(cfg)
    got = tmp_path / loop / "metrics.jsonl"
    golden = GOLDEN / f"{loop}.metrics.jsonl"
    if WRITE and device == "cpu":
        shutil.copy(got, golden)
        if loop == "tuned":
            shutil.copy(tmp_path / loop / "checkpoint_1024.pt", GOLDEN / "tuned_checkpoint_1024.pt")
    assert records(got) == records(golden)


def test_a_checkpoint_of_an_earlier_version_resumes_to_the_golden_metrics(tmp_path: Path) -> None:
    # the tuned loop resets its envs at checkpoints, so its resumed run is bit-identical to the uninterrupted one
    ckpt = tmp_path / "tuned_checkpoint_1024.pt"
    shutil.copy(GOLDEN / "tuned_checkpoint_1024.pt", ckpt)
    # written before the return normaliser was its own module: AsymmetricReward's state-dict migration is what
    # lets it load
    assert "return_rms.mean" in torch.load(ckpt, weights_only=True)["reward"]
    cfg = parse_args(Config(), ["--resume", str(ckpt), "--output-dir", str(tmp_path / "resumed"), "--device", "cpu"])
    train(cfg)
    resumed = [r for r in records(tmp_path / "resumed" / "tuned" / "metrics.jsonl") if r["frames"] > 1024]
    expected = [r for r in records(GOLDEN / "tuned.metrics.jsonl") if r["frames"] > 1024]
    assert resumed == expected and expected
