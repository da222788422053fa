"""Run a grid of recipes on Ray Tune: tasks x methods x demo fractions x seeds (x biases), one trial each.

    python recipes/grid.py --tasks fetchpush maze2d --methods edail drail gail bc --fractions 0.01 \\
        --seeds 0 1 2 --total-frames 1e6 --output-dir ~/edail-runs/grid [--dry-run] [-- --preset smoke]
    python recipes/grid.py ... --address auto            # the same grid on a running Ray cluster

Each trial is one recipe run, ``recipes/edail_<task>.py --method M --seed S --demo-fraction F --total-frames N
--output-dir DIR --run-name <method>_<task>_<F>_s<S> --logger csv --progress false --threads C [extra]`` (with
``--biases``, also ``--bias B`` and the name ``<method>_<task>_<F>_b<B>_s<S>``), trained in a Tune worker with
``--cpus-per-trial`` CPUs (and ``--gpus-per-trial`` GPUs reserved). Without ``--address`` a local Ray starts
with the machine's CPUs (``--num-cpus`` to use fewer), so that as many trials run at once as CPUs allow
(``--max-concurrent`` caps it). Each trial reports ``frames``, ``eval/*`` and ``score`` (the task's metric) at
every evaluation; ``--early-stop asha`` lets Tune's ASHA scheduler stop the weakest trials of a screening
grid early.

State lives on disk twice: each run in ``DIR/<run>/`` as for a run started by hand (``final.pt``: done and
never trained again; ``checkpoint.pt``: resumed), and Tune's record of the grid in ``DIR/tune_<digest>/``.
Calling the same command again restores the grid with ``Tuner.restore``: finished trials stay finished, the
others (stopped, killed, or errored) resume from their run's last checkpoint. A different grid over the same
``DIR`` (say, more seeds) gets its own Tune record and reuses the runs that are already there. The exit status
is 1 if a trial errored. Then ``python recipes/aggregate.py DIR`` writes the tables and curves.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from edail_common.config import run_name
from edail_common.grid_trial import run_state, run_trial

from edail_trl.errors import run_command

RECIPES = Path(__file__).resolve().parent
STATES = ("done", "resume", "new")


@dataclass
class Trial:
    """One cell of the grid: what it trains and the recipe flags that train it."""

    name: str
    task: str
    method: str
    fraction: float
    seed: int
    bias: float | None
    run_dir: str
    argv: list[str]


def plan(tasks: list[str], methods: list[str], fractions: list[float], seeds: list[int], *,
         total_frames: int, output_dir: Path, biases: list[float] | None = None, threads: int = 1,
         extra: list[str] | None = None) -> list[Trial]:
    """Every trial of the grid (task-major order) with its recipe flags; ``output_dir`` is made absolute."""
    output_dir = Path(output_dir).expanduser().absolute()
    extra = list(extra or [])
    trials = []
    for task in tasks:
        for method in methods:
            for fraction in fractions:
                for bias in (biases or [None]):
                    for seed in seeds:
                        name = run_name(method, task, fraction, seed, bias)
                        argv = ["--method", method, "--seed", str(seed), "--demo-fraction", f"{fraction:g}",
                                "--total-frames", str(total_frames), "--output-dir", str(output_dir),
                                "--run-name", name, "--logger", "csv", "--progress", "false"]
                        if not any(a.split("=")[0] == "--threads" for a in extra):
                            argv += ["--threads", str(threads)]
                        if bias is not None:
                            argv += ["--bias", f"{bias:g}"]
                        trials.append(Trial(name, task, method, fraction, seed, bias, str(output_dir / name),
                                            argv + extra))
    return trials


def make_scheduler(early_stop: str, total_frames: int, grace_frames: int, reduction_factor: float) -> Any:
    """None (every trial runs to the end) or ASHA on ``score`` over ``frames``.

    ASHA compares trials at the same frame count and stops those below the top 1/``reduction_factor`` at each
    rung (``grace_frames``, then x ``reduction_factor``). A mean over the trials that survive is biased
    upwards: report screening means over every seed run to the same frame count, not over the survivors.
    """
    if early_stop == "none":
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(time_attr="frames", metric="score", mode="max", max_t=total_frames,
                         grace_period=grace_frames, reduction_factor=reduction_factor)


def experiment_dir(output_dir: Path, trials: list[Trial], name: str | None = None) -> Path:
    """Tune's folder for this grid: ``<output_dir>/<name>``, by default ``tune_<digest of the trials>``, so that
    the same grid finds its record again and a different grid over the same run folders gets its own.

    >>> t = plan(["maze2d"], ["edail"], [0.01], [0], total_frames=10, output_dir=Path("/runs"))
    >>> experiment_dir(Path("/runs"), t) == experiment_dir(Path("/runs"), t), experiment_dir(Path("/runs"), t, "a")
    (True, PosixPath('/runs/a'))
    """
    digest = hashlib.sha1(json.dumps([asdict(t) for t in trials], sort_keys=True).encode()).hexdigest()[:8]
    return Path(output_dir).expanduser().absolute() / (name or f"tune_{digest}")


def tune_record_readable(experiment: Path) -> bool:
    """Whether Tune can read its record back: the newest ``experiment_state-*.json`` parses and the newest
    searcher state (``basic-variant-state-*.json``, a pickle) loads. Tune rewrites both as it runs, so a grid
    killed mid-write leaves one cut short; Tune's restore then fails and, on a record that was itself
    restored, starts an empty grid."""
    states = sorted(experiment.glob("experiment_state-*.json"))
    if not states:
        return False
    try:
        json.loads(states[-1].read_text())
    except (OSError, ValueError):
        return False
    searchers = sorted(experiment.glob("basic-variant-state-*.json"))  # Tune reads the newest by name
    if searchers:
        import ray.cloudpickle as cloudpickle

        try:
            cloudpickle.loads(searchers[-1].read_bytes())
        except Exception:  # a cut pickle fails in several ways (EOF, UnpicklingError, ValueError)
            return False
    return True


def restorable(experiment: Path, trials: list[Trial], max_concurrent: int = 0) -> bool:
    """Whether ``experiment`` holds this grid's Tune record (then it is restored); another grid there is an
    error rather than a silent mix. An unreadable record, or one made with another ``max_concurrent`` (Tune keeps
    that in its searcher's state and restores it), is moved aside and the grid starts afresh, which loses nothing:
    every trial resumes from its own run directory's ``checkpoint.pt``."""
    from ray import tune

    if not tune.Tuner.can_restore(str(experiment)):
        return False
    plan_file = experiment / "grid_plan.json"
    if not plan_file.exists() or json.loads(plan_file.read_text()) != [asdict(t) for t in trials]:
        raise SystemExit(f"{experiment} holds another grid; give another --name (or none)")
    if not tune_record_readable(experiment):
        move_aside(experiment, "unreadable", "its Tune record is unreadable (killed while Tune wrote it)")
        return False
    options = experiment / "grid_options.json"  # absent from records made before it was written: kept as they are
    recorded = json.loads(options.read_text()).get("max_concurrent") if options.exists() else max_concurrent
    if recorded != max_concurrent:
        move_aside(experiment, f"max_concurrent_{recorded}",
                   f"its Tune record runs another --max-concurrent than {max_concurrent}")
        return False
    return True


def move_aside(experiment: Path, suffix: str, why: str) -> None:
    """Rename a Tune record to ``<name>.<suffix>`` (``<suffix>1``, ... beside an earlier one), never over one."""
    aside, n = experiment.with_name(f"{experiment.name}.{suffix}"), 1
    while aside.exists():
        aside, n = experiment.with_name(f"{experiment.name}.{suffix}{n}"), n + 1
    experiment.rename(aside)
    print(f"[grid] {experiment}: {why}, moved to {aside.name}; starting afresh, each trial from its own "
          "checkpoint", flush=True)


def fit(trials: list[Trial], *, experiment: Path, restore: bool, cpus_per_trial: float = 1,
        gpus_per_trial: float = 0, max_concurrent: int = 0, scheduler: Any = None, max_failures: int = 0) -> Any:
    """Run the grid with Ray Tune, or with ``restore`` finish the one recorded in ``experiment`` (finished
    trials stay finished, every other one resumes); returns Tune's ``ResultGrid``."""
    from ray import tune

    trainable = tune.with_resources(run_trial, {"cpu": cpus_per_trial, "gpu": gpus_per_trial})
    planned = [asdict(t) for t in trials]
    # Given again on restore: should Tune fail to read its record back all the same, it logs the error and
    # starts the grid afresh from this space (without it, with trials of an empty config), each trial resuming
    # from its own run folder.
    space = {"trial": tune.grid_search(planned), "cwd": os.getcwd()}
    if restore:
        print(f"[grid] restoring {experiment}", flush=True)
        return tune.Tuner.restore(str(experiment), trainable, param_space=space, resume_unfinished=True,
                                  resume_errored=True).fit()
    tuner = tune.Tuner(
        trainable,
        param_space=space,
        tune_config=tune.TuneConfig(scheduler=scheduler, max_concurrent_trials=max_concurrent or None,
                                    trial_name_creator=lambda t: t.config["trial"]["name"],
                                    trial_dirname_creator=lambda t: t.config["trial"]["name"]),
        run_config=tune.RunConfig(name=experiment.name, storage_path=str(experiment.parent),
                                  checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
                                  failure_config=tune.FailureConfig(max_failures=max_failures), verbose=1),
    )
    experiment.mkdir(parents=True, exist_ok=True)
    (experiment / "grid_plan.json").write_text(json.dumps(planned, indent=1))
    (experiment / "grid_options.json").write_text(json.dumps({"max_concurrent": max_concurrent}))
    return tuner.fit()


def summary(results: Any) -> tuple[str, int]:
    """A plain-text table of the trials (name, status, frames, score) and the number of errored trials."""
    rows, errors = [], 0
    for result in results:
        name = result.config["trial"]["name"]
        metrics = result.metrics or {}
        status = "error" if result.error else ("done" if Path(result.config["trial"]["run_dir"], "final.pt").exists()
                                                 else "stopped")
        errors += result.error is not None
        rows.append((name, status, metrics.get("frames", 0), metrics.get("score", float("nan"))))
    width = max([len(r[0]) for r in rows] + [5])
    lines = [f"{'trial':<{width}}  {'status':<8} {'frames':>10}  score"]
    lines += [f"{n:<{width}}  {s:<8} {int(f):>10}  {v:.4g}" for n, s, f, v in sorted(rows)]
    count = lambda s: sum(r[1] == s for r in rows)  # noqa: E731
    lines.append(f"{len(rows)} trials: {count('done')} done, {count('stopped')} stopped, {errors} errored")
    return "\n".join(lines), errors


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:  # everything after "--" goes to every recipe
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", required=True)
    parser.add_argument("--methods", nargs="+", default=["edail"])
    parser.add_argument("--fractions", nargs="+", type=float, default=[0.01])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--biases", nargs="+", type=float, default=None, help="optional sweep over --bias")
    parser.add_argument("--total-frames", type=lambda s: int(float(s)), required=True)
    parser.add_argument("--output-dir", type=Path, default=Path(os.environ.get("EDAIL_RUNS", "runs")) / "grid",
                        help="run folders and Tune's record of the grid (default: $EDAIL_RUNS/grid)")
    parser.add_argument("--name", default=None,
                        help="Tune's folder for the grid, under --output-dir (default: tune_<digest of the grid>)")
    parser.add_argument("--address", default=None, help="join this Ray cluster ('auto': the local one)")
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    parser.add_argument("--cpus-per-trial", type=float, default=1.0, help="also each run's torch --threads")
    parser.add_argument("--gpus-per-trial", type=float, default=0.0)
    parser.add_argument("--max-concurrent", type=int, default=0, help="trials at a time (0: as resources allow)")
    parser.add_argument("--early-stop", choices=("none", "asha"), default="none")
    parser.add_argument("--grace-frames", type=lambda s: int(float(s)), default=None,
                        help="ASHA's first rung (default: total frames / 8)")
    parser.add_argument("--reduction-factor", type=float, default=3.0, help="ASHA keeps 1/this at each rung")
    parser.add_argument("--max-failures", type=int, default=0, help="retries of an errored trial")
    parser.add_argument("--dry-run", action="store_true", help="print the plan, run nothing")
    args = parser.parse_args(argv)
    missing = [t for t in args.tasks if not (RECIPES / f"edail_{t}.py").exists()]
    if missing:
        parser.error(f"no recipe for {missing}; recipes: "
                     f"{', '.join(sorted(p.stem[6:] for p in RECIPES.glob('edail_*.py')))}")
    if args.early_stop == "asha" and len(args.tasks) > 1:
        parser.error("--early-stop asha ranks every trial of the grid against the others: give one task")
    trials = plan(args.tasks, args.methods, args.fractions, args.seeds, total_frames=args.total_frames,
                  output_dir=args.output_dir, biases=args.biases, threads=max(1, int(args.cpus_per_trial)),
                  extra=extra)
    states = [run_state(Path(t.run_dir)) for t in trials]
    if args.dry_run:
        for t, state in zip(trials, states):
            print(f"{state:<7} {t.name}: edail_{t.task}.py {shlex.join(t.argv)}")
        print(f"{len(trials)} trials: " + ", ".join(f"{states.count(s)} {s}" for s in STATES))
        return 0
    try:
        import ray
    except ImportError:
        parser.error("the grid runs on Ray Tune: pip install -e '.[grid]' (make setup installs it)")
    experiment = experiment_dir(args.output_dir, trials, args.name)
    restore = restorable(experiment, trials, args.max_concurrent)

    # the trials import the recipes (edail_<task>, edail_common) by module name
    path = os.pathsep.join(p for p in (str(RECIPES), os.environ.get("PYTHONPATH", "")) if p)
    runtime_env = {"env_vars": {"PYTHONPATH": path}}
    if args.address:
        ray.init(address=args.address, runtime_env=runtime_env)
    else:
        # Ray starts its workers at niceness 15 by default; here the trials are the work, not background tasks
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(num_cpus=args.num_cpus, include_dashboard=False, runtime_env=runtime_env)
    scheduler = make_scheduler(args.early_stop, args.total_frames, args.grace_frames or args.total_frames // 8,
                               args.reduction_factor)
    try:
        results = fit(trials, experiment=experiment, restore=restore, cpus_per_trial=args.cpus_per_trial,
                      gpus_per_trial=args.gpus_per_trial, max_concurrent=args.max_concurrent, scheduler=scheduler,
                      max_failures=args.max_failures)
    finally:
        ray.shutdown()
    text, errors = summary(results)
    print(text)
    missing = sorted({t.name for t in trials} - {r.config["trial"]["name"] for r in results})
    if missing:  # stopped before Tune made them, or Tune restarted without them: never a silent success
        print(f"[grid] not started: {', '.join(missing)}; the same command again runs them", flush=True)
        return 1
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(run_command(main))
