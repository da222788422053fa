"""Everything a training run does around Algorithm 1: its directory, resume, the evaluation schedule, the
checkpoint cadence, graceful and non-finite stops, the grid's report hook, logging and the progress bar.

``train()`` keeps the algorithm's phases; after each iteration it hands the iteration's metrics to
:meth:`RunControl.end_iteration`, which evaluates, logs, checkpoints and reports when they are due.
"""
from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import torch
from tensordict import TensorDictBase

from edail_trl.errors import InputError

from .build import ACT, ENV_SEED_STRIDE, OBS, load_vecnorm_state, reseed_collector
from .config import Config
from .devices import to_learner
from .restore import export_policy
from .run_io import (MetricsRecord, close_logger, load_checkpoint, load_run_checkpoint, log_metrics, make_logger,
                     save_checkpoint)

Report = Callable[[dict[str, float], "Path | None"], None]  # see RunControl
Evaluate = Callable[[int], dict[str, float]]  # frames -> eval/* metrics of the current policy


class RunControl:
    """Run management of one training run of ``cfg``.

    Made before anything is seeded: it creates ``<output_dir>/<run name>/``, writes ``config.json`` there and
    loads the checkpoint ``cfg.run.resume`` names. Then, in ``train()``'s order:

    - :meth:`resume` loads that checkpoint into the run's state (its objects, the normaliser, the frame and
      iteration counters), seeds the collector's envs from its boundary and restores its torch RNG state;
    - :meth:`start` takes the state a checkpoint saves and the evaluation function, opens the logger, the
      metrics record and the progress bar, and installs the SIGINT/SIGTERM handler;
    - per iteration a batch of :meth:`batches` (counted, checked finite: a non-finite value saves
      ``nonfinite.pt`` and raises before it can reach ``checkpoint.pt``), :meth:`check_losses` and
      :meth:`end_iteration`;
    - :meth:`finish` at the end (a stopped run checkpoints; a finished one evaluates its final policy and writes
      ``final.pt`` and ``policy.pt``), and :meth:`close` in any case.

    ``report(metrics, checkpoint)``, if given, is called after every evaluation with ``frames`` and the
    evaluation's ``eval/*`` values, and with the path of the checkpoint written since the previous call (or
    None): what a hyper-parameter search needs to compare and stop runs (``recipes/grid.py`` reports it to
    Ray Tune).
    """

    def __init__(self, cfg: Config, report: Report | None = None, recorded: dict[str, Any] | None = None) -> None:
        """``recorded``: settings outside ``Config`` that the run's ``config.json`` records beside its fields
        (a probe's own flags)."""
        self.cfg, self.report = cfg, report
        self.dir = Path(cfg.run.output_dir) / cfg.name
        try:  # before any env or network is built
            self.dir.mkdir(parents=True, exist_ok=True)
            (self.dir / "config.json").write_text(json.dumps({**cfg.flat(), **(recorded or {})}, indent=1))
        except OSError as err:
            raise InputError(f"cannot write the run directory {self.dir}: {err.strerror or type(err).__name__} "
                             "(--output-dir)") from None
        self.resumed: dict[str, Any] | None = load_run_checkpoint(cfg.run.resume) if cfg.run.resume else None
        self.frames = self.iteration = 0
        self.boundary = 0  # the last checkpoint boundary passed: frames // checkpoint_interval (0 without)
        self.last_eval: dict[str, float] = {}
        self._last_eval_frames = -1
        self._unreported: Path | None = None  # the latest checkpoint written since the last report
        self._state: dict[str, Any] = {}
        self._vecnorm: Any = None
        self._evaluate: Evaluate | None = None
        self._logger: Any = None
        self._record: MetricsRecord | None = None
        self._bar: Any = None
        self._stop: GracefulStop | None = None
        self._next_eval: int | None = None
        self._collector: Any = None
        self._collected_at = self._collect_s = 0.0  # when the iteration's batch was asked for; how long it took

    # ----------------------------------------------------------------------------------------- set-up
    def resume(self, state: dict[str, Any], vecnorm: Any, collector: Any = None) -> None:
        """Load the checkpoint to resume from, if any, into ``state``'s objects and ``vecnorm``; seed
        ``collector``'s envs from the checkpoint boundary (see :meth:`reseed`); then restore the checkpoint's
        torch RNG state, and its CUDA generators' where it saved them and this machine has as many GPUs."""
        ckpt = self.resumed
        if ckpt is not None:
            for key, obj in state.items():
                obj.load_state_dict(ckpt[key])
            load_vecnorm_state(vecnorm, ckpt["vecnorm"])
            self.frames, self.iteration = ckpt["frames"], ckpt["iteration"]
            interval = self.cfg.run.checkpoint_interval
            self.boundary = self.frames // interval if interval else 0
        self._collector = collector
        if collector is not None:
            self.reseed(running=False)
        if ckpt is not None:
            torch.set_rng_state(ckpt["rng"])
            cuda = ckpt.get("cuda_rng")
            if cuda is not None and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
                torch.cuda.set_rng_state_all(list(cuda))

    def reseed(self, *, running: bool) -> None:
        """Seed the collector's envs from the last checkpoint boundary k: ``seed + k * ENV_SEED_STRIDE``. Env
        states are not checkpointed, so a resumed run starts fresh episodes seeded from its boundary; with
        ``--reset-at-checkpoint`` an uninterrupted run does the same at every boundary, so that a resumed run
        collects exactly what it collects (docs/recipes.md); the reference never resets."""
        reseed_collector(self.cfg, self._collector, self.cfg.seed + self.boundary * ENV_SEED_STRIDE, running=running)

    def start(self, state: dict[str, Any], vecnorm: Any, evaluate: Evaluate) -> None:
        """Take what a checkpoint saves (``state``'s objects and ``vecnorm``) and how to evaluate; open the
        logger, the metrics record and the progress bar; install the SIGINT/SIGTERM handler."""
        cfg = self.cfg
        self._state, self._vecnorm, self._evaluate = state, vecnorm, evaluate
        self._logger = make_logger(cfg, self.dir)
        self._record = MetricsRecord(self.dir / "metrics.jsonl",
                                     resume_frames=self.frames if self.resumed is not None else None)
        self._bar = _progress(cfg, self.frames)
        interval = cfg.run.eval_interval
        self._next_eval = (self.frames // interval + 1) * interval if interval else None
        self._stop = GracefulStop()  # Ctrl-C / SIGTERM: finish the iteration, checkpoint, exit cleanly

    # ----------------------------------------------------------------------------------------- per iteration
    def stopping(self) -> bool:
        """Asked to stop (SIGINT/SIGTERM), or at the ``--stop-at-frames`` point."""
        asked = self._stop is not None and self._stop.requested
        return asked or bool(self.cfg.run.stop_at_frames and self.frames >= self.cfg.run.stop_at_frames)

    def running(self) -> bool:
        """Whether another iteration runs: frames left and no stop requested."""
        return self.frames < self.cfg.total_frames and not self.stopping()

    def batches(self, device: torch.device, keys: Iterable[str] = (OBS, ACT)) -> Iterator[TensorDictBase]:
        """Step 1 of every iteration while the run is :meth:`running`: the next batch of the collector given to
        :meth:`resume`, on the learner's ``device``, counted (:meth:`count`) and checked finite in ``keys``
        (:meth:`check_finite`, before it reaches D, GAE and PPO). :meth:`end_iteration` logs the iteration's
        ``time/fps`` and ``time/collect_s`` from when the batch was asked for."""
        if self._collector is None:
            raise RuntimeError("RunControl.batches: give the collector to resume() first")
        collected = iter(self._collector)
        while self.running():
            self._collected_at = time.perf_counter()
            batch = to_learner(next(collected), device)
            self._collect_s = time.perf_counter() - self._collected_at
            self.count(batch.numel())
            self.check_finite(batch, keys)
            yield batch

    def count(self, frames: int) -> None:
        """Count one iteration of ``frames`` collected frames."""
        self.frames += frames
        self.iteration += 1

    def check_finite(self, batch: TensorDictBase, keys: Iterable[str]) -> None:
        """Stop (see :meth:`stop_nonfinite`) if an entry of ``keys`` of the collected ``batch`` is not finite,
        before it reaches D, GAE and PPO."""
        if not all(torch.isfinite(batch[k]).all() for k in keys):
            self.stop_nonfinite("observation or action collected")

    def check_losses(self, metrics: dict[str, float]) -> None:
        """Stop if a discriminator or PPO loss of this iteration is not finite."""
        bad = [k for k, v in metrics.items() if k.startswith(("disc/loss", "ppo/loss")) and not math.isfinite(v)]
        if bad:
            self.stop_nonfinite(", ".join(bad))

    def stop_nonfinite(self, what: str) -> None:
        """Save the state to ``nonfinite.pt`` and raise ``FloatingPointError``; ``checkpoint.pt`` stays the last
        good state."""
        self.checkpoint(self.dir / "nonfinite.pt")
        raise FloatingPointError(f"non-finite {what} at {self.frames} frames; state saved to "
                                 f"{self.dir / 'nonfinite.pt'}; the last good one is checkpoint.pt")

    def end_iteration(self, metrics: dict[str, float], frames: int) -> bool:
        """After an iteration of ``frames`` frames: its speed (``time/fps``, ``time/collect_s``) joins ``metrics``;
        evaluate if due (its values join ``metrics`` too), log, checkpoint at a checkpoint boundary, report,
        advance the progress bar. Returns whether a boundary was crossed and the run resets its envs there
        (``--reset-at-checkpoint``), which it then did (:meth:`reseed`)."""
        cfg = self.cfg
        metrics.update({"time/fps": frames / (time.perf_counter() - self._collected_at),
                        "time/collect_s": self._collect_s})
        if self._next_eval is not None and self.frames >= self._next_eval:
            self.last_eval, self._last_eval_frames = self._evaluate(self.frames), self.frames
            metrics.update(self.last_eval)
            self._next_eval += cfg.run.eval_interval
        log_metrics(self._logger, self._record, metrics, self.frames)
        interval = cfg.run.checkpoint_interval
        crossed = bool(interval) and self.frames // interval > self.boundary
        if crossed:
            self.boundary = self.frames // interval
            self.checkpoint(self.dir / "checkpoint.pt")
            self._unreported = self.dir / "checkpoint.pt"
            if cfg.run.keep_checkpoints:
                self.checkpoint(self.dir / f"checkpoint_{self.frames}.pt")
        if self.report is not None and self._last_eval_frames == self.frames:
            self.report({"frames": self.frames, **self.last_eval}, self._unreported)
            self._unreported = None
        _advance(self._bar, frames, metrics, self.last_eval)
        reset = crossed and cfg.research.reset_at_checkpoint
        if reset and self._collector is not None:
            self.reseed(running=True)
        return reset

    def checkpoint(self, path: Path) -> None:
        """Save the run's full state (the objects given to :meth:`start`, the normaliser, the counters, the torch
        RNG state and the config) to ``path``."""
        state = {key: obj.state_dict() for key, obj in self._state.items()}
        state.update(vecnorm=self._vecnorm.state_dict(), frames=self.frames, iteration=self.iteration,
                     rng=torch.get_rng_state(), config=self.cfg.flat())
        if torch.cuda.is_initialized():  # a GPU learner draws from the CUDA generators too
            state["cuda_rng"] = torch.stack(torch.cuda.get_rng_state_all())
        save_checkpoint(path, state)

    # ----------------------------------------------------------------------------------------- the end
    def finish(self) -> dict[str, float]:
        """A stopped run checkpoints and says how to resume; a finished one ends with an evaluation of its final
        policy (unless the last iteration evaluated) and writes ``final.pt`` and ``policy.pt``. Returns the last
        evaluation's metrics."""
        if self.stopping() and self.frames < self.cfg.total_frames:
            self.checkpoint(self.dir / "checkpoint.pt")
            if self.report is not None and self.last_eval and self._last_eval_frames != self.frames:
                self.report({"frames": self._last_eval_frames, **self.last_eval}, self.dir / "checkpoint.pt")
            how = "interrupted" if self._stop is not None and self._stop.requested else "stopped"
            print(f"{how} at {self.frames} frames; resume with --resume {self.dir / 'checkpoint.pt'}")
            return self.last_eval
        final_eval = self._last_eval_frames != self.frames
        if final_eval:
            self.last_eval = self._evaluate(self.frames)
            log_metrics(self._logger, self._record, self.last_eval, self.frames)
        self.checkpoint(self.dir / "final.pt")
        export_policy(load_checkpoint(self.dir / "final.pt"), self.dir / "policy.pt")  # actor + frozen statistics
        if self.report is not None and final_eval:  # (an evaluation at the last iteration was reported)
            self.report({"frames": self.frames, **self.last_eval}, self.dir / "final.pt")
        return self.last_eval

    def close(self) -> None:
        """Restore the signal handlers, close the progress bar and the logger (whatever :meth:`start` opened)."""
        if self._stop is not None:
            self._stop.restore()
        if self._bar is not None:
            self._bar.close()
        if self._record is not None:
            close_logger(self._logger, self.dir)


class GracefulStop:
    """First SIGINT/SIGTERM asks the loop to stop after the current iteration; a second one interrupts."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave the default handlers
                pass

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _progress(cfg: Config, frames: int) -> Any:
    if not cfg.run.progress:
        return None
    from tqdm.auto import tqdm
    return tqdm(total=cfg.total_frames, initial=frames, unit="frame", dynamic_ncols=True, desc=cfg.name)


def _advance(bar: Any, n: int, metrics: dict[str, float], last_eval: dict[str, float]) -> None:
    if bar is None:
        return
    post = {"fps": f"{metrics['time/fps']:.0f}"}
    if "eval/success_rate" in last_eval:
        post["eval_success"] = f"{last_eval['eval/success_rate']:.2f}"
        post["eval_return"] = f"{last_eval['eval/return']:.1f}"
    bar.set_postfix(post, refresh=False)
    bar.update(n)
