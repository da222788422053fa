"""Throughput of the EDAIL training loop, side by side in one process (docs/benchmarks.md).

Four measurements, interleaved and repeated (``--repeats``) so that a change in the machine's load hits all of
them alike:

(a) ``raw``: the task's gymnasium env stepped with random actions (no TorchRL, no policy), one env;
(b) ``collect``: the loop's collection path alone: ``make_collector`` of ``recipes/edail_common/loop.py``
    (training env + StableVecNorm + the PPO actor) for ``--collector``;
(c) ``ppo``: the loop with plain PPO on the env reward: collection + ``PPOUpdater.update`` (no discriminator
    update, no D evaluation / split / asymmetric reward);
(d) ``edail``: the full loop: collection + ``imitation_update`` of loop.py (discriminator update, tau,
    D once -> split + reward, PPO), the function ``train()`` itself calls.

Every block builds its collector and components from the recipe's config exactly as ``train()`` does, runs one
warm-up iteration (not timed: worker start-up, first reset, lazy initialisations), then times iterations until
``--frames`` frames. Reported per block: frames/s (wall clock), CPU seconds of this process and of the
collector's worker processes, and a projection to two *idle* cores from those CPU times (see
docs/benchmarks.md: the machine this ran on was shared with training runs, so wall-clock rates are depressed).

    python benchmarks/throughput.py --task fetchpush --frames 8192 --json benchmarks/results/fetchpush.json
    python benchmarks/throughput.py --collector sync,multisync,async --before --repeats 2

``--before`` adds (c)/(d) with the PPO minibatch loop as it was before this benchmark (a replay buffer with
``SamplerWithoutReplacement`` and a functional ``ClipPPOLoss``; same numbers, slower), for the before/after table.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable

import torch

from edail_common.build import (
    OBS, build_components, close_collector, env_vecnorm, expert_pairs, make_collector, make_train_env,
    obs_norm_options, reseed_collector, train_env_options,
)
from edail_common.config import COLLECTORS, Config, apply_preset
from edail_common.devices import sync_collector_policy, to_learner
from edail_common.entry import recipe_defaults
from edail_common.loop import imitation_update
from edail_trl.envs import make_gym_env

_CLK = os.sysconf("SC_CLK_TCK")


# ----------------------------------------------------------------------------------------------- helpers
def recipe_config(task: str) -> Config:
    """The task's recipe config: ``CONFIG`` of ``recipes/edail_<task>.py`` (what its command trains without a
    preset)."""
    return recipe_defaults(task.replace("-", "_"))[0]


def proc_cpu_seconds(pid: int) -> float:
    """utime + stime of process ``pid`` (all its threads), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _CLK


def worker_pids(collector: Any) -> list[int]:
    return [p.pid for p in getattr(collector, "procs", []) or [] if p.pid is not None]


class CpuClock:
    """Wall clock + CPU seconds of this process and of the given worker processes."""

    def __init__(self, pids: list[int]) -> None:
        self.pids = pids
        self.wall, self.main, self.workers = time.perf_counter(), time.process_time(), self._workers()

    def _workers(self) -> list[float]:
        return [proc_cpu_seconds(p) for p in self.pids]

    def elapsed(self) -> tuple[float, float, list[float]]:
        return (time.perf_counter() - self.wall, time.process_time() - self.main,
                [b - a for a, b in zip(self.workers, self._workers())])


def projected_seconds(collector: str, main_cpu: float, worker_cpu: list[float], cores: int = 2) -> float:
    """Wall time the measured CPU work would take on ``cores`` idle cores (a model, docs/benchmarks.md).

    sync: everything is serial in this process. multisync: the workers collect in parallel while this process
    waits, then this process updates while they wait. async: the workers and this process run concurrently.
    Never less than the total CPU work spread over ``cores``.
    """
    spread = (main_cpu + sum(worker_cpu)) / cores
    if collector == "sync" or not worker_cpu:
        critical = main_cpu
    elif collector == "multisync":
        critical = sum(worker_cpu) / min(len(worker_cpu), cores) + main_cpu
    else:
        critical = max([main_cpu, *worker_cpu])
    return max(critical, spread)


