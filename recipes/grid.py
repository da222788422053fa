"""Run a grid of recipes: tasks x methods x demo fractions x seeds (x biases), N at a time.

    python recipes/grid.py --tasks fetchpush maze2d --methods edail drail gail bc --fractions 0.01 \\
        --seeds 0 1 2 --total-frames 1e6 --jobs 2 --output-dir runs/grid [--dry-run] [-- --preset smoke]

Each run is one subprocess ``python recipes/edail_<task>.py --method M --seed S --demo-fraction F
--total-frames N --output-dir DIR --run-name <method>_<task>_<F>_s<S> --logger csv --progress false [extra]``
(with ``--biases``, also ``--bias B`` and the name ``<method>_<task>_<F>_b<B>_s<S>``). Its stdout and stderr
go to ``DIR/<run>/log.txt``. A run whose ``final.pt`` exists is skipped; one with a ``checkpoint.pt`` is
resumed with ``--resume``; anything else starts afresh. A failed run is reported and the grid goes on; the
exit status is 1 if any run failed. Ctrl-C (or SIGTERM) asks the running runs to checkpoint and stop (the
loop's graceful stop); a second Ctrl-C kills them. The next call resumes them. Then ``python recipes/aggregate.py DIR`` writes the tables and curves.
"""
from __future__ import annotations

import argparse
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

RECIPES = Path(__file__).resolve().parent
DEFAULT_RECIPE_CMD = "{python} " + str(RECIPES / "edail_{task}.py")


@dataclass
class Run:
    """One cell of the grid."""

    name: str
    task: str
    method: str
    fraction: float
    seed: int
    bias: float | None
    run_dir: Path
    cmd: list[str]
    state: str  # "done" (final.pt: skipped), "resume" (checkpoint.pt) or "new"
    result: str = ""  # after running: "ok", "failed (rc N)", "incomplete" (rc 0, no final.pt), "skipped"
    seconds: float = 0.0
    log: Path = field(init=False)

    def __post_init__(self) -> None:
        self.log = self.run_dir / "log.txt"


def run_name(method: str, task: str, fraction: float, seed: int, bias: float | None = None) -> str:
    """``<method>_<task>_<fraction>_s<seed>`` (``_b<bias>`` before the seed when given), as ``Config.name``.

    >>> run_name("edail", "maze2d", 0.01, 2), run_name("edail", "maze2d", 0.1, 0, bias=3.0)
    ('edail_maze2d_0.01_s2', 'edail_maze2d_0.1_b3_s0')
    """
    b = "" if bias is None else f"_b{bias:g}"
    return f"{method}_{task}_{fraction:g}{b}_s{seed}"


def plan(tasks: list[str], methods: list[str], fractions: list[float], seeds: list[int], *,
         total_frames: int, output_dir: Path, biases: list[float] | None = None,
         recipe_cmd: str = DEFAULT_RECIPE_CMD, extra: list[str] | None = None) -> list[Run]:
    """Every run of the grid (task-major order), with its command and its state on disk."""
    runs = []
    for task in tasks:
        for method in methods:
            for fraction in fractions:
                for bias in (biases or [None]):
                    for seed in seeds:
                        name = run_name(method, task, fraction, seed, bias)
                        run_dir = output_dir / name
                        cmd = [*shlex.split(recipe_cmd.format(python=shlex.quote(sys.executable), task=task)),
                               "--method", method, "--seed", str(seed), "--demo-fraction", f"{fraction:g}",
                               "--total-frames", str(total_frames), "--output-dir", str(output_dir),
                               "--run-name", name, "--logger", "csv", "--progress", "false"]
                        if bias is not None:
                            cmd += ["--bias", f"{bias:g}"]
                        cmd += list(extra or [])
                        if (run_dir / "final.pt").exists():
                            state = "done"
                        elif (run_dir / "checkpoint.pt").exists():
                            state = "resume"
                            cmd += ["--resume", str(run_dir / "checkpoint.pt")]
                        else:
                            state = "new"
                        runs.append(Run(name, task, method, fraction, seed, bias, run_dir, cmd, state))
    return runs


