"""recipes/screening_summary.py on hand-made metrics: take-off, the early value target, the last window."""
from __future__ import annotations

import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from screening_summary import main, summarise_run


def rows() -> list[dict]:
    # a row every 125k frames; success 0 % up to 1.0M, then 30 %; value target -1 over 0.5-1M, 5 elsewhere
    out = []
    for frames in range(0, 1_250_000, 125_000):
        out.append({"frames": frames + 125_000, "train/success_rate": 0.3 if frames >= 1_000_000 else 0.0,
                    "ppo/value_target_mean": -1.0 if 500_000 <= frames + 125_000 < 1_000_000 else 5.0,
                    "disc/d_expert": 0.6, "disc/d_agent": 0.3, "disc/d_exploratory": float("nan"),
                    "ppo/entropy": 2.0, "ppo/loss_critic": 0.05, "disc/buffer_size": 1024.0})
    return out


def test_summary_counts_take_off_over_the_last_window() -> None:
    # last window [1.0M, 1.25M): the rows at 1.0M (0 %) and 1.125M (30 %)
    s = summarise_run(rows(), until=1.25e6, window=2.5e5, takeoff=0.1)
    assert s["frames"] == 1_250_000 and s["success"] == 0.15 and s["took_off"] == 1.0 and s["first"] == 1e6
    s = summarise_run(rows(), until=math.inf, window=2.5e5, takeoff=0.1)  # the run's own last 0.25M
    assert s["frames"] == 1_250_000 and s["success"] == 0.3


def test_summary_until_cuts_the_run() -> None:
    s = summarise_run(rows(), until=1e6, window=2.5e5, takeoff=0.1)
    assert s["frames"] == 1_000_000 and s["took_off"] == 0.0 and math.isnan(s["first"])
    assert s["value_0.5_1M"] == -1.0 and s["d_expert"] == 0.6 and math.isnan(s["d_exploratory"])


def test_main_prints_one_row_per_run(tmp_path: Path) -> None:
    run = tmp_path / "run_a"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows()))
    table = main([str(run), "--until", "1e6"])
    assert "| run_a | 1.00M | 0.0 | no | – | -1.000 | 0.600 | 0.300 | – | 2.00 | 0.05 | 1024 |" in table
    assert table.endswith("0 of 1 runs took off (training success ≥ 10% over the last 0.25M).")


def test_a_reference_run_reads_in_our_metric_names(tmp_path: Path) -> None:
    # the harness's ref_log.jsonl: one row per update of 4096 frames, an evaluation row that must not count as
    # training; success 0 for 61 updates then 0.5; value_loss 0.2 is our loss_critic 0.1 (value_loss_coef 0.5)
    run = tmp_path / "ref_s0"
    run.mkdir()
    lines = []
    for u in range(122):
        lines.append({"_update": u, "_frames": (u + 1) * 4096, "shim_success": 0.0 if u < 61 else 0.5,
                      "shim_d_expert": 0.7, "agent_disc_val": 0.2, "shim_d_exploratory": float("nan"),
                      "dist_entropy": 3.0, "value_loss": 0.2, "shim_explore_fill": 1024.0})
    lines.append({"_kind": "eval", "_update": 121, "_frames": 122 * 4096, "eval_train_ep_found_goal": 0.9})
    (run / "ref_log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    table = main([str(run), "--until", "5e5"])
    # last window [0.25M, 0.5M): updates 61..121 (frames 253,952 .. 499,712), all at 50 %; update 60 ends at
    # 249,856 frames, in the first window
    assert "| ref_s0 | 0.50M | 50.0 | yes | 0.25M | – | 0.700 | 0.200 | – | 3.00 | 0.1 | 1024 |" in table


def test_success_over_the_last_100_episodes_spans_iterations() -> None:
    from run_logs.reference import with_success_last_episodes

    rows = [{"frames": 1, "train/success_rate": 0.0, "train/episodes": 50},
            {"frames": 2, "train/success_rate": float("nan"), "train/episodes": 0},  # no episode ended
            {"frames": 3, "train/success_rate": 1.0, "train/episodes": 40},
            {"frames": 4, "train/success_rate": 0.5, "train/episodes": 30}]
    last = [r["train/success_last100"] for r in with_success_last_episodes(rows)]
    # 4: 30 episodes (15 wins) + 40 (40 wins) + 30 of the oldest 50 (0 wins) = 55 of 100
    assert last[0] == 0.0 and math.isclose(last[1], 0.0) and math.isclose(last[2], 40 / 90)
    assert math.isclose(last[3], 0.55)