# ----------------------------------------------------------------------------------------------- (a) raw
def bench_raw(cfg: Config, frames: int) -> dict[str, Any]:
    """Random actions in one gymnasium env of the task (the MuJoCo + task-wrapper cost, nothing else)."""
    env = make_gym_env(cfg.task, init_noise=cfg.env.init_noise)
    env.action_space.seed(cfg.seed)
    env.reset(seed=cfg.seed)
    for _ in range(200):  # warm-up
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    clock = CpuClock([])
    for _ in range(frames):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    wall, main, _ = clock.elapsed()
    env.close()
    return dict(frames=frames, wall_s=wall, main_cpu_s=main, worker_cpu_s=[], projected_s=main)


# ---------------------------------------------------------------------------------------- (b), (c), (d)
def legacy_ppo_update(ppo: Any, batch: Any) -> dict[str, float]:
    """The PPO minibatch loop before this benchmark: a ``TensorDictReplayBuffer`` with
    ``SamplerWithoutReplacement(drop_last=True)`` over the whole flat batch and a functional ``ClipPPOLoss``.
    It draws the same minibatches and gives the same numbers as ``PPOUpdater.update`` (checked by
    tests/test_benchmarks.py); only its speed differs."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    from torchrl.objectives import ClipPPOLoss

    loss_fn = getattr(ppo, "_legacy_loss", None)
    if loss_fn is None:
        ref = ppo.loss
        loss_fn = ppo._legacy_loss = ClipPPOLoss(
            ppo.actor, ppo.critic, clip_epsilon=float(ref.clip_epsilon), entropy_bonus=True,
            entropy_coeff=float(ref.entropy_coeff), critic_coeff=float(ref.critic_coeff),
            loss_critic_type=ref.loss_critic_type, normalize_advantage=False,
            clip_value=None if ref.clip_value is None else float(ref.clip_value), functional=True)
        if any(a is not b for a, b in zip(loss_fn.parameters(), ref.parameters(), strict=True)):
            raise RuntimeError("legacy loss must optimise the same parameter objects")
    batch = batch.exclude("advantage", "value_target", "state_value", ("next", "state_value"))
    ppo.compute_advantage(batch)
    flat = batch.reshape(-1)
    n = flat.numel()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(n), sampler=SamplerWithoutReplacement(drop_last=True),
                                batch_size=n // ppo.num_minibatches)
    rb.extend(flat)
    sums: dict[str, float] = {}
    count = 0
    for _ in range(ppo.epochs):
        for mb in rb:
            for k, v in ppo.minibatch_step(mb, loss_fn).items():
                sums[k] = sums.get(k, 0.0) + v
            count += 1
    ppo.scheduler.step()
    ppo.num_updates += 1
    return {k: v / count for k, v in sums.items()}


def bench_loop(cfg: Config, kind: str, frames: int) -> dict[str, Any]:
    """One block of (b) ``collect``, (c) ``ppo``, (d) ``edail`` or their ``*-before`` variants."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.run.threads)
    train_env = make_train_env(cfg.task, cfg.env.num_envs, cfg.seed, cfg.env.init_noise,  # as train() builds it
                               **obs_norm_options(cfg), env_options=train_env_options(cfg))
    vecnorm = env_vecnorm(train_env)
    obs_dim, act_dim = train_env.observation_spec[OBS].shape[-1], train_env.action_spec.shape[-1]
    comps = build_components(cfg, obs_dim, act_dim, train_env.action_spec)  # on --device
    expert = expert_pairs(cfg).to(comps.device)
    ppo_update: Callable[[Any], Any] = (lambda b: legacy_ppo_update(comps.ppo, b)) if kind.endswith("-before") \
        else comps.ppo.update
    if kind == "collect":
        def step(batch: Any) -> None:
            pass
    elif kind.startswith("ppo"):  # plain PPO on the env reward
        def step(batch: Any) -> None:
            ppo_update(batch)
    else:  # the full EDAIL iteration of train()
        def step(batch: Any) -> None:
            if kind.endswith("-before"):
                comps.ppo.update, saved = ppo_update, comps.ppo.update
                try:
                    imitation_update(cfg, comps, batch, expert, vecnorm, batch.numel())
                finally:
                    comps.ppo.update = saved
            else:
                imitation_update(cfg, comps, batch, expert, vecnorm, batch.numel())
    collector = make_collector(cfg, train_env, comps.actor, vecnorm)
    try:
        reseed_collector(cfg, collector, cfg.seed, running=False)
        it = iter(collector)
        # warm-up: one iteration, or one per async worker (they all start at once, so their first batches arrive
        # together; afterwards the queue is in its steady state)
        for _ in range(cfg.env.collector_workers if cfg.env.collector == "async" else 1):
            step(to_learner(next(it), comps.device))
            sync_collector_policy(collector, comps.actor)
        clock = CpuClock(worker_pids(collector))
        done = 0
        while done < frames:
            batch = to_learner(next(it), comps.device)  # the loop's one crossing to the learner
            step(batch)
            sync_collector_policy(collector, comps.actor)
            done += batch.numel()
        wall, main, workers = clock.elapsed()
    finally:
        close_collector(collector)
    return dict(frames=done, wall_s=wall, main_cpu_s=main, worker_cpu_s=workers,
                projected_s=projected_seconds(cfg.env.collector, main, workers))


