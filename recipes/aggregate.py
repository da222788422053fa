"""Aggregate a folder of runs into a markdown results table and Fig. 3/4-style curves.

    python recipes/aggregate.py runs/grid [more folders] --out docs/results_grid.md --budgets 2.5e5 5e5 1e6
    python recipes/aggregate.py docs/results/paper_budgets --reference maze2d=0.8312 hopper=3346.36 ...

Every folder under the given ones that holds ``metrics.jsonl`` (or its gzipped copy, as committed under
``docs/results/``) and ``config.json`` is a run; it is finished when it holds ``final.pt`` or its log reaches its end
(:func:`logged_to_end`). Runs are grouped
by ``(task, method, demo_fraction)`` (``--group-by`` adds config fields, e.g. ``bias`` for a sweep). For each
group the table gives mean ± std over seeds (population std, as the curves' bands) of the task's metric
(``eval/success_rate`` in %, or ``eval/return`` for hopper / walker) at the last evaluation, and at each frame
budget the last evaluation at or before it. A run counts at a budget only once it has logged that many frames;
a run whose evaluations are all at frame 0 (BC: no env interaction) counts everywhere. One PNG per (task,
fraction) goes next to the markdown file (``--figures``), with BC drawn as a horizontal line as in the paper,
and with ``--reference TASK=VALUE`` a dashed line at the paper's number for that task (in the metric's units:
a success rate as a fraction). ``--finished-only`` leaves out the runs still going, so a live grid's folder
gives the finished runs' table and curves.

A run's own evaluations are short (20 episodes by default). ``--final-episodes N`` adds each group's score of
the final policies on N episodes, and a table of it per seed: a run's score is its ``final_eval_<N>.json``
(``python recipes/evaluate.py <run>/final.pt --episodes N --save``), or, for a finished run that evaluates itself
on N episodes (BC, once at its end), its last evaluation; a run with neither is left out of that column.
"""
from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from run_logs import aggregate, draw_reference, evaluation_file, read_curve, read_rows, save_figure, task_metric

from edail_trl.errors import InputError, run_command

DEFAULT_GROUP_BY = ("task", "method", "demo_fraction")


@dataclass
class RunData:
    path: Path
    config: dict
    frames: np.ndarray  # of the evaluations
    values: np.ndarray
    last_frames: int  # of any row: how far the run got
    finished: bool
    scored: float | None = None  # the final policy on ``--final-episodes`` episodes (:func:`final_score`)

    @property
    def offline(self) -> bool:
        """All evaluations at frame 0: a method that does not use the env to train (BC)."""
        return bool(len(self.frames)) and bool((self.frames == 0).all())


def find_runs(roots: list[Path]) -> list[Path]:
    """Every folder under ``roots`` (or a root itself) with both ``metrics.jsonl`` (or ``metrics.jsonl.gz``) and
    ``config.json``."""
    found = {p.parent for root in roots for name in ("metrics.jsonl", "metrics.jsonl.gz")
             for p in Path(root).rglob(name)}
    return sorted(p for p in found if (p / "config.json").is_file())


