"""Resident memory of a long training run: does RSS stay flat after warm-up? (docs/benchmarks.md).

Runs the real ``train()`` of ``recipes/edail_common/loop.py`` with the task's recipe config (evaluation and
checkpoints included, at ``--frames / 4`` and ``--frames / 2``) while a thread samples the resident set size
(``VmRSS``) of this process and of its children (collector workers) every ``--interval`` seconds, next to the
frames done so far (read from the run's ``metrics.jsonl``). Reported: peak RSS, RSS after warm-up and at the end,
the growth per 100k frames after warm-up, and the exploratory buffer's size (bounded by ``explore_capacity``).

    python benchmarks/memory.py --task fetchpush --frames 245760 --json benchmarks/results/fetchpush_memory.json
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from edail_common.config import COLLECTORS, apply_preset
from edail_common.loop import train
from edail_common.entry import recipe_defaults


def rss_mb(pid: int | str = "self") -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        pass
    return 0.0


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return out


def last_frames(metrics: Path) -> int:
    try:
        with metrics.open("rb") as f:
            f.seek(max(0, f.seek(0, 2) - 8192))
            lines = [ln for ln in f.read().decode(errors="ignore").splitlines() if ln.startswith("{")]
        return int(json.loads(lines[-1])["frames"]) if lines else 0
    except (FileNotFoundError, ValueError, KeyError):
        return 0


class Sampler(threading.Thread):
    def __init__(self, metrics: Path, interval: float) -> None:
        super().__init__(daemon=True)
        self.metrics, self.interval, self.samples = metrics, interval, []
        self.stop = threading.Event()
        self.t0 = time.perf_counter()

    def sample(self) -> None:
        kids = children(os.getpid())
        self.samples.append(dict(t=time.perf_counter() - self.t0, frames=last_frames(self.metrics),
                                 rss_main_mb=rss_mb(), rss_children_mb=sum(rss_mb(k) for k in kids),
                                 children=len(kids)))

    def run(self) -> None:
        while not self.stop.wait(self.interval):
            self.sample()


def summarise(samples: list[dict[str, Any]], frames: int, warmup_fraction: float) -> dict[str, Any]:
    total = [s["rss_main_mb"] + s["rss_children_mb"] for s in samples]
    after = [(s["frames"], tot) for s, tot in zip(samples, total) if s["frames"] >= warmup_fraction * frames]
    res: dict[str, Any] = dict(peak_rss_total_mb=max(total), peak_rss_main_mb=max(s["rss_main_mb"] for s in samples),
                               ru_maxrss_main_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    if len(after) >= 2:
        first, last = after[0], after[-1]
        half = [t for f, t in after if f >= (first[0] + last[0]) / 2]
        res.update(rss_after_warmup_mb=first[1], rss_end_mb=last[1],
                   peak_first_half_after_warmup_mb=max(t for f, t in after if f < (first[0] + last[0]) / 2)
                   if any(f < (first[0] + last[0]) / 2 for f, _ in after) else first[1],
                   peak_second_half_after_warmup_mb=max(half),
                   growth_mb_per_100k_frames=(last[1] - first[1]) / max(last[0] - first[0], 1) * 1e5)
    return res


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="fetchpush")
    p.add_argument("--frames", type=int, default=245_760, help="total frames of the run (60 FetchPush iterations)")
    p.add_argument("--collector", default="sync", choices=COLLECTORS)
    p.add_argument("--interval", type=float, default=2.0, help="seconds between RSS samples")
    p.add_argument("--warmup", type=float, default=0.25, help="fraction of the run counted as warm-up")
    p.add_argument("--preset", default=None, help="config preset ('smoke' for a quick check)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    base = apply_preset(recipe_defaults(args.task)[0], args.preset)
    with tempfile.TemporaryDirectory(prefix="edail_memory_") as out:
        fpb = base.env.frames_per_batch
        cfg = base.replace(task=args.task, total_frames=args.frames, collector=args.collector,
                                  logger="none", progress=False, output_dir=out, run_name="memory",
                                  eval_interval=max(fpb, args.frames // 4 // fpb * fpb),
                                  checkpoint_interval=max(fpb, args.frames // 2 // fpb * fpb))
        metrics = Path(out) / "memory" / "metrics.jsonl"
        sampler = Sampler(metrics, args.interval)
        sampler.sample()
        sampler.start()
        t0 = time.perf_counter()
        train(cfg)
        wall = time.perf_counter() - t0
        sampler.stop.set()
        sampler.join()
        sampler.sample()
        rows = [json.loads(ln) for ln in metrics.read_text().splitlines() if ln.startswith("{")]
    buffer = [r["disc/buffer_size"] for r in rows if "disc/buffer_size" in r]
    result = dict(task=args.task, collector=args.collector, frames=args.frames, frames_per_batch=fpb,
                  iterations=len(buffer), wall_s=wall, loadavg=list(os.getloadavg()),
                  explore_capacity=cfg.edail.capacity, buffer_size_max=max(buffer, default=0.0),
                  buffer_size_end=buffer[-1] if buffer else 0.0,
                  **summarise(sampler.samples, args.frames, args.warmup), samples=sampler.samples)
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=1))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