# ----------------------------------------------------------------------------------------------- driver
def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    fps = [r["frames"] / r["wall_s"] for r in runs]
    proj = [r["frames"] / r["projected_s"] for r in runs]
    cpu = [1e3 * (r["main_cpu_s"] + sum(r["worker_cpu_s"])) / r["frames"] for r in runs]
    return dict(fps=statistics.median(fps), fps_all=fps, projected_2core_fps=statistics.median(proj),
                cpu_ms_per_frame=statistics.median(cpu),
                main_cpu_ms_per_frame=statistics.median([1e3 * r["main_cpu_s"] / r["frames"] for r in runs]),
                worker_cpu_ms_per_frame=statistics.median([1e3 * sum(r["worker_cpu_s"]) / r["frames"]
                                                           for r in runs]))


def machine_info() -> dict[str, Any]:
    return dict(cpus=os.cpu_count(), loadavg=list(os.getloadavg()), python=platform.python_version(),
                torch=torch.__version__, platform=platform.platform(),
                cpu_model=next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text()
                                .splitlines() if line.startswith("model name")), "?"))


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default="fetchpush")
    p.add_argument("--frames", type=int, default=8192, help="timed frames per block, after one warm-up iteration")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--collector", default="sync",
                   help=f"comma-separated list of {', '.join(COLLECTORS)}, each optionally with ':WORKERS' (e.g. "
                        "'sync,multisync:2,async:1'), or 'all'; the first gives the top-level JSON keys")
    p.add_argument("--workers", type=int, default=None, help="collector_workers where a mode gives none "
                   "(default: the config's)")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--frames-per-batch", type=int, default=None)
    p.add_argument("--repeats", type=int, default=1, help="interleaved repetitions of every block")
    p.add_argument("--before", action="store_true", help="also time (c), (d) with the previous PPO minibatch loop")
    p.add_argument("--preset", default=None, help="config preset (e.g. 'smoke': tiny nets, for tests)")
    p.add_argument("--skip-raw", action="store_true")
    p.add_argument("--device", default="cpu", help="comma-separated learner devices (cpu, cuda, auto); the (c) and "
                   "(d) blocks run once per device, keyed '<block>[<collector>@<device>]' beyond the first")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse(argv)
    modes = list(COLLECTORS) if args.collector == "all" else args.collector.split(",")
    for m in modes:
        if m.split(":")[0] not in COLLECTORS:
            raise SystemExit(f"unknown collector {m!r}; valid: {', '.join(COLLECTORS)} (optionally ':WORKERS')")
    base = apply_preset(recipe_config(args.task), args.preset)
    over = {k: v for k, v in dict(num_envs=args.num_envs, frames_per_batch=args.frames_per_batch,
                                  collector_workers=args.workers).items() if v is not None}
    base = base.replace(task=args.task, logger="none", progress=False, **over)
    devices = args.device.split(",")
    blocks: list[tuple[str, str]] = [] if args.skip_raw else [("raw", "-")]
    for m in modes:
        blocks += [("collect", m), ("ppo", m), ("edail", m)]
        blocks += [(k, f"{m}@{d}") for d in devices[1:] for k in ("ppo", "edail")]
        if args.before and m == "sync":
            blocks += [("ppo-before", m), ("edail-before", m)]
    info = machine_info()
    print(f"# {args.task}: {base.env.num_envs} envs, {base.env.frames_per_batch} frames/batch, {args.frames} timed "
          f"frames per block, {args.repeats} repeat(s); {info['cpus']} CPUs, load average {info['loadavg']}",
          flush=True)
    runs: dict[str, list[dict[str, Any]]] = {f"{k}[{m}]": [] for k, m in blocks}
    for rep in range(args.repeats):
        for kind, mode in blocks:
            collector, _, device = mode.partition("@")
            name, _, workers = collector.partition(":")
            cfg = base.replace(collector=name if mode != "-" else "sync", device=device or devices[0],
                               collector_workers=int(workers) if workers else base.env.collector_workers)
            r = bench_raw(cfg, args.frames) if kind == "raw" else bench_loop(cfg, kind, args.frames)
            runs[f"{kind}[{mode}]"].append(r)
            print(f"  rep {rep} {kind:13s} {mode:9s} {r['frames'] / r['wall_s']:7.0f} frames/s  "
                  f"(cpu main {r['main_cpu_s']:.1f}s workers {sum(r['worker_cpu_s']):.1f}s, "
                  f"2-core projection {r['frames'] / r['projected_s']:.0f})", flush=True)
    summary = {k: summarise(v) for k, v in runs.items()}
    info["loadavg_end"] = list(os.getloadavg())
    out: dict[str, Any] = dict(task=args.task, devices=devices, num_envs=base.env.num_envs, frames_per_batch=base.env.frames_per_batch,
                               collector_workers=base.env.collector_workers, frames=args.frames, repeats=args.repeats,
                               machine=info, blocks=summary, runs=runs, modes={})
    raw = summary.get("raw[-]", {}).get("fps")
    print(f"\n{'block':24s} {'frames/s':>9s} {'2-core proj.':>12s} {'CPU ms/frame':>12s}")
    for k, s in summary.items():
        print(f"{k:24s} {s['fps']:9.0f} {s['projected_2core_fps']:12.0f} {s['cpu_ms_per_frame']:12.2f}")
    for m in modes:
        b, c, d = (summary[f"{k}[{m}]"] for k in ("collect", "ppo", "edail"))
        res = dict(raw_fps=raw, collect_fps=b["fps"], ppo_fps=c["fps"], edail_fps=d["fps"],
                   collect_over_raw=None if raw is None else b["fps"] / raw,
                   edail_over_ppo=d["fps"] / c["fps"], edail_time_per_frame_over_ppo=c["fps"] / d["fps"],
                   projected_2core=dict(collect_fps=b["projected_2core_fps"], ppo_fps=c["projected_2core_fps"],
                                        edail_fps=d["projected_2core_fps"]))
        out["modes"][m] = res
        print(f"[{m}] (b)/(a) = {res['collect_over_raw'] or float('nan'):.3f}   (d)/(c) = {res['edail_over_ppo']:.3f} "
              f"(EDAIL time per frame = {res['edail_time_per_frame_over_ppo']:.3f} x plain PPO)")
    out.update({k: v for k, v in out["modes"][modes[0]].items() if k.endswith("_fps")}, collector=modes[0])
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