def load_run(path: Path, metric: str | None = None, final_episodes: int | None = None) -> RunData | None:
    """The evaluations of ``metric`` (default: the task's) in one run, or None if it has none yet; with
    ``final_episodes``, also its :func:`final_score` on that many episodes."""
    try:
        config = json.loads((path / "config.json").read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{path / 'config.json'}: not a run's JSON config ({type(error).__name__})") from None
    metric = metric or task_metric(config["task"])
    rows = read_rows(path)
    last = max((int(r["frames"]) for r in rows), default=0)
    try:
        frames, values = read_curve(path, metric)
    except ValueError:  # no evaluation logged yet
        return None
    finished = (path / "final.pt").exists() or logged_to_end(config, rows)
    scored = None if final_episodes is None else final_score(path, config, values, metric, final_episodes, finished)
    return RunData(path, config, frames, values, last, finished, scored)


def final_score(path: Path, config: dict, values: np.ndarray, metric: str, episodes: int,
                finished: bool) -> float | None:
    """The final policy's ``metric`` on ``episodes`` episodes: from ``final_eval_<episodes>.json`` beside the
    run's ``final.pt`` (``evaluate.py --save``), else the run's own last evaluation (``values``) if the run is
    finished and its evaluations have that many episodes (BC: one, at its end), else None."""
    file = evaluation_file(path / "final.pt", episodes)
    if file.is_file():
        try:
            return float(json.loads(file.read_text())[metric.removeprefix("eval/")])
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as error:
            raise InputError(f"{file}: not an evaluation from recipes/evaluate.py ({type(error).__name__})") from None
    if finished and len(values) and config.get("eval_episodes") == episodes:
        return float(values[-1])
    return None


def logged_to_end(config: dict, rows: list[dict]) -> bool:
    """Whether a run's log reaches its end: ``total_frames`` env frames, or BC's ``bc_steps`` (it takes no frames).

    >>> logged_to_end({"total_frames": 100}, [{"frames": 96}]), logged_to_end({"total_frames": 100}, [{"frames": 104}])
    (False, True)
    >>> logged_to_end({"total_frames": 100, "bc_steps": 50}, [{"frames": 0, "bc/step": 50.0}])
    True
    """
    last = rows[-1] if rows else {}
    return (last.get("frames", 0) >= config.get("total_frames", math.inf)
            or last.get("bc/step", 0) >= config.get("bc_steps", math.inf))


def value_at(run: RunData, budget: float | None) -> float | None:
    """The last evaluation at or before ``budget`` frames (None: the final one); None if the run has not
    reached the budget (or has no evaluation before it)."""
    if budget is None or run.offline:
        return float(run.values[-1])
    if run.last_frames < budget:
        return None
    mask = run.frames <= budget
    return float(run.values[mask][-1]) if mask.any() else None


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and population std (ddof 0, as ``run_logs.aggregate``).

    >>> mean_std([0.5, 0.7, 0.9])  # doctest: +ELLIPSIS
    (0.7..., 0.1632...)
    """
    arr = np.asarray(values, float)
    return float(arr.mean()), float(arr.std())


def group_runs(runs: list[RunData], group_by: tuple[str, ...] = DEFAULT_GROUP_BY) -> dict[tuple, list[RunData]]:
    groups: dict[tuple, list[RunData]] = defaultdict(list)
    for run in runs:
        groups[tuple(run.config.get(k) for k in group_by)].append(run)
    return dict(sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])))


def summarize(runs: list[RunData], budgets: list[float], group_by: tuple[str, ...] = DEFAULT_GROUP_BY) -> list[dict]:
    """One row per group: the key, seeds, finished seeds, and ``(mean, std, n)`` (or None) for
    ``"final"``, each budget and ``"scored"`` (the runs' :func:`final_score`, each also under ``"scores"``, by
    seed); values in the metric's units (success rate as a fraction)."""
    rows = []
    for key, members in group_runs(runs, group_by).items():
        row = dict(zip(group_by, key), seeds=len(members), finished=sum(r.finished for r in members),
                   metric=task_metric(members[0].config["task"]))
        for label, budget in [("final", None), *((b, b) for b in budgets)]:
            vals = [v for v in (value_at(r, budget) for r in members) if v is not None]
            row[label] = (*mean_std(vals), len(vals)) if vals else None
        row["scores"] = {r.config.get("seed"): r.scored for r in members if r.scored is not None}
        row["scored"] = (*mean_std(list(row["scores"].values())), len(row["scores"])) if row["scores"] else None
        rows.append(row)
    return rows


def fmt_frames(n: float) -> str:
    """``250000 -> '250k'``, ``1e6 -> '1M'``, ``2.5e6 -> '2.5M'``."""
    for unit, div in (("M", 1e6), ("k", 1e3)):
        if n >= div:
            return f"{n / div:g}{unit}"
    return f"{n:g}"


def metric_scale(metric: str) -> float:
    """The factor from a metric's logged units to the tables' and figures': success rates in %.

    >>> metric_scale("eval/success_rate"), metric_scale("eval/return")
    (100.0, 1.0)
    """
    return 100.0 if metric == "eval/success_rate" else 1.0


def key_header(group_by: tuple[str, ...]) -> list[str]:
    """The tables' column names of the group keys (``demo_fraction`` shown as ``demos``)."""
    return [k.replace("demo_fraction", "demos") for k in group_by]


def fmt_cell(stat: tuple[float, float, int] | None, metric: str, seeds: int) -> str:
    if stat is None:
        return "—"
    mean, std, n = stat
    scale = metric_scale(metric)
    cell = f"{mean * scale:.1f} ± {std * scale:.1f}"
    return cell + (f" (n={n})" if n != seeds else "")


def markdown(rows: list[dict], budgets: list[float], group_by: tuple[str, ...] = DEFAULT_GROUP_BY,
             figures: list[Path] | None = None, base: Path | None = None, final_episodes: int | None = None) -> str:
    """The results table (one per metric kind), with ``final_episodes`` the final policies' scores (a column,
    and a table per seed), and links to the figures."""
    lines = ["<!-- generated by recipes/aggregate.py; edit the runs, not this file -->", ""]
    for metric, title in (("eval/success_rate", "Success rate (%)"), ("eval/return", "Return")):
        sub = [r for r in rows if r["metric"] == metric]
        if not sub:
            continue
        head = key_header(group_by) + ["seeds", "final"]
        head += [f"final, {final_episodes} episodes"] * (final_episodes is not None)
        head += [f"@{fmt_frames(b)}" for b in budgets]
        lines += [f"### {title}: mean ± std over seeds", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in sub:
            seeds = f"{r['seeds']}" + ("" if r["finished"] == r["seeds"] else f" ({r['finished']} finished)")
            cells = [_key_cell(k, r[k]) for k in group_by] + [seeds, fmt_cell(r["final"], metric, r["seeds"])]
            cells += [fmt_cell(r["scored"], metric, r["seeds"])] * (final_episodes is not None)
            cells += [fmt_cell(r[b], metric, r["seeds"]) for b in budgets]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if final_episodes is not None:
            lines += per_seed_table(sub, group_by, metric, f"{title}: the final policy on {final_episodes} episodes")
    lines.append("final: last evaluation of each run; @N: last evaluation at or before N env frames "
                 "(runs that have not reached N are left out; BC uses no env frames and counts everywhere).")
    for fig in figures or []:
        rel = fig.relative_to(base) if base is not None and fig.is_relative_to(base) else fig
        lines += ["", f"![{fig.stem}]({rel.as_posix()})"]
    return "\n".join(lines) + "\n"


def per_seed_table(rows: list[dict], group_by: tuple[str, ...], metric: str, title: str) -> list[str]:
    """Markdown lines of one metric's :func:`final_score` per seed (a column per seed that any group has) and
    their mean ± std."""
    seeds = sorted({seed for r in rows for seed in r["scores"]}, key=str)
    scale = metric_scale(metric)
    head = key_header(group_by) + [f"seed {s}" for s in seeds] + ["mean ± std"]
    lines = [f"### {title}, per seed", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_key_cell(k, r[k]) for k in group_by]
        cells += [f"{r['scores'][s] * scale:.1f}" if s in r["scores"] else "—" for s in seeds]
        cells.append(fmt_cell(r["scored"], metric, len(r["scores"])))
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _key_cell(key: str, value) -> str:
    if key == "demo_fraction" and isinstance(value, (int, float)):
        return f"{value * 100:g}%"
    return str(value)


def plot_task(runs: list[RunData], metric: str, out: Path, title: str, reference: float | None = None) -> None:
    """Curves of one (task, fraction): one line + band per method (mean ± std over seeds on a common grid,
    ``run_logs.aggregate``); offline methods (BC) as a horizontal line with a band; ``reference`` (the paper's
    number, in the metric's units) as a dashed line."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    by_method: dict[str, list[RunData]] = defaultdict(list)
    for run in runs:
        by_method[run.config["method"]].append(run)
    scale = metric_scale(metric)
    for i, (method, members) in enumerate(sorted(by_method.items())):
        label, color = f"{method} ({len(members)} seed{'s' * (len(members) > 1)})", f"C{i}"  # one colour a method
        if all(r.offline for r in members):
            mean, std = mean_std([float(r.values[-1]) for r in members])
            ax.axhline(mean * scale, linestyle="--", label=label, color=color)
            ax.axhspan((mean - std) * scale, (mean + std) * scale, color=color, alpha=0.15)
            continue
        grid, mean, std = aggregate([(r.frames, r.values) for r in members if not r.offline])
        ax.plot(grid, mean * scale, label=label, color=color)
        ax.fill_between(grid, (mean - std) * scale, (mean + std) * scale, color=color, alpha=0.25)
    if reference is not None:
        draw_reference(ax, reference * scale, "paper, EDAIL")
    save_figure(fig, ax, out, ylabel="success rate (%)" if scale == 100.0 else "return", title=title)


def run(roots: list[Path], out: Path, budgets: list[float], figures_dir: Path | None = None,
        group_by: tuple[str, ...] = DEFAULT_GROUP_BY, plots: bool = True,
        references: dict[str, float] | None = None, finished_only: bool = False,
        final_episodes: int | None = None) -> list[dict]:
    """Aggregate ``roots`` into the markdown file ``out`` and the PNGs (``references``: ``{task: the paper's
    number}``, drawn dashed; ``finished_only``: leave out the runs still going, whose shorter curves would cut
    their method's mean curve short; ``final_episodes``: add the final policies' scores on that many episodes,
    :func:`final_score`); returns the table rows."""
    if final_episodes is not None and final_episodes < 1:
        raise InputError(f"final_episodes must be >= 1, got {final_episodes}")
    runs = [r for r in (load_run(p, final_episodes=final_episodes) for p in find_runs(roots))
            if r is not None and (r.finished or not finished_only)]
    if not runs:
        missing = [str(r) for r in roots if not Path(r).exists()]
        raise InputError(f"no run directory {', '.join(missing)}" if missing else
                         f"no {'finished ' * finished_only}run with evaluations under {', '.join(map(str, roots))}")
    rows = summarize(runs, budgets, group_by)
    figures = []
    if plots:
        figures_dir = figures_dir or out.parent / "figures"
        panels: dict[tuple, list[RunData]] = defaultdict(list)
        for r in runs:
            panels[(r.config["task"], r.config["demo_fraction"])].append(r)
        for (task, fraction), members in sorted(panels.items()):
            path = figures_dir / f"curves_{task}_{fraction:g}.png"
            plot_task(members, task_metric(task), path, f"{task}, {fraction * 100:g}% of the demonstrations",
                      (references or {}).get(task))
            figures.append(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown(rows, budgets, group_by, figures, out.parent, final_episodes))
    return rows


def task_value(text: str) -> tuple[str, float]:
    """``"maze2d=0.8312"`` -> ``("maze2d", 0.8312)``: one ``--reference``.

    >>> task_value("hopper=3346.36")
    ('hopper', 3346.36)
    """
    task, sep, value = text.partition("=")
    try:
        if task and sep:
            return task, float(value)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"expected TASK=VALUE (e.g. maze2d=0.8312), got {text!r}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("roots", nargs="+", type=Path, help="folders holding runs (searched recursively)")
    parser.add_argument("--out", type=Path, default=Path("docs/results_grid.md"))
    parser.add_argument("--budgets", nargs="*", type=float, default=[2.5e5, 5e5, 1e6])
    parser.add_argument("--figures", type=Path, default=None, help="PNG folder (default: <out dir>/figures)")
    parser.add_argument("--group-by", nargs="+", default=list(DEFAULT_GROUP_BY))
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--reference", nargs="*", type=task_value, default=[], metavar="TASK=VALUE",
                        help="the paper's number for a task, drawn dashed (success as a fraction: maze2d=0.8312)")
    parser.add_argument("--finished-only", action="store_true",
                        help="leave out runs that have not reached their end (a live grid's folder)")
    parser.add_argument("--final-episodes", type=int, default=None, metavar="N",
                        help="add the final policies' scores on N episodes (final_eval_<N>.json, evaluate.py --save)")
    args = parser.parse_args(argv)
    rows = run(args.roots, args.out, args.budgets, args.figures, tuple(args.group_by), not args.no_plots,
               dict(args.reference), args.finished_only, args.final_episodes)
    print(f"wrote {args.out} ({len(rows)} groups)")


if __name__ == "__main__":
    run_command(main)
