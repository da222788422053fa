"""A run's W&B record (offline): group, job type, tags, config, ``frames`` as the x-axis, and the summary; and
the summary every run writes to ``summary.json`` (docs/wandb.md)."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from edail_common import Config, train
from edail_common.config import apply_preset
from edail_common.run_io import run_summary


def wandb_records(path: Path):
    """The records of an offline ``run-*.wandb`` file: W&B's LevelDB-style log (a 7-byte header, 32 KiB blocks
    of chunks with a 7-byte crc/length/type header) of ``wandb_internal_pb2.Record`` messages."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, buf = 7, b""
    while pos + 7 <= len(data):
        if 32768 - pos % 32768 < 7:  # a block's tail too short for a chunk header is padding
            pos += 32768 - pos % 32768
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        buf, pos = buf + data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind in (1, 4) and buf:  # a FULL chunk, or the LAST of a FIRST/MIDDLE/LAST sequence
            record = pb.Record()
            record.ParseFromString(buf)
            buf = b""
            yield record


def test_an_offline_run_records_group_tags_x_axis_and_summary(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = apply_preset(Config.from_flat(task="maze2d", seed=2), "smoke").replace(
        output_dir=str(tmp_path), logger="wandb", progress=False, wandb_group="lr3e-5")
    train(cfg)
    import wandb
    wandb.teardown()  # wait for W&B's service process to write everything out
    run_dir = tmp_path / cfg.name
    files = sorted(run_dir.glob("wandb/offline-run-*/run-*.wandb"))
    assert len(files) == 1
    records = list(wandb_records(files[0]))
    run = next(r.run for r in records if r.WhichOneof("record_type") == "run")
    assert (run.run_group, run.job_type) == ("maze2d/edail/0.01/lr3e-5", "train")
    assert set(run.tags) == {"seed2", "edail", "maze2d", "fraction0.01"}
    config = {item.key: json.loads(item.value_json) for item in run.config.update}
    assert config["seed"] == 2 and config["ppo_lr"] == cfg.ppo.lr  # the flat config
    metrics = [r.metric for r in records if r.WhichOneof("record_type") == "metric"]
    assert any(m.glob_name == "*" and m.step_metric == "frames" for m in metrics)
    history = [{i.nested_key[0] if i.nested_key else i.key: json.loads(i.value_json) for i in r.history.item}
               for r in records if r.WhichOneof("record_type") == "history"]
    assert [h["frames"] for h in history if "time/fps" in h] == [512, 1024]
    summary = {}
    for r in records:
        if r.WhichOneof("record_type") == "summary":
            summary.update({u.key or "/".join(u.nested_key): json.loads(u.value_json) for u in r.summary.update})
    written = json.loads((run_dir / "summary.json").read_text())
    assert written == run_summary(run_dir / "metrics.jsonl")
    for key in ("final/eval_success_rate", "best/eval_success_rate", "final/eval_return", "time/fps_median"):
        assert summary[key] == pytest.approx(written[key]), key


def test_run_summary_by_hand(tmp_path: Path) -> None:
    rows = [{"frames": 512, "time/fps": 300.0}, {"frames": 1024, "time/fps": 500.0, "eval/success_rate": 0.6,
                                                  "eval/return": -10.0},
            {"frames": 1536, "time/fps": 400.0, "eval/success_rate": 0.2, "eval/return": -5.0}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert run_summary(tmp_path / "metrics.jsonl") == {
        "frames": 1536.0, "final/eval_success_rate": 0.2, "best/eval_success_rate": 0.6,
        "final/eval_return": -5.0, "best/eval_return": -5.0, "time/fps_median": 400.0}
    assert run_summary(tmp_path / "missing.jsonl") == {"frames": 0.0}


def test_a_bc_run_is_charted_against_its_steps(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = apply_preset(Config.from_flat(task="maze2d", method="bc"), "smoke").replace(
        output_dir=str(tmp_path), logger="wandb", progress=False)
    train(cfg)
    import wandb
    wandb.teardown()
    records = list(wandb_records(next((tmp_path / cfg.name).glob("wandb/offline-run-*/run-*.wandb"))))
    run = next(r.run for r in records if r.WhichOneof("record_type") == "run")
    assert (run.run_group, run.job_type) == ("maze2d/bc/0.01/smoke", "bc")
    metrics = [r.metric for r in records if r.WhichOneof("record_type") == "metric"]
    assert any(m.glob_name == "*" and m.step_metric == "bc/step" for m in metrics)
    steps = [r.history.step.num for r in records if r.WhichOneof("record_type") == "history"]
    assert steps == [25, 50]  # one W&B step per BC evaluation (bc_eval_interval 25 of 50 steps)
