"""Means of a logged metric per fixed frame window, one markdown row per run.

    python recipes/window_means.py runs/exp/edail_fetchpush_0.01_s0 docs/results/exp/*/ --metric train/success_rate

Each argument is a run directory (holding ``metrics.jsonl`` or ``metrics.jsonl.gz``, as committed under
``docs/results/``) or such a file. A row's ``frames`` puts it in window ``floor(frames / window)``; a window's
value is the plain mean of the metric over its rows (NaN rows skipped: an iteration with no finished episode
logs NaN success). ``--scale 100`` prints percentages. This is how the training-success tables of
docs/results.md are computed.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from run_logs import read_rows, run_name, window_means

from edail_trl.errors import InputError, run_command


def markdown_table(runs: list[tuple[str, dict[int, float]]], window: float, scale: float, digits: int) -> str:
    """One row per run, one column per window that any run reached; '–' where a run has no value."""
    windows = sorted({k for _, means in runs for k in means})
    if not windows:
        raise InputError("no run logged the metric")
    header = ["run"] + [f"{k * window / 1e6:g}–{(k + 1) * window / 1e6:g}M" for k in windows]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, means in runs:
        cells = [f"{means[k] * scale:.{digits}f}" if k in means else "–" for k in windows]
        lines.append("| " + " | ".join([name] + cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories or metrics.jsonl(.gz) files")
    parser.add_argument("--metric", default="train/success_rate")
    parser.add_argument("--window", type=float, default=2e5, help="window width in frames")
    parser.add_argument("--scale", type=float, default=100.0, help="multiply the means (100: percent)")
    parser.add_argument("--digits", type=int, default=1)
    args = parser.parse_args(argv)
    rows = {p: read_rows(p) for p in args.runs}
    runs = [(run_name(p), window_means(r, args.metric, args.window)) for p, r in rows.items()]
    if not any(means for _, means in runs):
        group = args.metric.split("/")[0] + "/"
        logged = sorted({k for r in rows.values() for row in r for k in row if k.startswith(group)})
        raise InputError(f"no run logged the metric {args.metric!r}; their {group} metrics: "
                         + (", ".join(logged) or "none"))
    table = markdown_table(runs, args.window, args.scale, args.digits)
    print(table)
    return table


if __name__ == "__main__":
    run_command(main)