def _start(run: Run) -> tuple[subprocess.Popen, object]:
    run.run_dir.mkdir(parents=True, exist_ok=True)
    log = run.log.open("a")  # a resumed run keeps the log of its first part
    log.write(f"\n===== {time.strftime('%Y-%m-%d %H:%M:%S')} {run.state}: {shlex.join(run.cmd)}\n")
    log.flush()
    # Same working directory as the grid, so a relative --output-dir means the same folder to both. Own
    # session: a terminal Ctrl-C reaches only the grid, which forwards exactly one stop request (a second
    # signal would make the loop skip its checkpoint).
    proc = subprocess.Popen(run.cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    return proc, log


def _tail(path: Path, lines: int = 5) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def execute(runs: list[Run], jobs: int = 1, poll_s: float = 0.2) -> list[Run]:
    """Run the runs that are not done, ``jobs`` at a time; fills ``result`` and ``seconds``."""
    pending = [r for r in runs if r.state != "done"]
    for r in runs:
        if r.state == "done":
            r.result = "skipped"
    active: list[tuple[Run, subprocess.Popen, object, float]] = []
    try:
        while pending or active:
            while pending and len(active) < max(1, jobs):
                run = pending.pop(0)
                proc, log = _start(run)
                active.append((run, proc, log, time.monotonic()))
                print(f"[grid] start  {run.name} ({run.state})", flush=True)
            time.sleep(poll_s)
            for item in list(active):
                run, proc, log, t0 = item
                rc = proc.poll()
                if rc is None:
                    continue
                active.remove(item)
                log.close()
                run.seconds = time.monotonic() - t0
                if rc != 0:
                    run.result = f"failed (rc {rc})"
                else:  # rc 0 without final.pt: the run stopped early with a checkpoint
                    run.result = "ok" if (run.run_dir / "final.pt").exists() else "incomplete"
                print(f"[grid] {run.result:<5} {run.name} in {run.seconds:.0f} s", flush=True)
                if rc != 0:
                    print(f"[grid]   see {run.log}:\n" + _tail(run.log), flush=True)
    except KeyboardInterrupt:
        print("[grid] stopping: the running runs checkpoint and exit (Ctrl-C again to kill them)", flush=True)
        for _, proc, _, _ in active:
            proc.send_signal(signal.SIGTERM)  # the loop's graceful stop: checkpoint, exit 0
        try:
            for _, proc, _, _ in active:
                proc.wait()
        except KeyboardInterrupt:
            for _, proc, _, _ in active:
                proc.kill()
                proc.wait()
        for run, _, log, t0 in active:
            log.close()
            run.seconds, run.result = time.monotonic() - t0, "interrupted"
        raise
    return runs


def summary(runs: list[Run]) -> str:
    """A plain-text table: run, state before, result, seconds."""
    width = max([len(r.name) for r in runs] + [3])
    lines = [f"{'run':<{width}}  {'before':<7} {'result':<16} seconds"]
    for r in runs:
        lines.append(f"{r.name:<{width}}  {r.state:<7} {r.result or '-':<16} {r.seconds:7.0f}")
    count = lambda prefix: sum(r.result.startswith(prefix) for r in runs)  # noqa: E731
    line = f"{len(runs)} runs: {count('ok')} ok, {count('skipped')} skipped, {count('failed')} failed"
    for extra in ("incomplete", "interrupted"):
        line += f", {count(extra)} {extra}" if count(extra) else ""
    lines.append(line)
    return "\n".join(lines)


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
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time")
    parser.add_argument("--output-dir", type=Path, default=Path("runs/grid"))
    parser.add_argument("--recipe-cmd", default=DEFAULT_RECIPE_CMD,
                        help="command template of one run, with {python} and {task} (default: %(default)s)")
    parser.add_argument("--dry-run", action="store_true", help="print the plan, run nothing")
    args = parser.parse_args(argv)
    if args.recipe_cmd == DEFAULT_RECIPE_CMD:
        missing = [t for t in args.tasks if not (RECIPES / f"edail_{t}.py").exists()]
        if missing:
            parser.error(f"no recipe for {missing}; recipes: "
                         f"{', '.join(sorted(p.stem[6:] for p in RECIPES.glob('edail_*.py')))}")
    runs = plan(args.tasks, args.methods, args.fractions, args.seeds, total_frames=args.total_frames,
                output_dir=args.output_dir, biases=args.biases, recipe_cmd=args.recipe_cmd, extra=extra)
    if args.dry_run:
        for r in runs:
            print(f"{r.state:<7} {shlex.join(r.cmd)}")
        print(f"{len(runs)} runs: {sum(r.state == 'done' for r in runs)} done, "
              f"{sum(r.state == 'resume' for r in runs)} to resume, {sum(r.state == 'new' for r in runs)} new")
        return 0
    try:
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)  # SIGTERM to the grid = Ctrl-C
    except ValueError:  # not the main thread
        previous = None
    try:
        execute(runs, jobs=args.jobs)
    except KeyboardInterrupt:
        print(summary(runs))
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    print(summary(runs))
    return 0 if all(r.result in ("ok", "skipped") for r in runs) else 1


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
