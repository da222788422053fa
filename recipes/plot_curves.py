"""Fig. 3-style learning curves (mean +- std over seeds) from one or more runs' ``metrics.jsonl``.

    python recipes/plot_curves.py runs/edail_fetchpush_0.01_s* --metric eval/success_rate --out curve.png
    python recipes/plot_curves.py runs/edail_fetchpush_0.01_s* --per-seed --reference 0.8467 --out curve.png

Runs are grouped by their name without the ``_s<seed>`` tag; each group is one line with a band.
"""
from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

from run_logs import draw, group_name, read_curve, save_figure

from edail_trl.errors import run_command


def plot(run_dirs: list[Path], metric: str, out: Path, title: str | None = None, *, per_seed: bool = False,
         reference: float | None = None, reference_label: str = "paper") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list] = defaultdict(list)
    for run in run_dirs:
        groups[group_name(run)].append(read_curve(run, metric))
    fig, ax = plt.subplots(figsize=(6, 4))
    draw(ax, groups, per_seed=per_seed, reference=reference, reference_label=reference_label)
    save_figure(fig, ax, out, ylabel=metric, title=title or metric)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories holding metrics.jsonl(.gz)")
    parser.add_argument("--metric", default="eval/success_rate")
    parser.add_argument("--out", type=Path, default=Path("curve.png"))
    parser.add_argument("--title", default=None)
    parser.add_argument("--per-seed", action="store_true", help="also draw each seed's curve, thin")
    parser.add_argument("--reference", type=float, default=None,
                        help="a dashed line at this value, e.g. the paper's 0.8467 for FetchPush 1 %%")
    parser.add_argument("--reference-label", default="paper")
    args = parser.parse_args(argv)
    plot(args.runs, args.metric, args.out, args.title, per_seed=args.per_seed, reference=args.reference,
         reference_label=args.reference_label)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    run_command(main)
