"""Where two runs' logs part: how many leading rows they share, ``time/*`` metrics aside.

    python recipes/compare_logs.py docs/results/screening/edail_fetchpush_0.01_s3_bootsuccpos_lr3e-5_f64_5e6 \\
        docs/results/fetchpush_tuned_5e6/edail_fetchpush_0.01_s3_bootsuccpos_lr3e-5_f64_5e6

A rerun of a seed (``--collector sync``, one thread) repeats its log bit for bit; a resumed run that does not
restore its envs' episodes starts fresh ones and parts from an unbroken run's log at its resume point. This is
how the docs' "identical up to ..." statements are checked. Rows compare on the metrics both logs have, so a
log made by code that logs one more metric still compares (the line names the metrics only one log has). Each
argument is a run directory (holding ``metrics.jsonl`` or ``metrics.jsonl.gz``) or such a file.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from run_logs import read_rows

from edail_trl.errors import InputError, run_command

WALL_CLOCK_PREFIXES = ("time/",)


def comparable(row: dict, keys: set[str]) -> str:
    """The row's values on ``keys`` as JSON text, so that a NaN equals a NaN (both logged ``NaN``)."""
    return json.dumps({k: row.get(k) for k in sorted(keys)})


def metric_names(rows: list[dict], ignore: tuple[str, ...] = WALL_CLOCK_PREFIXES) -> set[str]:
    """The metrics a log has somewhere, without those starting with ``ignore`` (wall-clock timings)."""
    return {k for row in rows for k in row if not k.startswith(ignore)}


def compared_keys(a: list[dict], b: list[dict], ignore: tuple[str, ...] = WALL_CLOCK_PREFIXES) -> set[str]:
    """The metrics both logs have somewhere, ``ignore`` aside."""
    return metric_names(a, ignore) & metric_names(b, ignore)


def shared_prefix(a: list[dict], b: list[dict], ignore: tuple[str, ...] = WALL_CLOCK_PREFIXES) -> int:
    """How many leading rows of ``a`` and ``b`` are equal on the metrics both logs have, ``ignore`` aside.

    >>> a = [{"frames": 1, "m": 0.5, "time/fps": 9.0}, {"frames": 2, "m": 0.7}]
    >>> shared_prefix(a, [{"frames": 1, "m": 0.5, "time/fps": 3.0, "new": 1}, {"frames": 2, "m": 0.8}])
    1
    """
    keys = compared_keys(a, b, ignore)
    n = 0
    for x, y in zip(a, b):
        if comparable(x, keys) != comparable(y, keys):
            break
        n += 1
    return n


def report(a: list[dict], b: list[dict], ignore: tuple[str, ...] = WALL_CLOCK_PREFIXES) -> str:
    """One line: the shared rows and frames, where the logs part and on which metrics, and the metrics only
    one log has."""
    if not a or not b:
        raise InputError(f"a log is empty ({len(a)} and {len(b)} rows)")
    keys = compared_keys(a, b, ignore)
    n = shared_prefix(a, b, ignore)
    line = f"{n} identical rows of {len(a)} and {len(b)}"
    if n:
        line += f", to {a[n - 1]['frames']} frames"
    if n == min(len(a), len(b)):
        line += "; the logs are identical" if len(a) == len(b) else "; the shorter log ends there"
    else:
        parted = [k for k in sorted(keys) if json.dumps(a[n].get(k)) != json.dumps(b[n].get(k))]
        shown = ", ".join(parted[:3]) + (f" and {len(parted) - 3} more" if len(parted) > 3 else "")
        line += f"; they part at row {n} ({a[n].get('frames')} / {b[n].get('frames')} frames: {shown})"
    only = sorted((metric_names(a, ignore) | metric_names(b, ignore)) - keys)
    if only:
        line += f"; not compared, in one log only: {', '.join(only)}"
    return line


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("a", type=Path, help="a run directory or metrics.jsonl(.gz)")
    parser.add_argument("b", type=Path, help="the run to compare it with")
    parser.add_argument("--ignore", nargs="*", default=list(WALL_CLOCK_PREFIXES),
                        help="metric-name prefixes left out of the comparison (default: time/)")
    args = parser.parse_args(argv)
    line = report(read_rows(args.a), read_rows(args.b), tuple(args.ignore))
    print(line)
    return line


if __name__ == "__main__":
    run_command(main)
