"""One row per run of a screening: did it take off, and the signals that tell runs apart early.

    python recipes/screening_summary.py ~/edail-runs/fetchpush_1pct/edail_fetchpush_0.01_s* --until 2e6

Each argument is a run directory (``metrics.jsonl`` or ``metrics.jsonl.gz``) or such a file. Only rows with
``frames <= --until`` count, so runs that went on further are compared at the screening's length; the last
window is ``[until - window, until)`` (``recipes/window_means.py``'s windows), or the last ``--window`` frames
of the run without ``--until``. Per run:

- ``frames``: the last frame count used;
- ``success``: training success over the last ``--window`` frames (percent), and ``took off`` when it is at
  least ``--takeoff`` (default 10 %); ``first ≥``: the first window whose mean reached that level;
- ``V 0.5–1M``: the mean GAE value target over 0.5–1M frames (``ppo/value_target_mean``): runs whose early
  values were negative learnt more often under the earlier defaults;
- over the last window: D(expert), D(agent), D(exploratory) (means of the discriminator update's batches),
  the policy entropy, the critic's loss (``ppo/loss_critic``) and the exploratory buffer's fill
  (``disc/buffer_size``).

A reference run of ``benchmarks/reference_code/`` (its ``ref_log.jsonl``) reads the same way, in these names.

The last line counts the runs that took off. Per-window training success: ``recipes/window_means.py``.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from run_logs import read_rows, run_name, window_means

from edail_trl.errors import InputError, run_command

LAST_WINDOW = {"d_expert": "disc/d_expert", "d_agent": "disc/d_agent", "d_exploratory": "disc/d_exploratory",
               "entropy": "ppo/entropy", "value_loss": "ppo/loss_critic", "buffer": "disc/buffer_size"}


def mean_between(rows: list[dict], metric: str, low: float, high: float) -> float:
    """Mean of ``metric`` over the rows with ``low <= frames < high`` (NaN rows skipped; NaN if none).

    >>> mean_between([{"frames": 1, "m": 2.0}, {"frames": 3, "m": 4.0}, {"frames": 5, "m": 9.0}], "m", 0, 5)
    3.0
    """
    values = [float(r[metric]) for r in rows if low <= r["frames"] < high and r.get(metric) is not None
              and not math.isnan(float(r[metric]))]
    return sum(values) / len(values) if values else math.nan


def summarise_run(rows: list[dict], *, until: float, window: float, takeoff: float) -> dict[str, float]:
    """The screening row of one run's metrics (see the module docstring)."""
    rows = [r for r in rows if r["frames"] <= until]
    if not rows:
        raise InputError(f"no row at or before {until:g} frames")
    last = max(r["frames"] for r in rows)
    end = until if math.isfinite(until) else last + 1  # the last window is [end - window, end), as window_means
    start = end - window
    success = mean_between(rows, "train/success_rate", start, end)
    windows = window_means(rows, "train/success_rate", window)
    first = next((k * window for k, v in windows.items() if v >= takeoff), math.nan)
    out = {"frames": float(last), "success": success, "took_off": float(success >= takeoff), "first": first,
           "value_0.5_1M": mean_between(rows, "ppo/value_target_mean", 5e5, 1e6)}
    out.update({name: mean_between(rows, metric, start, end) for name, metric in LAST_WINDOW.items()})
    return out


def markdown(named: list[tuple[str, dict[str, float]]], window: float, takeoff: float) -> str:
    w = f"{window / 1e6:g}M"
    header = ["run", "frames", f"success, last {w} (%)", "took off", f"first ≥ {takeoff:.0%}", "V 0.5–1M",
              "D(expert)", "D(agent)", "D(explor.)", "entropy", "V loss", "buffer"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    fmt = lambda v, spec: "–" if math.isnan(v) else format(v, spec)  # noqa: E731
    for name, s in named:
        lines.append("| " + " | ".join([
            name, f"{s['frames'] / 1e6:.2f}M", fmt(100 * s["success"], ".1f"), "yes" if s["took_off"] else "no",
            fmt(s["first"] / 1e6, ".2f") + ("M" if not math.isnan(s["first"]) else ""),
            fmt(s["value_0.5_1M"], ".3f"), fmt(s["d_expert"], ".3f"), fmt(s["d_agent"], ".3f"),
            fmt(s["d_exploratory"], ".3f"), fmt(s["entropy"], ".2f"), fmt(s["value_loss"], ".3g"),
            fmt(s["buffer"], ".0f")]) + " |")
    took = sum(int(s["took_off"]) for _, s in named)
    lines.append(f"\n{took} of {len(named)} runs took off (training success ≥ {takeoff:.0%} over the last {w}).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories or metrics.jsonl(.gz) files")
    parser.add_argument("--until", type=float, default=math.inf, help="ignore rows after this many frames")
    parser.add_argument("--window", type=float, default=2.5e5, help="the last window's width in frames")
    parser.add_argument("--takeoff", type=float, default=0.10, help="training success that counts as taken off")
    args = parser.parse_args(argv)
    named = [(run_name(p), summarise_run(read_rows(p), until=args.until, window=args.window, takeoff=args.takeoff))
             for p in args.runs]
    table = markdown(named, args.window, args.takeoff)
    print(table)
    return table


if __name__ == "__main__":
    run_command(main)
